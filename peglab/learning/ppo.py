"""The PPO update, as baselines PPO2 does it (docs/ppo-vs-baselines.md): TorchRL's ClipPPOLoss over shuffled
minibatches of a GAE-processed batch, Adam on actor and critic together, one gradient-norm clip over both.

One iteration of training, top to bottom, is four files: peglab/jobs/train.py (`train_group`'s loop: collect,
update, marks), this one (GAE and the update, in the order they run: `PPOUpdate.__call__`, `ppo_update`,
`forward_backward`), peglab/learning/policy.py (the actor, the critic and the exploration step the collector runs) and
the task's simulator (peglab/envs/<task>/sim.py: one step of the physics). Each speed-up on this path sits behind a
switch of peglab.runtime.speedups, its plain path beside it (here: `fused_adam`, `head_log_prob` (`PegPPOLoss`),
`shared_loss_params`, `no_explained_variance`, `trusted_guards`); with all of them off and `compile=false` the
update is TorchRL's ClipPPOLoss and GAE, torch's Adam and the per-seed clip below, nothing else.

For a replicate group of K seeds (peglab.learning.replicas) every step is per seed: the batch is [K, frames], each
seed's rows are shuffled by its own generator, the loss module (one ClipPPOLoss, `reduction="none"`) normalises the
advantages per seed (`normalize_advantage_exclude_dims=(0,)`), each seed's loss is its own minibatch mean and the
group's loss their sum (so seed k's gradient is its solo loss's), the gradient norm is clipped per seed, and Adam,
being elementwise on the stacked parameters, is K independent optimisers. A lone cell is a group of one.

    batch [K envs, time] -> GAE -> [K, frames] -> num_epochs x num_minibatches updates, each over K minibatches

The `ppo` learner's update (peglab.algos.ppo registers it): `build_update` gives the group's `PPOUpdate`, the one
object peglab.jobs.train calls with each collected batch.
"""

from __future__ import annotations

import math

import torch
from torchrl.modules import IndependentNormal
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from peglab import names
from peglab.algos.ppo import LEARNER, PPOSettings
from peglab.config import RunConfig
from peglab.learning.policy import gaussian_head
from peglab.runtime import speedups
from peglab.runtime.compiling import Trusted, maybe_compile


class PPOUpdate:
    """PPO's update of a replicate group, as peglab.jobs.train calls it with each collected batch [K x num_envs,
    time]: GAE on it, then `ppo_update` on each seed's frames. It holds Adam over the group's stacked parameters
    (`optim`, checkpointed per seed), the loss and GAE (`make_loss`) and the minibatch step (`forward_backward`,
    compiled with `compile`: peglab.runtime.compiling)."""

    def __init__(self, cfg: RunConfig, group, device: torch.device, compiled: bool):
        self.cfg, self.settings = cfg, settings(cfg)
        a = self.settings
        self.params = group.params()
        # fused: Adam's step in one kernel, the same formula as the default step (the plain path), faster
        self.optim = torch.optim.Adam(self.params, lr=a.lr, eps=a.adam_eps, fused=speedups.on("fused_adam") or None)
        self.loss_module, self.gae = make_loss(cfg, group.actor, group.critic)
        self.loss_module.to(device)  # its coefficient buffers live with the networks
        self.names = [*STATS, *([names.LOSS_ENTROPY] if self.loss_module.entropy_bonus else [])]
        # compiled, called with dynamo's full guards for one whole update (every minibatch shape a batch has),
        # then trusting them (peglab.runtime.compiling.Trusted); eager: `forward_backward` itself
        self.forward_backward = Trusted(maybe_compile(forward_backward, "update", compiled),
                                        minibatches_per_update(cfg), compiled,
                                        name="update", before_retry=lambda: self.optim.zero_grad(set_to_none=True))

    def __call__(self, batch, generators: list[torch.Generator]) -> dict[str, list[float]]:
        # GAE: advantages and value targets along each env's time axis
        with torch.no_grad():
            self.gae(batch)
        # update: PPO on each seed's own minibatches; the caller stops a seed whose numbers go non-finite
        return ppo_update(batch.reshape(len(generators), -1), self, generators)


