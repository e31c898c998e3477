"""The cross-field rules of a composed config: `validate(cfg)` checks it section by section, then across sections,
and raises a ValueError naming the key, the value and what is allowed, before any work starts (torch-free).
`from_dict` reads a cell's config.yaml back into a validated RunConfig."""

from __future__ import annotations

import re
from typing import Any

from peglab.algos import pi, spec
from peglab.algos.registry import learner_of, unread_keys, without_unread
from peglab.cells.objective import check as check_objective
from peglab.config import (
    MAX_SEED,
    NAME_PATTERN,
    AlgoConfig,
    AuditConfig,
    Job,
    LandscapeConfig,
    NetConfig,
    RunConfig,
    ScaleConfig,
    WideBudget,
    group_seeds,
)
from peglab.envs import TASKS, TaskConfig, task
from peglab.runtime.compiling import parse as parse_compile
from peglab.runtime.threads import parse as parse_threads
from peglab.schema import presets
from peglab.schema.checks import check_finite, check_marks, check_positive, check_range, check_within, fail
from peglab.schema.presets import PRESETS


def check_name(name: str) -> None:
    if not NAME_PATTERN.match(name) or name in (".", ".."):
        fail("name", name, "must be one folder name (letters, digits, _ . + -; no '/', not '.' or '..'): "
              "it is the folder under out_dir that holds this run's cells")


def check_device(device: str) -> None:
    """`device` names a torch device peglab runs on: cpu, cuda or cuda:N (whether this machine has it is checked
    when a cell starts: peglab.runtime.device.resolve_device)."""
    if not re.fullmatch(r"cpu|cuda(:\d+)?", device):
        fail("device", device, "allowed values are cpu, cuda or cuda:N")


def validate_env(env: TaskConfig, final_window: int) -> None:
    """The rules every task's section obeys (the step, the horizons, the envs), then the task's own."""
    entry = task(env.name)
    check_positive("env.dt", env.dt)
    for key in ("train_horizon", "test_horizon", "num_envs"):
        check_positive(f"env.{key}", getattr(env, key))
    if env.test_horizon < final_window:
        fail("env.test_horizon", env.test_horizon, f"must be >= final_window={final_window}")
    entry.validate(env)


def validate_algo(algo: AlgoConfig, env: TaskConfig) -> None:
    """Its learner's settings (given for the learner that trains it, none of another's), then what the registry
    entry of `algo.name` asks for."""
    entry = spec(algo.name)
    for key in unread_keys(algo.name):
        if getattr(algo, key) is not None:
            why = (f"is trained by {entry.learner}, which has no such setting" if entry.learner else
                   "is evaluated as built, not trained: it has no learner settings")
            fail(f"algo.{key}", getattr(algo, key), f"algo={algo.name} {why} (drop the key)")
    learner = learner_of(entry)
    if learner is not None:
        for key in learner.keys:
            if getattr(algo, key) is None:
                fail(f"algo.{key}", None, f"algo={algo.name} is trained by {learner.name}, which reads it: give it a "
                     f"value (conf/algo/{algo.name}.yaml)")
        if learner.validate is not None:
            learner.validate(learner.settings_of(algo), env)
    if entry.needs_integral and not algo.integral_input:
        fail("algo.integral_input", False, f"algo={algo.name} reads [e, sigma]: must be true")
    if entry.section is not None and getattr(algo, entry.section, None) is None:
        fail(f"algo.{entry.section}", None, f"algo={algo.name} needs its {entry.section} section "
             f"(see conf/algo/{algo.name}.yaml)")
    if entry.validate is not None:
        entry.validate(algo, env)


def validate_task_algo(env_name: str, algo_name: str) -> None:
    """A certified algorithm runs only on a task that has its set derived (the task lists its section)."""
    entry, t = spec(algo_name), task(env_name)
    if entry.certified is not None and entry.section not in t.certifies:
        fail("algo", algo_name, f"its certified set (algo.{entry.section}) is derived for the tasks "
             + (", ".join(n for n, o in TASKS.items() if entry.section in o.certifies) or "none")
             + f", not env={env_name}")


