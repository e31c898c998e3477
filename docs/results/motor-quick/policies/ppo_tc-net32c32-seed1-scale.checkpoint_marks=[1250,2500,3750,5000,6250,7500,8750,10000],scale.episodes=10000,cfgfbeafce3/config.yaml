env:
  name: motor
  dt: 0.01
  J_range:
  - 0.01
  - 0.1
  b: 1.0
  tau_m: 0.05
  T_L_range:
  - -2.0
  - 2.0
  theta_d_range:
  - -1.0
  - 1.0
  theta0_range:
  - -1.0
  - 1.0
  u_clip:
  - -10.0
  - 10.0
  w_du: 0.1
  train_horizon: 200
  test_horizon: 1200
  num_envs: 16
  shift:
    J_rel: 0.5
    b_rel: 0.5
    tau_rel: 0.5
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
  actor: 32
  critic: 32
  depth: 3
  activation: tanh
  init: orthogonal
scale:
  name: quick
  episodes: 10000
  checkpoint_marks:
  - 1250
  - 2500
  - 3750
  - 5000
  - 6250
  - 7500
  - 8750
  - 10000
  eval_marks:
  - 2500
  - 5000
  - 7500
  - 10000
  eval_trajectories: 2000
  eval_distributions:
  - train
  - shifted
  seeds:
  - 0
  - 1
  - 2
  generalization_episode: 2000
  failure_window: 1000
  presets:
  - terminal_constraint
  - stability
  - generalization
  wide: null
  arms: null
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
name: motor
out_dir: outputs
logger: none
progress: auto
restart: false
objective: eval_return/train
