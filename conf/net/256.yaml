# 256: 3 hidden layers of 256 tanh units for the actor and, unless net.critic says otherwise, the critic.
actor: 256  # hidden width of the actor (the paper's 3x256)
critic: ${.actor}  # hidden width of the critic; override alone with net.critic=32
depth: 3  # hidden layers
activation: tanh