def validate_net(net: NetConfig) -> None:
    for key in ("actor", "critic", "depth"):
        check_positive(f"net.{key}", getattr(net, key))


def validate_scale(scale: ScaleConfig, job: str) -> None:
    check_positive("scale.episodes", scale.episodes)
    check_positive("scale.eval_trajectories", scale.eval_trajectories)
    check_marks("scale.checkpoint_marks", scale.checkpoint_marks, scale.episodes)
    check_marks("scale.eval_marks", scale.eval_marks, scale.episodes)
    if not scale.seeds or len(set(scale.seeds)) != len(scale.seeds):
        fail("scale.seeds", scale.seeds, "must be a non-empty list of distinct seeds")
    for s in scale.seeds:
        if not 0 <= s < MAX_SEED:
            fail("scale.seeds", scale.seeds, f"every seed must lie in [0, {MAX_SEED})")
    if job == Job.generalize and scale.generalization_episode not in scale.checkpoint_marks:
        fail("scale.generalization_episode", scale.generalization_episode,
              f"must be one of scale.checkpoint_marks={list(scale.checkpoint_marks)} (its checkpoint is evaluated)")
    for i, p in enumerate(scale.presets):
        if p not in PRESETS:
            fail(f"scale.presets[{i}]", p, f"allowed values are {', '.join(PRESETS)}")
    if not scale.presets or len(set(scale.presets)) != len(scale.presets):
        fail("scale.presets", scale.presets, f"must be a non-empty list of distinct presets of {list(PRESETS)}")
    for p in scale.presets:
        if presets.evaluates_checkpoints(p) and not presets.trained_by(p, scale.presets):
            fail("scale.presets", scale.presets, f"{p} evaluates the checkpoints of cells a preset listed with it "
                 f"must train: list one of {presets.trained_by(p, list(PRESETS))} too")
    if scale.arms is not None:
        grids = {(a.algo, a.actor, a.critic) for p in scale.presets for a in presets.preset_arms(p)}
        if not scale.arms:
            fail("scale.arms", scale.arms, "must be null or a non-empty list of algo:net[@seeds] entries")
        runs: set = set()
        for i, entry in enumerate(scale.arms):
            try:
                _, _, arm = presets.arm_of(entry)
                seeds = presets.entry_seeds(entry, list(scale.seeds))
            except ValueError as exc:
                fail(f"scale.arms[{i}]", entry, str(exc))
            key = (arm.algo, arm.actor, arm.critic)
            if key not in grids:
                fail(f"scale.arms[{i}]", entry, f"is in no grid of scale.presets={list(scale.presets)}")
            if "@" in str(entry) and max(arm.actor, arm.critic) < presets.WIDE_SPLIT_MIN_WIDTH:
                fail(f"scale.arms[{i}]", entry, "names seeds of a narrow arm, which trains all of scale.seeds as one "
                     f"replicate group: only arms from {presets.WIDE_SPLIT_MIN_WIDTH} units take @seeds")
            if twice := sorted(s for s in seeds if (key, s) in runs):
                fail(f"scale.arms[{i}]", entry, f"trains seeds {twice} an earlier entry of the same arm trains")
            runs.update((key, s) for s in seeds)
    if scale.failure_window == 1 or scale.failure_window < 0:
        fail("scale.failure_window", scale.failure_window,
              "must be 0 (no failure classes) or >= 2 steps (a longer window than the test horizon takes it all)")


ROUND_TOLERANCE = 0.05  # a budget or mark may be reached up to 5% after it (scale=quick's mark 250 at 16 envs: 256)


