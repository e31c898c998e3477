"""The other implementations of ppo_tc that `benchmarks/learning.py` trains beside peglab, episode by episode:
`reference` (benchmarks/reference_ppo.py) and `sb3` (benchmarks/sb3_ppo.py). Each trains to a number of episodes and
gives its returns, its whole training curve (`curve`: per episode the batch it ended in and its return), its mean
action (`actor`), its action std and its weights (`weights`: actor, critic and log-std, no optimiser state;
`load_weights` puts them back); one that can stop and go on has `save(path, out)`, `restore(cfg, path)` and a
`resume_every` (the episodes between points where a save holds no half-done episode), the others
`resume_every = None`. `read_run` reads a run's file back (the JSON, or the state of one going on)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import torch


class MeanAction(torch.nn.Module):
    """A run's mean action (`run.actor()`, observation -> mean) as peglab's rollout and audit call a policy:
    `(error, error_integral)` -> command. It holds the actor's modules only, so that the audit's float64 copy
    copies the network and not the run."""

    def __init__(self, run):
        super().__init__()
        self.actor = run.actor()

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.actor(torch.cat(inputs, -1))


def curve(returns: list[float], iterations: list[int]) -> dict:
    """A run's training curve as peglab's curve rows are read (peglab.aggregate.curve_rules): per episode, in the
    order they ended, its number, the batch it ended in and its return."""
    return {"episodes": list(range(1, len(returns) + 1)), "iteration": iterations, "value": returns}


def read_run(path: Path) -> tuple[dict, dict, bool]:
    """A `benchmarks.learning` run file read back: (its record, {impl, seed, marks, ...}; its training curve, as
    `curve` gives it; whether it is still going on). `path` is the run's JSON (written when it finished) or its
    `.state` (saved while it goes on); given the JSON's name, the state stands in while there is no JSON."""
    path = Path(path)
    state = path if path.name.endswith(".state") else path.with_name(path.name + ".state")
    if path != state and path.exists():
        out = json.loads(path.read_text())
        return out, out["curve"], False
    if state.exists():
        extra = pickle.loads(state.read_bytes())["extra"]  # the state's own record: see SB3Run.save
        return extra["out"], curve(extra["returns"], extra["iterations"]), True
    raise FileNotFoundError(f"neither {path} nor {state}: no run there")


class ReferenceRun:
    """benchmarks/reference_ppo.py, trained episode by episode (it cannot stop and go on: no `save`)."""

    resume_every = None

    def __init__(self, cfg):
        from benchmarks.reference_ppo import ReferencePPO

        self.ref = ReferencePPO(cfg)
        self.iterations: list[int] = []  # per episode, the batch it ended in
        self.batches = 0

    def train_to(self, episodes: int) -> None:
        while len(self.ref.episode_returns) < episodes:
            self.ref.iteration()
            self.iterations += [self.batches] * (len(self.ref.episode_returns) - len(self.iterations))
            self.batches += 1

    def returns(self) -> list[float]:
        return self.ref.episode_returns

    def curve(self) -> dict:
        return curve(self.ref.episode_returns, self.iterations)

    def actor(self) -> torch.nn.Module:
        return self.ref.actor

    def weights(self) -> dict:
        return {"actor": self.ref.actor.state_dict(), "critic": self.ref.critic.state_dict(),
                "log_std": self.ref.log_std.detach().clone()}

    def load_weights(self, weights: dict) -> None:
        self.ref.actor.load_state_dict(weights["actor"])
        self.ref.critic.load_state_dict(weights["critic"])
        with torch.no_grad():
            self.ref.log_std.copy_(weights["log_std"])

    def action_std(self) -> float:
        return float(self.ref.log_std.detach().exp().mean())


class SB3Run:
    """Stable-Baselines3 PPO (benchmarks/sb3_ppo.py, peglab's settings and init), trained episode by episode; it can
    stop and go on (`save`, `restore`) at `resume_every` episodes."""

    def __init__(self, cfg, model=None, record: dict | None = None):
        from stable_baselines3.common.callbacks import BaseCallback

        from benchmarks.sb3_ppo import aligned_episodes, make_ppo

        self.model = model if model is not None else make_ppo(cfg, cfg.seed)
        self.num_envs, self.horizon = cfg.env.num_envs, cfg.env.train_horizon
        self.resume_every = aligned_episodes(cfg)
        frames_per_batch = cfg.algo.frames_per_batch
        record = record or {"returns": [], "iterations": []}
        self.episode_returns, self.iterations = record["returns"], record["iterations"]
        episode_returns, iterations = self.episode_returns, self.iterations
        running = [0.0] * cfg.env.num_envs  # saved at episode boundaries only, where it is 0

        class Returns(BaseCallback):
            def _on_step(self) -> bool:
                for i, (r, d) in enumerate(zip(self.locals["rewards"], self.locals["dones"], strict=True)):
                    running[i] += float(r)
                    if d:
                        episode_returns.append(running[i])
                        iterations.append((self.num_timesteps - 1) // frames_per_batch)  # the batch it ended in
                        running[i] = 0.0
                return True

        self.callback = Returns()

    def train_to(self, episodes: int) -> None:
        """Until `episodes` have ended, rounded up to whole groups of `num_envs` (they end together), as peglab's
        marks are: its mark 1000 is the batch that ends episodes 993-1008."""
        groups = -(-episodes // self.num_envs)
        frames = groups * self.num_envs * self.horizon - self.model.num_timesteps
        if frames > 0:
            self.model.learn(total_timesteps=frames, callback=self.callback, reset_num_timesteps=False,
                             progress_bar=False)

    def save(self, path: Path, out: dict) -> None:
        from benchmarks.sb3_ppo import save_state

        save_state(self.model, {"returns": self.episode_returns, "iterations": self.iterations, "out": out}, path)

    @classmethod
    def restore(cls, cfg, path: Path) -> tuple[SB3Run, dict]:
        from benchmarks.sb3_ppo import load_state

        model, extra = load_state(path)
        return cls(cfg, model, extra), extra["out"]

    def returns(self) -> list[float]:
        return self.episode_returns

    def curve(self) -> dict:
        return curve(self.episode_returns, self.iterations)

    def weights(self) -> dict:
        return self.model.policy.state_dict()  # actor, critic and log-std; no optimiser

    def load_weights(self, weights: dict) -> None:
        self.model.policy.load_state_dict(weights)

    def actor(self) -> torch.nn.Module:
        policy = self.model.policy  # its features extractor flattens, an identity on these 1-D observations
        return torch.nn.Sequential(policy.mlp_extractor.policy_net, policy.action_net)

    def action_std(self) -> float:
        return float(self.model.policy.log_std.detach().exp().mean())


IMPLS = {"reference": ReferenceRun, "sb3": SB3Run}
