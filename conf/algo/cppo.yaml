# C-PPO: PPO with the stability constraints and the terminal constraint (SPEC §3, design/cppo.md §6).
# The actor is u_c = b_c + H_c(e_c + lam_c sigma_c) per channel, lam_c = 1/(tau_c - dt) from the nominal model,
# with a monotone network H_c whose slope lies in [h_lo, h_hi] for every input; the critic and every PPO setting
# are those of ppo_tc. h_hi is computed, never typed: theta x the certified limit (design §6.2) over the range
# named by certify_for (here the training range: H_x' <= 0.9 x 41.7 = 37.53, H_z' <= 0.9 x 8/31 = 0.2323).
defaults:
  - ppo_tc
  - _self_

name: cppo
constraint:
  certify_for: train  # train: K_sur <= K_sur_range max, nominal tau | shifted: the generalisation test's range
  theta: [0.9, 0.9]  # margin per channel (x, f): h_hi = theta x certified limit; paper leaves open; chosen: 0.9
  h_lo: [0.5, 0.01]  # lower slope bounds (x, f): strict contraction and a unique goal equilibrium (design §6.2)
  init_std: 0.5  # std of the raw monotone-net weights at init (larger saturates the net, design §6.3)
  alpha0: 0.3  # initial gain knob m_c in (0, 1): initial slope h_lo + alpha0 (h_hi - h_lo)
  in_scale: [1.0, 5.0]  # fixed input scale of N_x, N_f (leaves the bound unchanged)
  bias: [2.0, 0.0]  # initial b_x, b_z (mid of the x range; surface level)