def ppo_update(data, update: PPOUpdate, generators: list[torch.Generator]) -> dict[str, list[float]]:
    """`num_epochs` passes over the [K, frames] batch in `num_minibatches` minibatches of each seed, its rows
    shuffled by its own generator (`generators[k]`); each minibatch: the loss, its backward and the per-seed clip
    (`forward_backward`), then Adam's step (eager: compiling it gained nothing). Returns each statistic's mean per
    seed (a list of K)."""
    a = update.settings
    k, n = data.shape
    sums = None  # float64 running sums, on the batch's device: no host sync per minibatch (one at the end)
    steps = 0
    data = data.select(*loss_keys(update.loss_module))  # only what the loss reads: fewer tensors to gather
    rows = torch.arange(k, device=data.device).unsqueeze(1)
    for _ in range(a.num_epochs):
        perm = torch.stack([torch.randperm(n, generator=g, device=data.device) for g in generators])
        # one gather per epoch; seed s's minibatch j is its rows [j m, (j + 1) m) of it, as perm.split(m)
        shuffled = data.apply(lambda x, perm=perm: x[rows, perm], batch_size=[k, n])
        for start in range(0, n, a.minibatch_size):
            update.optim.zero_grad(set_to_none=True)
            step_stats = update.forward_backward(update.loss_module, update.params, a.max_grad_norm,
                                                 shuffled[:, start:start + a.minibatch_size])
            update.optim.step()
            step_stats = step_stats.double()  # [statistics, K]
            sums = step_stats if sums is None else sums + step_stats
            steps += 1
    return dict(zip(update.names, (sums / steps).tolist(), strict=True))


STATS = (names.LOSS_OBJECTIVE, names.LOSS_CRITIC, names.KL_APPROX, names.CLIP_FRACTION, names.GRAD_NORM)


def forward_backward(loss_module: PegPPOLoss, params: list[torch.nn.Parameter], max_grad_norm: float, minibatch
                     ) -> torch.Tensor:
    """The loss of one minibatch of every seed, its backward and the per-seed gradient clip: the statistics as one
    [statistics, K] tensor (`STATS` order, the entropy last when there is one: `PPOUpdate.names`), so that a
    compiled step returns a single output and never syncs with the host. A module-level function, so that one
    compiled graph serves every group of a process (dynamo guards on the modules' structure, not on which objects
    they are)."""
    out = loss_module(minibatch)
    losses = [out["loss_objective"].mean(-1), out["loss_critic"].mean(-1)]  # each seed's minibatch mean, [K]
    if loss_module.entropy_bonus:
        losses.append(out["loss_entropy"].mean(-1))
    sum(losses).sum().backward()  # seed k's gradient is its own loss's
    grad_norm = clip_grad_norm_per_seed(params, max_grad_norm)
    clip_fraction, kl = loss_module.per_seed_diagnostics()
    stats = [losses[0], losses[1], kl, clip_fraction, grad_norm, *losses[2:]]
    return torch.stack([v.detach() for v in stats])


def clip_grad_norm_per_seed(params: list[torch.nn.Parameter], max_norm: float) -> torch.Tensor:
    """`torch.nn.utils.clip_grad_norm_` for each seed of stacked parameters ([K, ...] each): seed k's gradients,
    over all parameters, scaled by min(1, max_norm / (||g_k|| + 1e-6)). Returns the norms before clipping, [K]."""
    grads = [p.grad for p in params if p.grad is not None]
    k = grads[0].shape[0]
    norms = torch.stack([g.reshape(k, -1).pow(2).sum(-1) for g in grads]).sum(0).sqrt()
    coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(coef.view(k, *([1] * (g.dim() - 1))))
    return norms


def make_loss(cfg: RunConfig, actor, critic) -> tuple[ClipPPOLoss, GAE]:
    a = settings(cfg)
    loss = PegPPOLoss(
        actor, critic, clip_epsilon=a.clip_epsilon, entropy_bonus=a.entropy_coeff > 0,
        entropy_coeff=a.entropy_coeff if a.entropy_coeff > 0 else None, critic_coeff=a.critic_coeff,
        loss_critic_type="l2", normalize_advantage=a.normalize_advantage,
        clip_value=a.clip_epsilon if a.clip_value else None,
        clip_prediction_only=a.clip_value and a.value_clip_rule == "clipped",
        functional=not speedups.on("shared_loss_params"),  # the modules' own parameters: same numbers, cheaper
        log_explained_variance=not speedups.on("no_explained_variance"),  # nothing reads it; it costs each minibatch
        reduction="none",  # per-sample losses, [K, m]: ppo_update takes each seed's mean
        normalize_advantage_exclude_dims=(0,),  # dim 0 is the seed: advantages normalised per seed
    )
    gae = GAE(gamma=a.gamma, lmbda=a.lmbda, value_network=critic, average_gae=False)
    return loss, gae


