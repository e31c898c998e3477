"""What every task's simulator shares: N trajectories advanced together, drawn from generators it owns.

`BatchedSim` holds N independent trajectories as tensors of shape [N] (or [N, d]) and advances all of them with
one call, with no Python loop over trajectories. Per-trajectory parameters, goals and initial states come from a
`torch.Generator` per seed, so a seed fixes every trajectory. A task subclasses it with its physics as pure static
functions of tensors (`sample`, `initial`, `advance`, `outputs`: the evaluation rollout compiles `advance` with
the policy) and a state dataclass with `error`, `error_integral` and `step` among its fields; `peglab.envs.env`
adapts it to TorchRL, the evaluation rollout drives it directly.

`seed` a list of K seeds: a replicate group's env (peglab.learning.replicas), N / K trajectories per seed in seed-major
blocks, block k drawn from seed k's own generator, so each block is the very env a lone cell of that seed steps.
`block_state(k)` / `from_blocks` carry one seed's part in and out of its own checkpoint.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields
from typing import Any

import torch


class BatchedSim:
    state_class: type  # the task's state dataclass (its fields are what a checkpoint holds)

    def __init__(self, cfg: Any, n: int, *, seed: int | Sequence[int], distribution: str = "train",
                 device: torch.device | str = "cpu", trajectories: dict[str, torch.Tensor] | None = None):
        self.cfg = cfg
        self.n = n
        self.distribution = distribution
        self.device = torch.device(device)
        seeds = [seed] if isinstance(seed, int) else list(seed)
        if not seeds or n % len(seeds):
            raise ValueError(f"{n} trajectories do not split into {len(seeds)} equal blocks, one per seed")
        self.generators = [torch.Generator(device=self.device).manual_seed(int(s)) for s in seeds]
        self.dt = float(cfg.dt)
        self.plant = self.make_plant(cfg, self.device)
        self.traj: dict[str, torch.Tensor] = {}
        self.state = None
        if trajectories is None:
            self.reset()
        else:  # given trajectories (e.g. the same draws repeated for every gain of a landscape row)
            self.traj = {k: v.to(self.device) for k, v in trajectories.items()}
            self._start(None)

    # --------------------------------------------------------------------------------- what a task supplies
    @staticmethod
    def make_plant(cfg: Any, device: torch.device, dtype: torch.dtype = torch.float32) -> Any:
        """The constants of one step, as `advance` reads them, in `dtype` (the audit solves in float64)."""
        raise NotImplementedError

    @staticmethod
    def sample(cfg: Any, n: int, gen: torch.Generator, distribution: str, device: torch.device
               ) -> dict[str, torch.Tensor]:
        """Parameters, goals and initial states of n trajectories (a dict of [n] tensors)."""
        raise NotImplementedError

    @staticmethod
    def initial(traj: dict[str, torch.Tensor], n: int, dt: float, device: torch.device) -> Any:
        """The state of trajectories `traj` at step 0."""
        raise NotImplementedError

    @staticmethod
    def advance(state: Any, traj: dict[str, torch.Tensor], u: torch.Tensor, plant: Any) -> tuple[Any, torch.Tensor]:
        """One dt of every trajectory under commands u: the next state and the rewards [N] (pure)."""
        raise NotImplementedError

    @staticmethod
    def outputs(state: Any) -> torch.Tensor:
        """The plant's outputs [N, len(task.outputs)] (where a trajectory ends: eval.csv's final_<output>)."""
        raise NotImplementedError

    # ---- the closed loop as the stability audit sees it (peglab.stability): the loop state xi = (y, sigma_k-1),
    # y the plant's own state (`loop_dims` values), sigma the integral of the error; every function works on
    # batches [N, ...] and on one trajectory's 0-dim values alike (the audit's Jacobians vmap over trajectories)
    loop_dims: int  # the size of y

    @staticmethod
    def loop_plant(state: Any) -> torch.Tensor:
        """y [..., loop_dims] of a state."""
        raise NotImplementedError

    @staticmethod
    def error_of(y: torch.Tensor, traj: dict[str, torch.Tensor]) -> torch.Tensor:
        """The tracking error e [..., channels] at plant state y."""
        raise NotImplementedError

    @staticmethod
    def at(y: torch.Tensor, error: torch.Tensor, sigma: torch.Tensor, u_prev: torch.Tensor) -> Any:
        """A state at plant state y with that error, integral and previous command (for `advance`)."""
        raise NotImplementedError

    @staticmethod
    def goal(traj: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(y*, u*): the plant state at the goal (e = 0) and the command that holds it there, unclipped."""
        raise NotImplementedError

    @staticmethod
    def clip(u: torch.Tensor, plant: Any) -> torch.Tensor:
        """The command as the plant applies it."""
        raise NotImplementedError

    @staticmethod
    def passes(u: torch.Tensor, plant: Any) -> torch.Tensor:
        """Where each of u's values passes the clip unchanged (strictly inside the box), bool."""
        raise NotImplementedError

    @staticmethod
    def rates(traj: dict[str, torch.Tensor], plant: Any) -> torch.Tensor:
        """[N, loop_dims]: how far y moves per step per unit of its drive (the residual F(y) - y divided by it
        reads in the drive's units, so one Newton tolerance means the same in every row)."""
        raise NotImplementedError

    @staticmethod
    def commanded(u: torch.Tensor, traj: dict[str, torch.Tensor]) -> torch.Tensor | None:
        """The plant state a constant (clipped) command u holds, where there is one (a second start for the audit's
        equilibrium search); None where a constant command holds no state."""
        return None

    # ----------------------------------------------------------------------------------------------- plumbing
    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Start new trajectories: all of them, or those where the boolean [N] `mask` is set."""
        per_seed = self.n // len(self.generators)
        draws = [self.sample(self.cfg, per_seed, g, self.distribution, self.device) for g in self.generators]
        fresh = draws[0] if len(draws) == 1 else {k: torch.cat([d[k] for d in draws]) for k in draws[0]}
        if mask is None or self.state is None:
            self.traj = fresh
        else:
            self.traj = {k: torch.where(mask, fresh[k], v) for k, v in self.traj.items()}
        self._start(mask)

    def _start(self, mask: torch.Tensor | None) -> None:
        """Put the trajectories selected by `mask` (all if None) at their initial state."""
        state = self.initial(self.traj, self.n, self.dt, self.device)
        if mask is not None and self.state is not None:
            old = self.state
            state = type(state)(**{f.name: torch.where(_rows(mask, getattr(state, f.name)), getattr(state, f.name),
                                                       getattr(old, f.name)) for f in fields(state)})
        self.state = state

    def step(self, u: torch.Tensor) -> torch.Tensor:
        """Apply commands u; advance one dt; return the rewards r_k [N]."""
        self.state, reward = self.advance(self.state, self.traj, u, self.plant)
        return reward

    # ------------------------------------------------------------------------------------------ checkpointing
    def block_state(self, k: int) -> dict:
        """Seed k's block: its generator, trajectories and state (what a lone cell of that seed would save)."""
        per_seed = self.n // len(self.generators)
        rows = slice(k * per_seed, (k + 1) * per_seed)
        s = self.state
        return {
            "generator": self.generators[k].get_state(),
            "traj": {name: v[rows].clone() for name, v in self.traj.items()},
            "state": {f.name: getattr(s, f.name)[rows].clone() for f in fields(s)},
        }

    def from_blocks(self, blocks: list[dict]) -> None:
        """Restore every seed's block (`block_state`'s dicts, in seed order)."""
        if len(blocks) != len(self.generators):
            raise ValueError(f"{len(blocks)} saved blocks for a group of {len(self.generators)} seeds")
        for g, b in zip(self.generators, blocks, strict=True):
            g.set_state(b["generator"].cpu())  # generator states are CPU byte tensors on every device
        self.traj = {k: torch.cat([b["traj"][k] for b in blocks]).to(self.device) for k in blocks[0]["traj"]}
        self.state = self.state_class(**{k: torch.cat([b["state"][k] for b in blocks]).to(self.device)
                                         for k in blocks[0]["state"]})


def _rows(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """The [N] row mask shaped to broadcast over a state field [N, ...]."""
    return mask.reshape(-1, *([1] * (like.dim() - 1)))
