"""A compact pure-torch PPO: the yardstick of `benchmarks/bench.py`. Not used by peglab.

It implements, with nothing but torch (no TorchRL, no tensordict), the algorithm and settings of peglab's PPO cell
(`peglab/jobs/train.py`, `peglab/learning/ppo.py`, `conf/algo/ppo_tc.yaml`), so that the benchmark can say how far
peglab's training loop is from the eager-torch limit of the same work:

- env: `peglab.envs.peg.sim.PegSim` itself, `env.num_envs` (16) trajectories stepped as one batch, truncated after
  `env.train_horizon` steps and restarted as TorchRL's collector does (`PegSim.reset(mask)`); input [e, sigma]
  (or [e] without `algo.integral_input`);
- randomness: the global torch generator, consumed in peglab's order (network init; per step one normal draw for
  the action; per epoch one `randperm`), and the trajectories of the env's generator from its second draw, as
  peglab's collector sees them: the same seed gives the same run (to float rounding, the test checks it);
- networks: as `peglab.learning.policy` builds them, built in the same order after `torch.manual_seed(seed)` (so the
same
  seed gives the same initial weights): `depth` x `width` tanh MLPs for the actor's mean and the critic, a
  state-independent log-std (`algo.init_log_std`), an unsquashed Gaussian sampled as `loc + std * N(0, 1)`;
  initialised as baselines PPO2 (`net.init=orthogonal`: hidden weights orthogonal with gain sqrt 2, the mean's
  output layer gain 0.01, the value's 1, biases 0) or left at nn.Linear's default (`net.init=torch_default`);
- a batch: `algo.frames_per_batch` (2048) frames = 16 envs x 128 steps, on [envs, time];
- GAE(`gamma`, `lmbda`) on [envs, time] as TorchRL's `GAE` does it for peglab: the value of the pre-reset next
  state is always bootstrapped (a time limit is never a termination), the recursion stops at `done`, and the
  batch's last step bootstraps from its next state; value target = advantage + value;
- update: `num_epochs` (10) passes of `num_minibatches` (4) shuffled minibatches over the flat batch; per minibatch
  the advantage is standardised (mean, unbiased std), the clipped objective uses ratio bounds (1 -/+
  `clip_epsilon`) and the value loss is `critic_coeff * mean(max((V - R)^2, (V_clip - R)^2))` with
  V_clip = V_old + clamp(V - V_old, -clip_epsilon, clip_epsilon) (ClipPPOLoss with `clip_value`);
  one global grad-norm clip (`max_grad_norm`) over actor and critic, then Adam(`lr`, eps=`adam_eps`).

`tests/test_bench_reference.py` checks the GAE and the loss against TorchRL's on the same batch. The settings are
read from a peglab `RunConfig`, so both sides always train with the same values.
"""

from __future__ import annotations

import math
import time

import torch
from torch import nn

