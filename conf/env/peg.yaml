# The peg-touching task (the paper's V-A; docs/protocol.md). Explicit Euler at dt; parameters mu, goals and initial states are
# drawn per trajectory from a generator the env owns. Ranges are [low, high] of uniform draws; low == high fixes it.
defaults:
  - /schema/env@_here_: peg  # its schema: peglab/envs/peg/config.py
  - _self_

name: peg
dt: 0.002  # s, 500 Hz sampling
tau_x: 0.0437  # s, position time constant (fixed in training)
tau_z: 0.01  # s, height time constant (fixed in training)
K1_range: [-0.01, 0.01]  # surface g(x) = K1 sin x + K2 cos x
K2_range: [-0.01, 0.01]
K_sur_range: [1.0, 31.0]  # surface stiffness: f = K_sur min(z - g(x), 0) <= 0
x_d_range: [1.2, 2.8]  # desired position; paper leaves open; chosen: inside the clip box, an unsaturated goal
f_d_range: [-2.0, -0.1]  # desired force; paper leaves open; chosen: strictly negative so contact exists and is reachable
x0_range: [1.0, 3.0]  # initial position
z0_range: [0.05, 1.0]  # initial height; starts out of contact (max |g| = 0.0141)
u_x_clip: [1.0, 3.0]  # the plant clips the position command u_x to this box
u_z_clip: [-3.0, 1.0]  # the plant clips the height command u_z to this box
w_du: 0.5  # reward r_k = -(||e_{k+1}|| + w_du * ||u_k - u_{k-1}||), u_{-1} = (x_0, z_0); raw (unclipped) commands
du_penalty: norm  # norm (the paper's equation) | squared (its text's ||du||^2); paper leaves open; chosen: norm
action_mode: absolute  # absolute position commands (tau dy/dt + y = u) | incremental (u added to the position)
train_horizon: 4000  # steps per training trajectory (8 s); one "episode"; time limit = truncated, never terminated
test_horizon: 8000  # steps per evaluation trajectory (16 s), long enough to see drift
num_envs: 16  # parallel training envs; frames_per_batch / num_envs steps each per batch (1 = baselines' literal setting)
shift:  # the shifted test distribution [V-E-2]: nominal mu from training, then multiplicative shifts
  tau_rel: 0.5  # tau_i = tau_i^n (1 + U[-tau_rel, tau_rel])
  K_rel: 0.5  # K_j = K_j^n (1 + U[-K_rel, K_rel])
  K_sur_rel: 1.0  # K_sur = K_sur^n (1 + U[-K_sur_rel, K_sur_rel]), redrawn until K_sur > K_sur_min
  K_sur_min: 1.0
