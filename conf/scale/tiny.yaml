# tiny: a smoke-test budget (CI, `make run`, `make reproduce-paper SCALE=tiny`): 32 episodes per cell (seconds of
# training at 3x32 on one core), two evaluation marks, two seeds; the overfitting preset's 3x128 .. 3x512 cells
# run `wide`'s smaller budget (at 32 episodes they took most of the smoke test's time; what it takes with it:
# docs/reproducing.md, "The commands").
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
wide:  # the budget of the widest cells (peglab.schema.budget; recorded in their config.yaml) | null: every cell runs
  # the above
  min_width: 128  # a cell whose actor or critic has at least this many units per layer runs the values below,
  # unless its command line sets one of the keys they replace (then the values above and yours run)
  episodes: 2  # its scale.episodes: one round of its 2 envs (8000 frames per seed)
  marks: [2]  # its checkpoint and evaluation marks
  num_envs: 2  # its env.num_envs
  eval_trajectories: 16  # its test trajectories per evaluation
  audit_samples: 2000  # its audit.samples
