# @package _global_
# [V-E-3] Large networks: PPO (ppo_tc) and C-PPO with 3xW actor and critic for W = 32 ... 512, plus a 3x512 actor
# with a 3x32 critic (net=512c32). `-m net=32,256,512` narrows the grid.
# Paper: PPO collapses from 3x256 (after an initial rise to ~-100, near episode 2000); C-PPO is unstable at
# 512/512 but learns with 512/32; PPO fails there too.
name: paper  # the shared pool of cells (see terminal_constraint.yaml)
seed: ${scale.seeds}  # every seed of the scale in one job: a replicate group (peglab.learning.replicas); `-m seed=0,1`
  # runs one process per seed instead (the slower way)
hydra:
  sweeper:
    params:
      algo: ppo_tc,cppo
      net: "'32','64','128','256','512','512c32'"
