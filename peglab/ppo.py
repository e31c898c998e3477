"""The PPO update, as baselines PPO2 does it (docs/ppo-vs-baselines.md): TorchRL's ClipPPOLoss over shuffled
minibatches of a GAE-processed batch, Adam on actor and critic together, one global gradient-norm clip.

    batch [envs, time] -> GAE (value targets, advantages) -> flat batch -> num_epochs x num_minibatches updates
"""

from __future__ import annotations

import math

import torch
from torchrl.modules import IndependentNormal
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from peglab import names
from peglab.config import RunConfig
from peglab.policy import gaussian_head


class PegPPOLoss(ClipPPOLoss):
    """ClipPPOLoss reading the current policy's log-prob straight from the actor's Gaussian head.

    `_get_cur_log_prob` is the hook TorchRL's PPO losses name for custom log-prob logic. This one builds the very
    distribution `ProbabilisticActor.get_dist` builds (IndependentNormal(loc, scale) of the head's outputs), so the
    loss, its gradients and every statistic are the same numbers (tests/test_collection.py checks them bit for bit),
    without the TensorDictModule round trips (measured: ~0.1 ms, 5%, off a 2.1 ms minibatch forward+backward at 3x32;
    nothing measurable at 3x256)."""

    def _get_cur_log_prob(self, tensordict, params=None):
        if params is not None or self.functional:  # a functional copy or target parameters: TorchRL's own path
            return super()._get_cur_log_prob(tensordict, params)
        action = tensordict.get(self.tensor_keys.action)
        if action.requires_grad:
            raise RuntimeError(f"tensordict stored {self.tensor_keys.action} requires grad.")
        loc, scale = gaussian_head(self.actor_network)(*(tensordict.get(k) for k in self.actor_network.in_keys))
        dist = IndependentNormal(loc, scale)
        return dist.log_prob(action), dist, False


def make_loss(cfg: RunConfig, actor, critic) -> tuple[ClipPPOLoss, GAE]:
    a = cfg.algo
    loss = PegPPOLoss(
        actor, critic, clip_epsilon=a.clip_epsilon, entropy_bonus=a.entropy_coeff > 0,
        entropy_coeff=a.entropy_coeff if a.entropy_coeff > 0 else None, critic_coeff=a.critic_coeff,
        loss_critic_type="l2", normalize_advantage=a.normalize_advantage,
        clip_value=a.clip_epsilon if a.clip_value else None,
        functional=False,  # the modules' own parameters, not a functional copy: same numbers, ~8% less per minibatch
        log_explained_variance=False,  # nothing reads it: ~3% less per 3x32 minibatch forward+backward
    )
    gae = GAE(gamma=a.gamma, lmbda=a.lmbda, value_network=critic, average_gae=False)
    return loss, gae


def loss_keys(loss_module: ClipPPOLoss) -> list:
    """The batch entries a ClipPPOLoss reads when the advantage is precomputed (GAE ran on the batch)."""
    tk = loss_module.tensor_keys
    modules = (loss_module.actor_network, loss_module.critic_network)
    return list(dict.fromkeys([*(k for m in modules for k in m.in_keys), tk.action, tk.sample_log_prob,
                               tk.advantage, tk.value_target, tk.value]))


def ppo_update(data, loss_module: ClipPPOLoss, optim: torch.optim.Optimizer, params: list[torch.nn.Parameter],
               cfg: RunConfig) -> dict[str, float]:
    """`num_epochs` passes over the flat batch in `num_minibatches` shuffled minibatches; mean statistics."""
    a = cfg.algo
    sums = None  # float64 running sums, on the batch's device: no host sync per minibatch (one at the end)
    n = data.shape[0]
    steps = 0
    data = data.select(*loss_keys(loss_module))  # only what the loss reads: fewer tensors to gather per minibatch
    for _ in range(a.num_epochs):
        perm = torch.randperm(n, device=data.device)
        shuffled = data[perm]  # one gather per epoch; minibatch j is rows [j m, (j + 1) m) of it, as perm.split(m)
        for start in range(0, n, a.minibatch_size):
            out = loss_module(shuffled[start:start + a.minibatch_size])
            total = out["loss_objective"] + out["loss_critic"]
            if "loss_entropy" in out.keys():
                total = total + out["loss_entropy"]
            optim.zero_grad(set_to_none=True)
            total.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(params, a.max_grad_norm, foreach=True)
            optim.step()
            stats = {names.LOSS_OBJECTIVE: out["loss_objective"], names.LOSS_CRITIC: out["loss_critic"],
                     names.KL_APPROX: out["kl_approx"], names.CLIP_FRACTION: out["clip_fraction"],
                     names.GRAD_NORM: grad_norm}
            if "loss_entropy" in out.keys():
                stats[names.LOSS_ENTROPY] = out["loss_entropy"]
            step_stats = torch.stack([v.detach().mean() for v in stats.values()]).double()
            sums = step_stats if sums is None else sums + step_stats
            steps += 1
    result = dict(zip(stats, (sums / steps).tolist(), strict=True))
    for k, v in result.items():
        if not math.isfinite(v):
            raise FloatingPointError(f"non-finite {k} = {v} in the PPO update")
    return result


def finished_episodes(reward: torch.Tensor, done: torch.Tensor, running: torch.Tensor) -> list[float]:
    """Returns of the episodes that ended in this [envs, time] batch, in (time, env) order; updates `running`."""
    returns: list[float] = []
    cum = reward.cumsum(dim=1)
    base = torch.zeros_like(running)
    ends = done.nonzero().tolist()
    for env_idx, t in sorted(ends, key=lambda e: (e[1], e[0])):
        returns.append(float(running[env_idx] + cum[env_idx, t] - base[env_idx]))
        running[env_idx] = 0.0
        base[env_idx] = cum[env_idx, t]
    running += cum[:, -1] - base
    return returns
