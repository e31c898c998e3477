# paper5000: the paper's stability test (its V-E-1) to the paper's generalisation episode: 5000 of its 9000 episodes,
# tested at 4000 and 5000 on 8000 trajectories, five seeds. What the audit is measured against at the paper's budget
# where training to 9000 costs more than it shows (docs/results/paper-stability-audit/).
name: paper5000
episodes: 5000
checkpoint_marks: [1000, 2000, 3000, 4000, 5000]
eval_marks: [4000, 5000]
eval_trajectories: 8000
eval_distributions: [train]
seeds: [0, 1, 2, 3, 4]
generalization_episode: 5000
failure_window: 1000
presets: [stability, generalization]
