# paper: the paper's budget (its V-E): 9000 episodes (36 M frames), the stability test every 1000 episodes
# from 4000 on with 8000 trajectories, five seeds, the generalisation test at episode 5000.
# Cost: `make reproduce-paper SCALE=paper` prints it per preset before it starts (most of it the overfitting
# preset's wide nets: a GPU or a cluster); what was measured: docs/reproducing.md, docs/results/paper-stability/.
name: paper
episodes: 9000
checkpoint_marks: [1000, 2000, 3000, 4000, 5000, 6000, 7000, 8000, 9000]
eval_marks: [4000, 5000, 6000, 7000, 8000, 9000]
eval_trajectories: 8000
eval_distributions: [train]
seeds: [0, 1, 2, 3, 4]
generalization_episode: 5000
failure_window: 1000
presets: [terminal_constraint, stability, overfitting, generalization]  # what `make reproduce-paper SCALE=paper` runs
