# 512c32: the overfitting experiment's last row: a 3x512 actor with a 3x32 critic (the paper's V-E-3).
actor: 512  # hidden width of the actor
critic: 32  # hidden width of the critic
depth: 3  # hidden layers
activation: tanh
init: orthogonal  # orthogonal: baselines PPO2 (hidden gain sqrt 2, actor-mean output 0.01, value output 1, biases 0;
  # docs/ppo-vs-baselines.md) | torch_default: nn.Linear's own init (an ablation: PPO then settles without contact). C-PPO's
  # constrained mean keeps its own init (algo.constraint.init_std); its critic follows this key
