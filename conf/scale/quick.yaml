# quick: the paper's phenomenon on a workstation: the terminal_constraint, stability and generalization presets
# (every cell 3x16 .. 3x64) at 2000 episodes (22% of the paper's 9000), three seeds, the stability test every 500
# episodes on 2000 test trajectories (fractions resolve to 0.05%), the generalisation test on the final policy.
# The overfitting preset is not run at this scale: its 3x128 .. 3x512 cells cost many times a 3x32 cell per
# episode (the cost model: peglab/schema/costs.py SECONDS_PER_EPISODE) and nothing of its budget is left; its
# collapse claim (from ~episode 2000 on) needs scale=paper on a GPU or a cluster. Its shared 3x32/3x64 cells are in
# the report all the same. What it cost on a 2-core machine: docs/reproducing.md, "The commands", and
# docs/results/quick/; <sweep>/reproduce_timings.csv records each preset.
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
