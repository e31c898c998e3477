# @package _global_
# The paper's Fig. 1(a) made real (`python -m peglab experiment=landscape`): over a grid of PI force gains (p, q),
# the expected return over the training distribution and the fraction of trajectories that do not settle, with
# the stability boundaries K_sur (p + dt q / 2) = 9. No training; the position channel keeps algo=pi's gains.
defaults:
  - override /algo: pi

job: landscape
name: landscape
landscape:
  p_range: [0.0, 0.6]  # proportional force gain du_z/de_f
  q_range: [5.0, 400.0]  # integral force gain du_z/dsigma_f (> 0: a negative one drifts)
  n_p: 25  # grid points in p: one batched simulation per q holds all of them
  n_q: 21  # grid rows (values of q)
  trajectories: 64  # training-distribution trajectories per grid point (the same draws for every point)

hydra:
  run:
    dir: ${out_dir}/${peglab_name:${name}}/${scale.name}
