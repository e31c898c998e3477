# The classical PI controller, no learning: u_c = bias_c + kp_c e_c + ki_c sigma_c, one channel c per channel of
# the task's error. It goes through the same evaluation, audit and files as the trained policies (at mark 0).
# Its gains are each task's, chosen analytically, not tuned on returns (the task's entry says how: peglab/envs/<task>);
# any of them can be overridden (algo.pi.kp=[...]).
# Not trained, so no learner settings: PPO's keys (algo.lr, ...) are null here and refused if set.

name: pi
integral_input: true  # its input [e, sigma]
pi:
  kp: ${peglab_pi:kp,${env.name}}  # proportional gains, one per channel (the peg's: x, f)
  ki: ${peglab_pi:ki,${env.name}}  # integral gains
  bias: ${peglab_pi:bias,${env.name}}  # u at zero error and zero integral
