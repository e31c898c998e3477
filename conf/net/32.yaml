# 32: 3 hidden layers of 32 tanh units for the actor and, unless net.critic says otherwise, the critic.
actor: 32  # hidden width of the actor (the paper's 3x32)
critic: ${.actor}  # hidden width of the critic; override alone with net.critic=32
depth: 3  # hidden layers
activation: tanh
