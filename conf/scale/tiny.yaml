# tiny: a smoke-test budget (CI, `make run`): ~20 s of training on 2 cores, a small evaluation.
name: tiny
episodes: 64  # training episodes (4000-step trajectories); 16 envs finish 16 episodes at a time
checkpoint_marks: [32, 64]  # save a resumable checkpoint when training first reaches each of these episodes
eval_marks: [64]  # evaluate the deterministic policy at these episodes
eval_trajectories: 64  # test trajectories per evaluation (each test_horizon steps)
eval_distributions: [train]  # train | shifted
