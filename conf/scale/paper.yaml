# paper: the paper's budget (SPEC §4-§5): 9000 episodes (36 M frames), evaluation every 1000 from 4000 on.
name: paper
episodes: 9000
checkpoint_marks: [1000, 2000, 3000, 4000, 5000, 6000, 7000, 8000, 9000]
eval_marks: [4000, 5000, 6000, 7000, 8000, 9000]
eval_trajectories: 8000
eval_distributions: [train]
