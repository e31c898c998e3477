# quick: enough training to see learning on 2 cores (~7 min per 3x32 cell, one thread); evaluation on 1000
# trajectories.
name: quick
episodes: 800
checkpoint_marks: [200, 400, 600, 800]
eval_marks: [400, 800]
eval_trajectories: 1000
eval_distributions: [train]
