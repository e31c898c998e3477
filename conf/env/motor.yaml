# A second task (peglab/envs/motor; docs/tasks.md): a DC motor's shaft angle under a load whose inertia varies
# ten-fold, with an actuator lag. Parameters, goals and initial states are drawn per trajectory from a generator
# the env owns. Ranges are [low, high] of uniform draws; low == high fixes it.
defaults:
  - /schema/env@_here_: motor  # its schema: peglab/envs/motor/config.py
  - _self_

name: motor
dt: 0.01  # s, 100 Hz sampling: gamma = 0.99 credits ~1 s, GAE's lambda ~0.17 s (docs/tasks.md, "Why dt = 0.01")
J_range: [0.01, 0.1]  # kg m^2, the load's inertia: ten-fold across the training draws
b: 1.0  # N m s / rad, viscous friction (fixed in training)
tau_m: 0.05  # s, the actuator's lag from command to torque (fixed in training)
T_L_range: [-2.0, 2.0]  # N m, a constant load torque per trajectory: only the integral holds the goal against it
  # (at [-0.5, 0.5] the learned P part left T_L / kp < 0.02 rad and PPO ignored the integral: docs/tasks.md)
theta_d_range: [-1.0, 1.0]  # rad, desired angle
theta0_range: [-1.0, 1.0]  # rad, initial angle (at rest, no torque)
u_clip: [-10.0, 10.0]  # N m, the actuator clips the torque command to this box
w_du: 0.1  # reward r_k = -(|e_k+1| + w_du |u_k - u_k-1|), u_-1 = 0; raw (unclipped) commands
train_horizon: 200  # steps per training trajectory (2 s); one "episode"; time limit = truncated, never terminated
test_horizon: 1200  # steps per evaluation trajectory (12 s): a slow oscillation grows; the scales' failure_window
  # (1000 steps) then sees its last 10 s, after the 2 s transient
num_envs: 16  # parallel training envs
shift:  # the shifted test distribution: nominal mu from training, then multiplicative shifts
  J_rel: 0.5  # J = J^n (1 + U[-J_rel, J_rel])
  b_rel: 0.5  # b = b^n (1 + U[-b_rel, b_rel])
  tau_rel: 0.5  # tau_m = tau_m^n (1 + U[-tau_rel, tau_rel])
