# plain: every speed-up off, each switch's plain path (peglab/runtime/speedups.py): with compile=false, TorchRL's
# collector, ClipPPOLoss and GAE, torch's default Adam, vmap for a replicate group and torch.tanh around what the
# algorithm needs of peglab (per-seed noise, shuffle, clip). The same cell as speedups=fast computes (bit for bit,
# or in another float order: fused_adam, sigmoid_tanh).
defaults:
  - fast
  - _self_

fused_adam: false
head_log_prob: false
shared_loss_params: false
no_explained_variance: false
trusted_guards: false
untracked_trajectories: false
fused_exploration: false
batched_matmuls: false
weight_cache: false
sigmoid_tanh: false
unchecked_tensordicts: false
