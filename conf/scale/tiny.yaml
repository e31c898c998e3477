# tiny: a smoke-test budget (CI, `make run`): ~30 s of training on 2 cores (~40 s with evaluation and audit).
name: tiny
episodes: 64  # training episodes (4000-step trajectories); 16 envs finish 16 episodes at a time
checkpoint_marks: [32, 64]  # save a resumable checkpoint when training first reaches each of these episodes
eval_marks: [64]  # evaluate the deterministic policy at these episodes
eval_trajectories: 64  # test trajectories per evaluation (each test_horizon steps)
eval_distributions: [train]  # train | shifted
