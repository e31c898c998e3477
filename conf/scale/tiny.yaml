# tiny: a smoke-test budget (CI, `make run`, `make reproduce-paper SCALE=tiny`): 32 episodes per cell (~15 s of
# training at 3x32 on one core, ~2 min at 3x512, ~3.5 min for cppo at 3x512), two evaluation marks, two seeds.
name: tiny
episodes: 32  # training episodes (4000-step trajectories); 16 envs finish 16 episodes at a time
checkpoint_marks: [16, 32]  # save a resumable checkpoint when training first reaches each of these episodes
eval_marks: [16, 32]  # evaluate the deterministic policy at these episodes (the stability test's marks)
eval_trajectories: 64  # test trajectories per evaluation (each test_horizon steps)
eval_distributions: [train]  # train | shifted
seeds: [0, 1]  # the seeds an experiment preset sweeps
generalization_episode: 16  # experiment=generalization evaluates this checkpoint (paper: 5000 of 9000)
failure_window: 1000  # tail steps (2 s) kept per test trajectory to classify its failure
presets: [terminal_constraint, stability, overfitting, generalization]  # what `make reproduce-paper SCALE=tiny` runs
