# 512: 3 hidden layers of 512 tanh units for the actor and, unless net.critic says otherwise, the critic.
actor: 512  # hidden width of the actor (the paper's 3x512)
critic: ${.actor}  # hidden width of the critic; override alone with net.critic=32
depth: 3  # hidden layers
activation: tanh