def validate_wide(wide: WideBudget | None) -> None:
    """`scale.wide`, the widest cells' budget (peglab.schema.budget), checked under its own keys whether or not it
    applies to this cell (a cell it applies to then passes validate_rounds)."""
    if wide is None:
        return
    for key in ("min_width", "episodes", "num_envs", "eval_trajectories", "audit_samples"):
        check_positive(f"scale.wide.{key}", getattr(wide, key))
    if not wide.marks:
        fail("scale.wide.marks", wide.marks, "must list at least one mark (the wide cells' checkpoint and "
             "evaluation)")
    check_marks("scale.wide.marks", wide.marks, wide.episodes, "scale.wide.episodes")
    _check_rounds([("scale.wide.episodes", wide.episodes, wide.episodes),
                   *(("scale.wide.marks", m, wide.marks) for m in wide.marks)], wide.num_envs, "scale.wide.num_envs")


def validate_rounds(scale: ScaleConfig, num_envs: int, steps_per_env: int = 0, horizon: int = 0) -> None:
    """Training finishes `env.num_envs` episodes at a time, so a budget or a mark is reached at the first multiple
    of num_envs at or above it, and the cell's tables label it by the mark asked for. Refused where that runs more
    than ROUND_TOLERANCE past it (`scale.episodes=8` with 16 envs would train 16 and call it 8), naming the
    nearest values that are reached exactly. Every scale's marks pass (quick's 250 is reached at 256, 2.4% later; the
    paper's 5000 at 5008): a mark below 20 rounds of num_envs must be a multiple of it. Where one collected batch
    holds more than an episode per env (`steps_per_env` > `horizon`, env.train_horizon), training finishes the
    episodes of whole batches at a time: checked the same way against those."""
    _check_rounds([("scale.episodes", scale.episodes, scale.episodes),
                   *(("scale.checkpoint_marks", m, scale.checkpoint_marks) for m in scale.checkpoint_marks),
                   *(("scale.eval_marks", m, scale.eval_marks) for m in scale.eval_marks)], num_envs, "env.num_envs",
                  steps_per_env, horizon)


