# quick: the whole paper (all four presets, two seeds) in about an hour on 2 cores. Chosen by measuring: one
# training episode costs ~0.45 s of one core at 3x16 .. 3x64, ~0.8 s at 3x128, ~1.5 s at 3x256, ~2.7 s at 3x512
# (C-PPO ~1.4x; peglab/reproduce.py SECONDS_PER_EPISODE), and the 32 training cells' pool is dominated by the
# overfitting preset's wide nets: 128 episodes per cell is ~100 CPU-minutes, i.e. ~1 h on 2 parallel cells.
# Enough to see learning and the terminal constraint's effect; the paper's late-training claims (instability
# after 4000+ episodes, the overfitting collapse near 2000) are reported as "not run at this scale".
name: quick
episodes: 128
checkpoint_marks: [64, 128]
eval_marks: [64, 128]
eval_trajectories: 256  # test trajectories per evaluation (8000 steps each); fractions resolve to ~0.4%
eval_distributions: [train]
seeds: [0, 1]
generalization_episode: 64  # experiment=generalization evaluates this checkpoint (paper: 5000 of 9000)
failure_window: 1000  # tail steps (2 s) kept per test trajectory to classify its failure
