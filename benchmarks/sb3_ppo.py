"""Column (c) of `benchmarks/bench.py`: Stable-Baselines3 PPO on a gymnasium wrapper of one peg env (optional).

`pip install -e '.[bench]'` installs stable-baselines3 and gymnasium; without them `AVAILABLE` is False and the
benchmark skips this column. Not used by peglab.

`PegGymEnv` is one peg trajectory with the dynamics of `peglab.envs.peg.sim.PegSim` (docs/protocol.md) written on Python
floats, the fast way to step a single small env (a torch call per step would cost more than the physics). Trajectories
are drawn with `peglab.envs.peg.sim.sample_trajectories`; observations are [e, sigma] (or [e]); a trajectory is
truncated after `env.train_horizon` steps (SB3 then bootstraps from its final observation, as peglab does). The test
checks it step by step against PegSim.

`make_ppo` builds SB3's PPO with peglab's settings (`RunConfig.algo`): DummyVecEnv of `env.num_envs` envs,
n_steps = frames_per_batch / num_envs (128), batch_size = the minibatch (512), n_epochs, lr, Adam eps, clip range,
gamma, GAE lambda, max_grad_norm, no entropy bonus, vf_coef = critic_coeff (both weigh mean (V - R)^2), per-minibatch
advantage normalisation, `depth` x `width` tanh actor and critic initialised as `net.init` says (SB3's
`ortho_init`, its default, is baselines' scheme: hidden gain sqrt 2, action mean 0.01, value 1, biases 0; off for
`torch_default`) and log-std init. One difference SB3 does not allow us to remove: its clipped value loss uses the
clipped prediction alone, where baselines and TorchRL take max(unclipped, clipped) (`clip_range_vf`); the cost is
the same. peglab's `algo.value_clip_rule=clipped` scores SB3's way, so the difference can be measured from peglab's
side.
"""

from __future__ import annotations

import io
import math
import os
import pickle
import random
import time
from pathlib import Path

import numpy as np
import torch

from peglab.algos.ppo import LEARNER
from peglab.config import RunConfig
from peglab.envs.peg.config import PegConfig
from peglab.envs.peg.sim import sample_trajectories

try:
    import gymnasium as gym
    from gymnasium import spaces
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    AVAILABLE = True
except ImportError:  # the optional extra is missing
    AVAILABLE = False
    gym = None

MISSING = "stable-baselines3 / gymnasium are not installed: pip install -e '.[bench]'"


def _base():
    return gym.Env if AVAILABLE else object


class PegGymEnv(_base()):
    """One peg-touching trajectory as a gymnasium.Env (absolute or incremental commands, as PegSim)."""

    def __init__(self, cfg: PegConfig, seed: int, integral_input: bool = True):
        self.cfg, self.integral_input = cfg, integral_input
        self.gen = torch.Generator().manual_seed(seed)
        self.dt = float(cfg.dt)
        self.lo = (float(cfg.u_x_clip[0]), float(cfg.u_z_clip[0]))
        self.hi = (float(cfg.u_x_clip[1]), float(cfg.u_z_clip[1]))
        n_obs = 4 if integral_input else 2
        self.observation_space = spaces.Box(-np.inf, np.inf, (n_obs,), np.float32)
        # SB3 needs finite bounds and clips to them; these never bind, so the env sees the raw command (its
        # penalty reads it) and clips it itself, as PegSim does.
        big = float(np.finfo(np.float32).max)
        self.action_space = spaces.Box(-big, big, (2,), np.float32)

    def _error(self, x: float, z: float) -> tuple[float, float]:
        p = self.p
        f = p["K_sur"] * min(z - (p["K1"] * math.sin(x) + p["K2"] * math.cos(x)), 0.0)
        return p["x_d"] - x, p["f_d"] - f

    def _obs(self) -> np.ndarray:
        e, s = self.e, self.sigma
        return np.array((*e, *s) if self.integral_input else e, dtype=np.float32)

    def set_trajectory(self, traj: dict[str, float]) -> np.ndarray:
        self.p = traj
        self.x, self.z = traj["x0"], traj["z0"]
        self.e = self._error(self.x, self.z)
        self.sigma = (self.dt * self.e[0], self.dt * self.e[1])
        self.u_prev = (self.x, self.z)
        self.k = 0
        return self._obs()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.gen.manual_seed(seed)
        t = sample_trajectories(self.cfg, 1, self.gen, "train", torch.device("cpu"))
        return self.set_trajectory({k: float(v) for k, v in t.items()}), {}

    def step(self, action):
        cfg, p, dt = self.cfg, self.p, self.dt
        ux, uz = float(action[0]), float(action[1])
        cx, cz = (ux, uz) if cfg.action_mode == "absolute" else (self.x + ux, self.z + uz)
        cx, cz = min(max(cx, self.lo[0]), self.hi[0]), min(max(cz, self.lo[1]), self.hi[1])
        self.x += dt / p["tau_x"] * (cx - self.x)
        self.z += dt / p["tau_z"] * (cz - self.z)
        self.e = ex, ef = self._error(self.x, self.z)
        dx, dz = ux - self.u_prev[0], uz - self.u_prev[1]
        du = dx * dx + dz * dz if cfg.du_penalty == "squared" else math.hypot(dx, dz)
        reward = -(math.hypot(ex, ef) + cfg.w_du * du)
        self.sigma = (self.sigma[0] + dt * ex, self.sigma[1] + dt * ef)
        self.u_prev = (ux, uz)
        self.k += 1
        return self._obs(), reward, False, self.k >= cfg.train_horizon, {}


