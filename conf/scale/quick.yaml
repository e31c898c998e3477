# quick: the paper's phenomenon on a workstation: the terminal_constraint, stability and generalization presets
# (every cell 3x16 .. 3x64) at 2000 episodes (22% of the paper's 9000), three seeds, the stability test every 500
# episodes on 2000 test trajectories (fractions resolve to 0.05%), the generalisation test on the final policy.
# The overfitting preset is not run at this scale: its 3x128 .. 3x512 cells cost 2.5-25x a 3x32 cell per episode
# (peglab/reproduce.py SECONDS_PER_EPISODE) and nothing of its budget is left; its collapse claim (from ~episode
# 2000 on) needs scale=paper on a GPU or a cluster. Its shared 3x32/3x64 cells are in the report all the same.
# Cost, measured on this 2-core machine on 2026-12-17 (running ~2.7x slower than on 12-13): the stability preset
# 2 h (ppo_tc's group 1 h 26 min, cppo's 1 h 55 min, side by side), the generalization preset and PI ~8 min; the
# terminal_constraint preset's five other jobs ~1.4 h of a core each, ~3 h on 2 cores: ~5 h in all (~1.9 h at the
# 12-13 speed). Over the 3 hours it was sized for, this week. That was eager; compile=auto now compiles these
# 2000-episode cells (make bench: a 3x32 group 1.45x, its rollout 1.7-2.4x): ~3.5 h estimated from those gains,
# not yet measured end to end. <sweep>/reproduce_timings.csv records each preset.
name: quick
episodes: 2000
checkpoint_marks: [250, 500, 750, 1000, 1250, 1500, 1750, 2000]  # resume points; the policy at each mark is kept
eval_marks: [500, 1000, 1500, 2000]
eval_trajectories: 2000  # test trajectories per evaluation (8000 steps each)
eval_distributions: [train]
seeds: [0, 1, 2]
generalization_episode: 2000  # experiment=generalization evaluates this checkpoint (paper: 5000 of 9000)
failure_window: 1000  # tail steps (2 s) kept per test trajectory to classify its failure
presets: [terminal_constraint, stability, generalization]  # what `make reproduce-paper SCALE=quick` runs
