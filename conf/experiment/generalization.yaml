# @package _global_
# [V-E-2] Generalisation: the experiment=stability cells' policies at episode scale.generalization_episode (paper:
# 5000), read from their checkpoints (never retrained), tested on the shifted distribution (env.shift: tau +-50%,
# K_j +-50%, K_sur +-100%). Run experiment=stability first. Each (algo, seed) writes a folder under
# outputs/paper/<scale>/generalization/. algo=pi (no checkpoint) is evaluated directly.
# Paper: PPO misses the thresholds (force error > 0.1, position error > 0.01) on most trajectories, with errors up
# to ~2.5 force / ~0.25 position; C-PPO on 8 of 8000 (0.01%).
name: paper  # the shared pool of cells (see terminal_constraint.yaml)
job: generalize
seed: ${scale.seeds}  # every seed of the scale in one job: a replicate group (peglab.learning.replicas); `-m seed=0,1`
  # runs one process per seed instead (the slower way)
hydra:
  run:  # a single generalization run (e.g. algo=pi) lands where the sweep's would
    dir: ${out_dir}/${peglab_name:${name}}/${scale.name}/generalization/${peglab_cell:}
  sweep:
    subdir: generalization/${peglab_cell:}
  sweeper:
    params:
      algo: ppo_tc,cppo
      net: "'32'"
