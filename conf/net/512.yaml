# 512: 3 hidden layers of 512 tanh units for the actor and, unless net.critic says otherwise, the critic.
actor: 512  # hidden width of the actor (the paper's 3x512)
critic: ${.actor}  # hidden width of the critic; override alone with net.critic=32
depth: 3  # hidden layers
activation: tanh
init: orthogonal  # orthogonal: baselines PPO2 (hidden gain sqrt 2, actor-mean output 0.01, value output 1, biases 0;
  # docs/ppo-vs-baselines.md) | torch_default: nn.Linear's own init (an ablation: PPO then settles without contact). C-PPO's
  # constrained mean keeps its own init (algo.constraint.init_std); its critic follows this key