def _reached(value: int, num_envs: int, steps_per_env: int, horizon: int) -> tuple[int, int]:
    """(the episodes finished when training first reaches `value`, those finished at the batch before, 0 if none):
    after batch b, num_envs x floor(b steps_per_env / horizon) (every env truncates at the same horizon). Where a
    batch is at most an episode per env, that is the first multiple of num_envs at or above `value` and the one
    below it."""
    rounds = -(-value // num_envs)
    batches = -(-(rounds * horizon) // steps_per_env)
    return (num_envs * (batches * steps_per_env // horizon),
            num_envs * ((batches - 1) * steps_per_env // horizon))


def _check_rounds(asked: list[tuple[str, int, Any]], num_envs: int, envs_key: str, steps_per_env: int = 0,
                  horizon: int = 0) -> None:
    """Each (key, value, shown) of `asked` reached within ROUND_TOLERANCE (by rounds of num_envs episodes, or by
    batches where one holds more than an episode per env)."""
    by_batch = horizon > 0 and steps_per_env > horizon
    spe, h = (steps_per_env, horizon) if horizon > 0 and steps_per_env > 0 else (1, 1)  # unknown or nothing
    # collected (an algorithm evaluated as built): rounds of num_envs
    for key, value, shown in asked:
        check_positive(key, value)  # before any rounding: a nearest value is then always positive, never refused
        reached, below = _reached(value, num_envs, spe, h)
        if reached - value > ROUND_TOLERANCE * value:
            nearest = f"{below} or {reached}" if below > 0 else f"{reached}"
            if by_batch:
                fail(key, shown, f"{value} is not reached exactly: one batch (algo.frames_per_batch="
                     f"{steps_per_env * num_envs} on {num_envs} envs) is {steps_per_env} steps per env, more than an "
                     f"episode (env.train_horizon={horizon}), so "
                     f"training finishes the episodes of whole batches and would run to {reached} and label it "
                     f"{value}; use a value reached exactly (nearest: {nearest}), or longer episodes or fewer "
                     "frames per batch")
            fail(key, shown, f"{value} is not reached exactly: {envs_key}={num_envs} envs finish {num_envs} "
                 f"episodes at a time, so training would run to {reached} and label it {value}; use a multiple of "
                 f"{num_envs} (nearest: {nearest})")


def validate_audit(au: AuditConfig) -> None:
    for key in ("samples", "newton_iters", "newton_tol", "cert_rtol"):
        check_positive(f"audit.{key}", getattr(au, key))
    check_within("audit.contact_fraction", au.contact_fraction, 0, 1)
    if au.x_spread < 0:
        fail("audit.x_spread", au.x_spread, "must be >= 0")
    if au.force_min >= 0:
        fail("audit.force_min", au.force_min, "must be < 0 (contact forces are negative)")
    if len(au.sigma_spread) != 2 or min(au.sigma_spread) < 0:
        fail("audit.sigma_spread", au.sigma_spread, "must be two non-negative spreads (x, f)")


def validate_landscape(la: LandscapeConfig) -> None:
    for key in ("p_range", "q_range"):
        check_range(f"landscape.{key}", getattr(la, key))
    for key in ("n_p", "n_q", "trajectories"):
        check_positive(f"landscape.{key}", getattr(la, key))


def validate(cfg: RunConfig) -> RunConfig:
    """Check a composed config section by section, then the rules across sections; return it unchanged or raise
    ValueError naming the key, the value and what is allowed. Torch-free: nothing here touches a device."""
    validate_wide(cfg.scale.wide)  # first: a wide cell's env, scale and audit values are its budget's (config.yaml)
    check_finite(cfg)
    check_positive("final_window", cfg.final_window)
    validate_env(cfg.env, cfg.final_window)
    validate_task_algo(cfg.env.name, cfg.algo.name)  # first: an algorithm's own checks read its task's fields
    validate_algo(cfg.algo, cfg.env)
    validate_net(cfg.net)
    validate_rounds(cfg.scale, cfg.env.num_envs,  # first: `scale.episodes=8` is refused for what it is
                    cfg.steps_per_env, cfg.env.train_horizon)
    validate_scale(cfg.scale, cfg.job)
    validate_audit(cfg.audit)
    validate_landscape(cfg.landscape)
    if cfg.job == Job.landscape and cfg.algo.name != pi.PI.name:
        fail("algo", cfg.algo.name, "job=landscape sweeps the PI controller's force gains: use algo=pi")
    seeds = group_seeds(cfg)
    for s in seeds:
        if not 0 <= s < MAX_SEED:
            fail("seed", cfg.seed, f"must lie in [0, {MAX_SEED}) (seeds from {MAX_SEED} on are evaluation seeds)")
    if cfg.eval_seed < MAX_SEED:
        fail("eval_seed", cfg.eval_seed, f"must be >= {MAX_SEED}, disjoint from every training seed")
    check_name(cfg.name)
    parse_threads(cfg.threads)
    parse_compile(cfg.compile)
    check_device(cfg.device)
    check_objective(cfg.objective, cfg.scale.eval_distributions)
    return cfg



def from_dict(data: dict[str, Any]) -> RunConfig:
    """A RunConfig from a plain dict (a cell's config.yaml), type-checked against the schema and validated; the
    learner keys its algorithm does not read are dropped (a PI cell written when every algo section held PPO's
    settings reads as one written now) and the keys added since it was written (`store.ADDED_KEYS`) read as their
    old values."""
    from omegaconf import OmegaConf

    from peglab.cells.store import with_added

    data = without_unread(with_added(data))  # a key added since the cell was written reads as its old value
    schema = OmegaConf.merge(OmegaConf.structured(RunConfig), {"env": OmegaConf.structured(env_schema(data))})
    return validate(OmegaConf.to_object(OmegaConf.merge(schema, data)))


def env_schema(data: dict[str, Any]) -> type:
    """The `env` section's dataclass for a config dict: its task's, by env.name (a clear error if it names none)."""
    env = data.get("env") if isinstance(data, dict) else None
    if not isinstance(env, dict) or "name" not in env:
        fail("env.name", None, "a config must name its task: allowed values are " + ", ".join(TASKS))
    return task(env["name"]).config
