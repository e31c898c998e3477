# PPO with the soft terminal constraint: policy and critic read [e, sigma] (the paper's "PPO" in V-E).
# Settings: paper Table I, the rest as OpenAI baselines PPO2.
name: ppo_tc
integral_input: true  # policy input [e, sigma], sigma = dt * sum of e including the current one
frames_per_batch: 2048  # baselines' nsteps=2048 with 1 env; here num_envs envs x (2048 / num_envs) steps
num_epochs: 10  # optimisation epochs per batch
num_minibatches: 4  # minibatches per epoch (512 frames each)
lr: 1.0e-4  # Adam learning rate, constant
adam_eps: 1.0e-5  # Adam epsilon (baselines)
clip_epsilon: 0.1  # PPO clip range
clip_value: true  # clip the value update with clip_epsilon too (baselines)
value_clip_rule: max  # with clip_value: max = the larger of the unclipped and clipped losses (baselines, TorchRL);
  # clipped = the clipped prediction's loss alone (Stable-Baselines3), an ablation of that difference
vf_coef: 1.0  # the paper's "vf coefficient": weight on 0.5 (V - R)^2 as in baselines
entropy_coeff: 0.0  # entropy bonus (off)
max_grad_norm: 0.5  # global gradient-norm clip over actor and critic
gamma: 0.99  # discount; GAE is computed on the [envs, time] batch with these, never the loss's defaults
lmbda: 0.95  # GAE lambda
normalize_advantage: true  # advantages normalised per minibatch (baselines)
init_log_std: 0.0  # initial log-std of the state-independent Gaussian head (baselines: 0)