from peglab.algos.ppo import LEARNER
from peglab.config import RunConfig
from peglab.envs.peg.sim import PegSim

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def mlp(n_in: int, n_out: int, width: int, depth: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(depth):
        layers += [nn.Linear(n_in if i == 0 else width, width), nn.Tanh()]
    return nn.Sequential(*layers, nn.Linear(width if depth else n_in, n_out))


def ortho_init_(net: nn.Sequential, gains: tuple[float, float]) -> nn.Sequential:
    """baselines' `ortho_init`: each linear layer orthogonal with gains[0] (hidden) or gains[1] (the last), bias 0."""
    layers = [m for m in net.modules() if isinstance(m, nn.Linear)]
    for i, layer in enumerate(layers):
        torch.nn.init.orthogonal_(layer.weight, gains[i == len(layers) - 1])
        layer.bias.data.zero_()
    return net


def gaussian_log_prob(action: torch.Tensor, loc: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(action; loc, exp(log_std)), summed over the action dims."""
    return (-0.5 * ((action - loc) / log_std.exp()).pow(2) - log_std - LOG_SQRT_2PI).sum(-1)


def gae(reward: torch.Tensor, value: torch.Tensor, next_value: torch.Tensor, done: torch.Tensor,
        gamma: float, lmbda: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(advantage, value target) on [envs, time] tensors; `done` (bool) stops the recursion, never the bootstrap."""
    delta = reward + gamma * next_value - value
    carry = gamma * lmbda * (~done).to(reward.dtype)
    adv = torch.empty_like(reward)
    last = torch.zeros_like(reward[:, 0])
    for t in reversed(range(reward.shape[1])):
        last = delta[:, t] + carry[:, t] * last
        adv[:, t] = last
    return adv, adv + value


class ReferencePPO:
    """PPO on `PegSim` with peglab's settings; `iteration()` collects one batch and runs the update on it."""

    def __init__(self, cfg: RunConfig, seed: int | None = None):
        a, net = cfg.algo, cfg.net
        if a.name not in ("ppo", "ppo_tc") or a.entropy_coeff > 0 or not (a.clip_value and a.normalize_advantage) \
                or a.value_clip_rule != "max":
            raise ValueError("the reference implements unconstrained PPO with peglab's clip_value "
                             "(value_clip_rule=max) and normalize_advantage, without an entropy bonus")
        self.cfg = cfg
        seed = cfg.seed if seed is None else seed
        torch.manual_seed(seed)
        self.sim = PegSim(cfg.env, cfg.env.num_envs, seed=seed)
        self.sim.reset()  # as in peglab, where TaskEnv draws once when built and the Collector's first reset again
        self.n_in = 4 if a.integral_input else 2
        if net.init not in ("orthogonal", "torch_default"):
            raise ValueError(f"net.init={net.init!r}: the reference knows orthogonal and torch_default")
        ortho = net.init == "orthogonal"
        self.actor = mlp(self.n_in, 2, net.actor, net.depth)  # built in peglab's order: actor mean, critic
        if ortho:
            ortho_init_(self.actor, (math.sqrt(2), 0.01))
        self.log_std = nn.Parameter(torch.full((2,), float(a.init_log_std)))
        self.critic = mlp(self.n_in, 1, net.critic, net.depth)
        if ortho:
            ortho_init_(self.critic, (math.sqrt(2), 1.0))
        self.params = [self.log_std, *self.actor.parameters(), *self.critic.parameters()]
        self.optim = torch.optim.Adam(self.params, lr=a.lr, eps=a.adam_eps)
        self.steps = a.frames_per_batch // cfg.env.num_envs
        self.log_bounds = (math.log1p(-a.clip_epsilon), math.log1p(a.clip_epsilon))
        self.running = torch.zeros(cfg.env.num_envs)
        self.episode_returns: list[float] = []
        self.frames = 0

    def obs(self) -> torch.Tensor:
        s = self.sim.state
        return torch.cat([s.error, s.error_integral], -1) if self.n_in == 4 else s.error

    @torch.no_grad()
    def collect(self) -> dict[str, torch.Tensor]:
        n, T = self.sim.n, self.steps
        obs, nxt = torch.empty(n, T, self.n_in), torch.empty(n, T, self.n_in)
        act, logp = torch.empty(n, T, 2), torch.empty(n, T)
        rew, done = torch.empty(n, T), torch.empty(n, T, dtype=torch.bool)
        std, o = self.log_std.exp(), self.obs()
        for t in range(T):
            loc = self.actor(o)
            a = loc + torch.randn_like(loc) * std
            obs[:, t], act[:, t], logp[:, t] = o, a, gaussian_log_prob(a, loc, self.log_std)
            rew[:, t] = self.sim.step(a)
            o = nxt[:, t] = self.obs()
            d = done[:, t] = self.sim.state.step >= self.cfg.env.train_horizon
            if d.any():  # TorchRL's partial reset; here all envs reach the time limit together
                self.sim.reset(d)
                o = self.obs()
        self._count_episodes(rew, done)
        return {"obs": obs, "next_obs": nxt, "action": act, "log_prob": logp, "reward": rew, "done": done}

    def _count_episodes(self, rew: torch.Tensor, done: torch.Tensor) -> None:
        if not done.any():
            self.running += rew.sum(1)
            return
        for t in range(rew.shape[1]):
            self.running += rew[:, t]
            for i in done[:, t].nonzero().flatten().tolist():
                self.episode_returns.append(float(self.running[i]))
                self.running[i] = 0.0

    @torch.no_grad()
    def advantages(self, b: dict[str, torch.Tensor]) -> None:
        b["value"] = self.critic(b["obs"]).squeeze(-1)
        next_value = self.critic(b["next_obs"]).squeeze(-1)
        b["advantage"], b["value_target"] = gae(b["reward"], b["value"], next_value, b["done"],
                                                self.cfg.algo.gamma, self.cfg.algo.lmbda)

    def loss(self, obs, action, log_prob, advantage, value_target, value) -> tuple[torch.Tensor, torch.Tensor]:
        """(objective, value loss) of one minibatch, as ClipPPOLoss computes them for peglab."""
        a = LEARNER.settings_of(self.cfg.algo)  # PPO's settings, typed: critic_coeff
        adv = (advantage - advantage.mean()) / advantage.std().clamp_min(torch.finfo(torch.float).resolution)
        log_w = gaussian_log_prob(action, self.actor(obs), self.log_std) - log_prob
        objective = -torch.min(log_w.exp() * adv, log_w.clamp(*self.log_bounds).exp() * adv).mean()
        v = self.critic(obs).squeeze(-1)
        v_clip = value + (v - value).clamp(-a.clip_epsilon, a.clip_epsilon)
        value_loss = a.critic_coeff * torch.max((v - value_target).pow(2), (v_clip - value_target).pow(2)).mean()
        return objective, value_loss

    def update(self, b: dict[str, torch.Tensor]) -> None:
        a = LEARNER.settings_of(self.cfg.algo)  # PPO's settings, typed: minibatch_size
        keys = ("obs", "action", "log_prob", "advantage", "value_target", "value")
        flat = [b[k].flatten(0, 1) for k in keys]
        for _ in range(a.num_epochs):
            for idx in torch.randperm(flat[0].shape[0]).split(a.minibatch_size):
                objective, value_loss = self.loss(*(x[idx] for x in flat))
                self.optim.zero_grad(set_to_none=True)
                (objective + value_loss).backward()
                torch.nn.utils.clip_grad_norm_(self.params, a.max_grad_norm)
                self.optim.step()

    def iteration(self) -> int:
        """Collect one batch, compute GAE, update; return the frames collected."""
        batch = self.collect()
        self.advantages(batch)
        self.update(batch)
        self.frames += batch["reward"].numel()
        return batch["reward"].numel()

    def train(self, iterations: int) -> list[float]:
        """Run `iterations` iterations; return time.perf_counter() at the end of each."""
        stamps = []
        for _ in range(iterations):
            self.iteration()
            stamps.append(time.perf_counter())
        return stamps
