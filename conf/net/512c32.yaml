# 512c32: the overfitting experiment's last row: a 3x512 actor with a 3x32 critic (SPEC §5).
actor: 512  # hidden width of the actor
critic: 32  # hidden width of the critic
depth: 3  # hidden layers
activation: tanh
