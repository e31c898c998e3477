"""Any task as a batched TorchRL environment (`batch_size=[num_envs]`), a thin adapter over the task's simulator.

Observations: the task's error key (e_k) and integral key (sigma_k), both [num_envs, channels]; a policy chooses
which to read. Time limit: `truncated` (and `done`) after `horizon` steps, never `terminated` (no early
termination: every trajectory runs its horizon, as the paper's).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from peglab.envs.registry import TaskConfig, task
from peglab.runtime import speedups


class TaskEnv(EnvBase):
    """`num_envs` independent trajectories of the task `cfg.name` stepped as one batch."""

    batch_locked = True

    def __init__(self, cfg: TaskConfig, *, num_envs: int | None = None, seed: int | list[int],
                 distribution: str = "train",
                 horizon: int | None = None, device: torch.device | str = "cpu"):
        # a list of K seeds: a replicate group's env, num_envs trajectories per seed (the task's simulator)
        n = (cfg.num_envs if num_envs is None else num_envs) * (1 if isinstance(seed, int) else len(seed))
        super().__init__(batch_size=torch.Size([n]), device=torch.device(device))
        self.cfg = cfg
        self.horizon = cfg.train_horizon if horizon is None else horizon
        self.task = task(cfg.name)
        self.sim = self.task.simulator()(cfg, n, seed=seed, distribution=distribution, device=self.device)
        self._resume_pending = False
        self._unchecked = speedups.on("unchecked_tensordicts")
        shape = (n, len(self.task.channels))
        self.observation_spec = Composite(
            {k: Unbounded(shape, device=self.device) for k in self.task.observation_keys(True)},
            shape=(n,), device=self.device,
        )
        self.action_spec = Unbounded((n, self.task.actions), device=self.device)
        self.reward_spec = Unbounded((n, 1), device=self.device)
        done = Categorical(2, (n, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=done, terminated=done.clone(), truncated=done.clone(), shape=(n,),
                                   device=self.device)

    def _observation(self) -> dict[str, torch.Tensor]:
        s = self.sim.state
        return {self.task.error_key: s.error, self.task.integral_key: s.error_integral}

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        if self._resume_pending:  # the first reset after load_state_dict hands back the restored state
            self._resume_pending = False
        else:
            mask = None
            if tensordict is not None and "_reset" in tensordict.keys():
                mask = tensordict.get("_reset").reshape(self.batch_size)
            self.sim.reset(mask)
        false = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return TensorDict({**self._observation(), "done": false, "terminated": false.clone(),
                           "truncated": false.clone()}, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward = self.sim.step(tensordict.get("action"))
        truncated = (self.sim.state.step >= self.horizon).unsqueeze(-1)
        # _new_unsafe: every entry is a fresh tensor of this batch size on this device, so TensorDict's per-key
        # validation (a measurable share of a 16-env step) is skipped; tests/test_env.py checks the output
        build = TensorDict._new_unsafe if self._unchecked else TensorDict  # speedups.unchecked_tensordicts
        return build({
            **self._observation(), "reward": reward.unsqueeze(-1), "done": truncated.clone(),
            "terminated": torch.zeros_like(truncated), "truncated": truncated,
        }, batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            for k, g in enumerate(self.sim.generators):
                g.manual_seed(seed + k)

    # Each seed's part of the env (trajectories, generator) travels in its own checkpoint; after loading them, the
    # collector's initial reset returns the restored observation instead of drawing new trajectories.
    def block_state(self, k: int) -> dict:
        return self.sim.block_state(k)

    def load_blocks(self, blocks: list[dict]) -> None:
        self.sim.from_blocks(blocks)
        self._resume_pending = True
