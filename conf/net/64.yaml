# 64: 3 hidden layers of 64 tanh units for the actor and, unless net.critic says otherwise, the critic.
actor: 64  # hidden width of the actor (the paper's 3x64)
critic: ${.actor}  # hidden width of the critic; override alone with net.critic=32
depth: 3  # hidden layers
activation: tanh
