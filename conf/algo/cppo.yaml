# C-PPO: PPO with the stability constraints and the terminal constraint (docs/protocol.md, "The stability tools").
# The actor is u_c = b_c + H_c(e_c + lam_c sigma_c) per channel, lam_c = 1/(tau_c - dt) from the nominal model,
# with a monotone network H_c whose slope lies in [h_lo, h_hi] for every input; the critic and every PPO setting
# are those of ppo_tc. h_hi is computed, never typed: theta x the certified limit (peglab/stability/bounds.py) over the range
# named by certify_for (here the training range: H_x' <= 0.9 x 41.7 = 37.53, H_z' <= 0.9 x 8/31 = 0.2323).
defaults:
  - ppo_tc
  - _self_

name: cppo
constraint: {}  # C-PPO's certified design: its values and their comments are peglab/algos/cppo.py's ConstraintConfig
  # (the stability audit of every other policy reads the same set); override any as algo.constraint.<key>=...
