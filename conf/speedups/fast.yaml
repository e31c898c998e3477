# fast: every speed-up on (peglab/runtime/speedups.py), what every cell ran before the switches existed. Each switch's
# false runs its plain path instead; either way a cell computes the same (bit for bit, or in another float order
# where marked): how it runs, not what. `make bench` measures each on and off.
fused_adam: true  # Adam's step as one fused kernel | false: torch's default step (another float order)
head_log_prob: true  # the loss's log-prob from the Gaussian head | false: ClipPPOLoss's own path (get_dist)
shared_loss_params: true  # ClipPPOLoss on the modules' parameters | false: TorchRL's functional copy
no_explained_variance: true  # skip the loss's unread explained variance | false: computed each minibatch
trusted_guards: true  # compiled calls skip dynamo's guards after a warm-up | false: full guards every call
untracked_trajectories: true  # the collector numbers no trajectories (unread) | false: traj_ids each step
fused_exploration: true  # the collector's policy as one module call | false: TensorDictModule + IndependentNormal
batched_matmuls: true  # a group's MLPs as batched matmuls (baddbmm) | false: vmap of the solo module
weight_cache: true  # C-PPO's softplus'd weights kept within a collected batch or a rollout | false: every call
sigmoid_tanh: true  # tanh as 2 sigmoid(2x) - 1 | false: torch.tanh (another float order)
unchecked_tensordicts: true  # the env's step output without TensorDict's per-key checks | false: with them
