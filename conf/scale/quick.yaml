# quick: the whole paper (all four presets, two seeds) in about an hour on 2 cores. Chosen by measuring: one
# training episode costs ~0.45 s of one core at 3x16 .. 3x64, ~0.75 s at 3x128, ~1.3 s at 3x256, ~4.2 s at 3x512
# with two cells in parallel (C-PPO 1.3-1.7x; peglab/reproduce.py SECONDS_PER_EPISODE), and the 32 training cells'
# pool is dominated by the overfitting preset's wide nets: 128 episodes per cell is ~2 CPU-hours, i.e. ~1 h on 2
# parallel cells (measured: 60 min on an idle machine; docs/results/quick/ is the 2026-12-16 rerun with baselines'
# init, 34 of 38 cells: C-PPO's two 3x512 overfitting arms did not finish).
# At this budget learning has barely begun, with baselines' init too (ppo_tc 3x32: returns ~-8300, 97.7% of test
# trajectories above 0.4; README "How PPO learns" for 400 and 800 episodes), so the paper's level and late-training
# claims read "not run at this scale"; C-PPO's zero failures already show.
name: quick
episodes: 128
checkpoint_marks: [64, 128]
eval_marks: [64, 128]
eval_trajectories: 256  # test trajectories per evaluation (8000 steps each); fractions resolve to ~0.4%
eval_distributions: [train]
seeds: [0, 1]
generalization_episode: 64  # experiment=generalization evaluates this checkpoint (paper: 5000 of 9000)
failure_window: 1000  # tail steps (2 s) kept per test trajectory to classify its failure