def loss_keys(loss_module: ClipPPOLoss) -> list:
    """The batch entries a ClipPPOLoss reads when the advantage is precomputed (GAE ran on the batch)."""
    tk = loss_module.tensor_keys
    modules = (loss_module.actor_network, loss_module.critic_network)
    return list(dict.fromkeys([*(k for m in modules for k in m.in_keys), tk.action, tk.sample_log_prob,
                               tk.advantage, tk.value_target, tk.value]))


class PegPPOLoss(ClipPPOLoss):
    """ClipPPOLoss reading the current policy's log-prob straight from the actor's Gaussian head (the speed-up
    `speedups.head_log_prob`; off, ClipPPOLoss's own path through ProbabilisticActor.get_dist).

    `_get_cur_log_prob` is the hook TorchRL's PPO losses name for custom log-prob logic. This one builds the very
    distribution `ProbabilisticActor.get_dist` builds (IndependentNormal(loc, scale) of the head's outputs), so the
    loss, its gradients and every statistic are the same numbers (tests/test_collection.py checks them bit for bit),
    without the TensorDictModule round trips (a few percent of a narrow minibatch's forward+backward:
    docs/performance.md, "Measurements behind design choices in the code")."""

    def __init__(self, *args, clip_prediction_only: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        self.head_log_prob = speedups.on("head_log_prob")
        self.clip_prediction_only = clip_prediction_only  # algo.value_clip_rule=clipped
        if self.clip_value is not None:  # a Python float, not ClipPPOLoss's 0-d buffer: `if self.clip_value:` in
            clip = float(self.clip_value)  # loss_critic is then no data-dependent branch, which torch.compile
            del self._buffers["clip_value"]  # cannot trace (same numbers: clamp casts it to the tensor's dtype)
            self.clip_value = clip

    def _critic_loss_inputs(self, target_return, state_value, old_state_value):
        """With `clip_prediction_only` (SB3's rule), the prediction is the clipped one, V_old + clamp(V - V_old):
        ClipPPOLoss's max of (R - V)^2 and (R - V_clip)^2 then compares V_clip with itself, so the loss is
        (R - V_clip)^2 alone, with no gradient where the clamp binds."""
        if self.clip_prediction_only:
            state_value = old_state_value + (state_value - old_state_value).clamp(-self.clip_value, self.clip_value)
        return target_return, state_value, old_state_value

    def _get_cur_log_prob(self, tensordict, params=None):
        # the plain path (speedups.head_log_prob off), a functional copy or target parameters: TorchRL's own
        if not self.head_log_prob or params is not None or self.functional:
            return super()._get_cur_log_prob(tensordict, params)
        action = tensordict.get(self.tensor_keys.action)
        if action.requires_grad:
            raise RuntimeError(f"tensordict stored {self.tensor_keys.action} requires grad.")
        loc, scale = gaussian_head(self.actor_network)(*(tensordict.get(k) for k in self.actor_network.in_keys))
        dist = IndependentNormal(loc, scale)
        return dist.log_prob(action), dist, False

    def _log_weight(self, tensordict, adv_shape):
        """As ClipPPOLoss's, keeping the per-sample log-ratio and KL estimate for statistics per seed (the loss's
        own clip_fraction and kl_approx are means over the whole group)."""
        out = super()._log_weight(tensordict, adv_shape=adv_shape)
        self.last_log_weight, self.last_kl = out[0].detach(), out[2].detach()
        return out

    def per_seed_diagnostics(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(clip fraction, approximate KL) of the last forward, each [K]: means over each seed's minibatch."""
        lw, kl = self.last_log_weight, self.last_kl
        clipped = (lw.clamp(*self._clip_bounds) != lw).to(lw.dtype)
        return clipped.reshape(lw.shape[0], -1).mean(-1), kl.reshape(kl.shape[0], -1).mean(-1)


def settings(cfg: RunConfig) -> PPOSettings:
    """PPO's settings of a config's `algo` section, typed (their derived `minibatch_size`, `critic_coeff`)."""
    return LEARNER.settings_of(cfg.algo)


def minibatches_per_update(cfg: RunConfig) -> int:
    """The minibatch steps of one `ppo_update` (its epochs times its minibatch slices of a seed's frames)."""
    a = settings(cfg)
    return a.num_epochs * math.ceil(a.frames_per_batch / a.minibatch_size)


def build_update(cfg: RunConfig, group, device: torch.device, compiled: bool) -> PPOUpdate:
    """The `ppo` learner's update (peglab.algos.registry.Learner.update)."""
    return PPOUpdate(cfg, group, device, compiled)
