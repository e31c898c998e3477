# @package _global_
# The paper's Fig. 1(a) made real (`python -m peglab experiment=landscape`): over a grid of PI force gains (p, q),
# the expected return over the training distribution and the fraction of trajectories that do not settle, with
# the stability boundaries K_sur (p + dt q / 2) = 9. No training; the position channel keeps algo=pi's gains.
defaults:
  - override /algo: pi

job: landscape
name: landscape  # the grid itself: landscape.* in conf/config.yaml

hydra:
  run:
    dir: ${out_dir}/${peglab_name:${name}}/${scale.name}
