# The classical PI controller, no learning: u_c = bias_c + kp_c e_c + ki_c sigma_c.
# It goes through the same evaluation, audit and files as the trained policies (at mark 0).
# Gains chosen analytically, not tuned on returns: ki_c = lam_c kp_c with lam_c = 1/(tau_c - dt) (a
# pole-zero cancellation), which makes the auxiliary error r_c = e_c + lam_c sigma_c contract by
# |1 - kappa kp_c dt/(tau_c - dt)| per step. Position: kp_x = 10 gives 0.52. Force: kp_f = 0.125 gives
# 0.97 at K_sur = 1 and 0.03 at K_sur = 31, stable up to K_sur = 64 at the nominal tau_z (with tau_z halved,
# up to K_sur = 28: the audit finds ~3% of the shifted range unstable).
# Not trained, so no learner settings: PPO's keys (algo.lr, ...) are null here and refused if set.

name: pi
integral_input: true  # its input [e, sigma]
pi:
  kp: [10.0, 0.125]  # proportional gains (x, f)
  ki: [239.8, 15.625]  # integral gains (x, f) = lam_c kp_c, lam_x = 23.98, lam_z = 125
  bias: [2.0, 0.0]  # u at zero error and zero integral
