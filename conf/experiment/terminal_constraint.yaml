# @package _global_
# [V-D] Does feeding the integral of the error (the soft terminal constraint) help? PPO without it (algo=ppo,
# input [e]) against PPO with it (algo=ppo_tc, input [e, sigma]), at three widths, the scale's seeds.
# `python -m peglab experiment=terminal_constraint -m` runs the grid below; `-m net=32` narrows it (a plain key
# replaces the preset's sweep of that key; `+net=...` does not: it appends a second net and is refused).
# Paper: return ~-1000 without the integral, ~-100 with it, similar for all widths.
name: paper  # every preset shares one pool of cells (outputs/paper/<scale>/): a cell is never trained twice
seed: ${scale.seeds}  # every seed of the scale in one job: a replicate group (peglab.learning.replicas); `-m seed=0,1`
  # runs one process per seed instead (the slower way)
hydra:
  sweeper:
    params:
      algo: ppo,ppo_tc
      net: "'16','32','64'"