def make_ppo(cfg: RunConfig, seed: int):
    """SB3 PPO with peglab's settings on a DummyVecEnv of `env.num_envs` PegGymEnvs."""
    if not AVAILABLE:
        raise ImportError(MISSING)
    a, net, n_envs = cfg.algo, cfg.net, cfg.env.num_envs
    ppo = LEARNER.settings_of(a)  # PPO's settings, typed: minibatch_size, critic_coeff
    envs = DummyVecEnv([lambda i=i: PegGymEnv(cfg.env, seed * 1000 + i, a.integral_input) for i in range(n_envs)])
    policy_kwargs = dict(net_arch=dict(pi=[net.actor] * net.depth, vf=[net.critic] * net.depth),
                         activation_fn=torch.nn.Tanh, log_std_init=a.init_log_std, ortho_init=net.init == "orthogonal",
                         optimizer_kwargs=dict(eps=a.adam_eps))
    return PPO("MlpPolicy", envs, learning_rate=a.lr, n_steps=a.frames_per_batch // n_envs,
               batch_size=ppo.minibatch_size, n_epochs=a.num_epochs, gamma=a.gamma, gae_lambda=a.lmbda,
               clip_range=a.clip_epsilon, clip_range_vf=a.clip_epsilon if a.clip_value else None,
               normalize_advantage=a.normalize_advantage, ent_coef=a.entropy_coeff, vf_coef=ppo.critic_coeff,
               max_grad_norm=a.max_grad_norm, policy_kwargs=policy_kwargs, seed=seed, device="cpu", verbose=0)


def aligned_episodes(cfg: RunConfig) -> int:
    """The smallest number of episodes after which a collector batch and an episode end together: every env steps
    in lockstep and truncates at `env.train_horizon`, so the `num_envs` episodes of a group end at the same frame; a
    state saved there (`save_state`) holds no half-done episode or rollout."""
    per_group = cfg.env.num_envs * cfg.env.train_horizon  # frames of one group of num_envs episodes
    return math.lcm(per_group, cfg.algo.frames_per_batch) // cfg.env.train_horizon


def save_state(model, extra: dict, path: Path) -> None:
    """What a stopped run needs to go on as if it had not stopped, in one file written atomically: the model (policy
    and optimiser, SB3's own zip), the vec env (each env's trajectory and generator), the observation the next
    rollout starts from, the global random states SB3 draws from (torch: the action noise; numpy: the minibatch
    order; python), and `extra` (the caller's own record). Call it at an `aligned_episodes` boundary."""
    buf = io.BytesIO()
    model.save(buf)
    state = dict(model=buf.getvalue(), env=model.get_env(), last_obs=model._last_obs,
                 last_episode_starts=model._last_episode_starts, torch_rng=torch.get_rng_state(),
                 numpy_rng=np.random.get_state(), python_rng=random.getstate(), extra=extra)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(pickle.dumps(state))
    os.replace(tmp, path)  # a stop while writing leaves the previous state whole


def load_state(path: Path):
    """`save_state`'s file back: (the model, ready for `learn(..., reset_num_timesteps=False)`, the caller's
    `extra`). The random states are set after the model is built, whose init draws from torch's."""
    if not AVAILABLE:
        raise ImportError(MISSING)
    state = pickle.loads(path.read_bytes())
    model = PPO.load(io.BytesIO(state["model"]), env=state["env"], device="cpu")
    model._last_obs, model._last_episode_starts = state["last_obs"], state["last_episode_starts"]
    torch.set_rng_state(state["torch_rng"])
    np.random.set_state(state["numpy_rng"])
    random.setstate(state["python_rng"])
    return model, state["extra"]


def train_timed(model, iterations: int, frames_per_batch: int) -> list[float]:
    """Run `iterations` PPO iterations (collect + update); return time.perf_counter() at the end of each."""

    class Stamps(BaseCallback):
        def __init__(self):
            super().__init__()
            self.starts: list[float] = []

        def _on_rollout_start(self) -> None:
            self.starts.append(time.perf_counter())

        def _on_step(self) -> bool:
            return True

    cb = Stamps()
    model.learn(total_timesteps=iterations * frames_per_batch, callback=cb, progress_bar=False)
    return cb.starts[1:] + [time.perf_counter()]  # iteration i ends where iteration i + 1 starts collecting
