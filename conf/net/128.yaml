# 128: 3 hidden layers of 128 tanh units for the actor and, unless net.critic says otherwise, the critic.
actor: 128  # hidden width of the actor (the paper's 3x128)
critic: ${.actor}  # hidden width of the critic; override alone with net.critic=32
depth: 3  # hidden layers
activation: tanh
