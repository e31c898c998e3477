# @package _global_
# [V-E-1] The stability test: PPO (ppo_tc) against C-PPO, 3x32, evaluated at the scale's eval_marks (paper: 8000
# trajectories x 8000 steps every 1000 episodes from 4000 to 9000), each failure classified as oscillating,
# drifting or stuck (peglab/evaluation/failures.py). These cells' checkpoints feed experiment=generalization.
# Paper: returns ~-100 vs ~-70; PPO's fraction with error > 0.4 grows with training and stays < 0.5% at 9000
# (> 0.2: 0.06% at 5000, 0.14% at 6000, 0.85% at 9000); C-PPO stays at 0.
name: paper  # the shared pool of cells (see terminal_constraint.yaml)
seed: ${scale.seeds}  # every seed of the scale in one job: a replicate group (peglab.learning.replicas); `-m seed=0,1`
  # runs one process per seed instead (the slower way)
hydra:
  sweeper:
    params:
      algo: ppo_tc,cppo
      net: "'32'"
