env:
  name: peg
  dt: 0.002
  tau_x: 0.0437
  tau_z: 0.01
  K1_range:
  - -0.01
  - 0.01
  K2_range:
  - -0.01
  - 0.01
  K_sur_range:
  - 1.0
  - 31.0
  x_d_range:
  - 1.2
  - 2.8
  f_d_range:
  - -2.0
  - -0.1
  x0_range:
  - 1.0
  - 3.0
  z0_range:
  - 0.05
  - 1.0
  u_x_clip:
  - 1.0
  - 3.0
  u_z_clip:
  - -3.0
  - 1.0
  w_du: 0.5
  du_penalty: norm
  action_mode: absolute
  train_horizon: 4000
  test_horizon: 8000
  num_envs: 16
  shift:
    tau_rel: 0.5
    K_rel: 0.5
    K_sur_rel: 1.0
    K_sur_min: 1.0
algo:
  name: ppo_tc
  integral_input: true
  frames_per_batch: 2048
  num_epochs: 10
  num_minibatches: 4
  lr: 0.0001
  adam_eps: 1.0e-05
  clip_epsilon: 0.1
  clip_value: true
  value_clip_rule: clipped
  vf_coef: 1.0
  entropy_coeff: 0.0
  max_grad_norm: 0.5
  gamma: 0.99
  lmbda: 0.95
  normalize_advantage: true
  init_log_std: 0.0
  constraint: null
  pi: null
net:
  actor: 256
  critic: 256
  depth: 3
  activation: tanh
  init: orthogonal
scale:
  name: workstation
  episodes: 1000
  checkpoint_marks:
  - 250
  - 500
  - 750
  - 1000
  eval_marks:
  - 1000
  eval_trajectories: 1000
  eval_distributions:
  - train
  seeds:
  - 0
  - 1
  - 2
  generalization_episode: 3000
  failure_window: 1000
  presets:
  - overfitting
  wide: null
  arms:
  - ppo_tc:256
  - ppo_tc:32
  - cppo:512c32@0+1
  - cppo:32
  - cppo:512c32@2
  - ppo_tc:512c32@0
  - cppo:512@0
  - ppo_tc:512c32@1+2
  - cppo:512@1+2
audit:
  samples: 20000
  contact_fraction: 0.5
  x_spread: 0.05
  force_min: -3.0
  sigma_spread:
  - 0.001
  - 0.0005
  newton_iters: 50
  newton_tol: 0.0001
  rho_tol: 1.0e-09
  cert_rtol: 0.0001
  distributions:
  - train
  - shifted
landscape:
  p_range:
  - 0.0
  - 0.6
  q_range:
  - 5.0
  - 400.0
  n_p: 25
  n_q: 21
  trajectories: 64
job: cell
seed: 1
eval_seed: 1000000000
final_window: 5
device: cpu
threads: '1'
compile: auto
speedups:
  fused_adam: true
  head_log_prob: true
  shared_loss_params: true
  no_explained_variance: true
  trusted_guards: true
  untracked_trajectories: true
  fused_exploration: true
  batched_matmuls: true
  weight_cache: true
  sigmoid_tanh: true
  unchecked_tensordicts: true
name: vclip
out_dir: /work/vclip-out
logger: none
progress: auto
restart: false
objective: eval_return/train
