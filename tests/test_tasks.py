"""The task registry (peglab.envs) and its second entry, the motor: composition, checks, physics by hand, the
stability boundary its inertia moves, and that nothing outside a task's folder names its observation keys."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import pytest
import torch
from omegaconf import MISSING
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import check_env_specs

from peglab.api import compose
from peglab.envs import TASKS, Task, TaskConfig, register, task
from peglab.envs.env import TaskEnv
from peglab.envs.motor import MOTOR
from peglab.envs.motor.config import MotorConfig
from peglab.envs.motor.sim import MotorSim
from peglab.envs.peg import PEG
from peglab.schema.validation import from_dict

PACKAGE = Path(__file__).resolve().parents[1] / "peglab"


def test_every_field_of_a_task_entry_is_read_somewhere():
    from test_learners import _attributes_read

    read = _attributes_read()
    unread = [f.name for f in dataclasses.fields(Task) if f.name not in read]
    assert not unread, f"Task fields nothing in peglab/ reads: {unread} (drop them, or read them)"


def test_both_tasks_are_registered_with_their_sizes():
    assert list(TASKS) == ["peg", "motor"]
    assert (PEG.inputs(True), PEG.inputs(False), PEG.actions) == (4, 2, 2)
    assert (MOTOR.inputs(True), MOTOR.inputs(False), MOTOR.actions) == (2, 1, 1)
    assert MOTOR.observation_keys(True) == ["angle_error", "angle_error_integral"]
    with pytest.raises(ValueError, match="'env.name' = 'nope' is invalid: allowed values are peg, motor"):
        task("nope")


def test_a_task_config_must_declare_the_common_fields():
    @dataclasses.dataclass
    class Half(TaskConfig):
        dt: float = MISSING

    with pytest.raises(ValueError, match=r"must extend TaskConfig and declare .*missing: train_horizon, test_horizon"):
        register(Task("half", config=Half, sim="x:y", channels=("a",), meanings=("a",), outputs=("a",), actions=1,
                      params=(), goals=(), inits=(), validate=lambda env: None, tail_scales=(1.0,), error_key="e",
                      integral_key="s", pi_gains={}))
    assert "half" not in TASKS


def test_env_motor_composes_to_its_own_schema_and_refuses_a_typo():
    cfg = compose(["env=motor"])
    assert isinstance(cfg.env, MotorConfig) and cfg.env.J_range == [0.01, 0.1]
    with pytest.raises(ValueError, match="Key 'K_sur_range' not in 'MotorConfig'"):
        compose(["env=motor", "env.K_sur_range=[1,2]"])
    with pytest.raises(ValueError, match="'env.T_L_range' = .* every load torque must be inside the torque box"):
        compose(["env=motor", "env.T_L_range=[-20,20]"])


def test_a_cell_config_reads_back_with_its_tasks_schema():
    cfg = compose(["env=motor"])
    again = from_dict(dataclasses.asdict(cfg))
    assert isinstance(again.env, MotorConfig) and again.env == cfg.env
    with pytest.raises(ValueError, match="'env.name' = None is invalid: a config must name its task"):
        from_dict({"seed": 0})


def test_a_certified_algorithm_runs_only_where_its_set_is_derived():
    with pytest.raises(ValueError, match=r"'algo' = 'cppo' is invalid: its certified set \(algo.constraint\) is "
                                         r"derived for the tasks peg, not env=motor"):
        compose(["env=motor", "algo=cppo"])


def test_the_motor_steps_by_hand():
    """One step (dt = 0.01) from rest of a hand-picked trajectory: lag, inertia, friction, load, clip, reward. The
    lag and the friction are stepped exactly for a held input: a = 1 - exp(-dt / tau_m), g = (1 - exp(-b dt / J)) / b,
    both 1 - exp(-0.2) here."""
    cfg = compose(["env=motor"]).env
    assert cfg.dt == 0.01
    traj = {"J": torch.tensor([0.05]), "b": torch.tensor([1.0]), "tau_m": torch.tensor([0.05]),
            "T_L": torch.tensor([0.2]), "theta_d": torch.tensor([0.5]), "theta0": torch.tensor([-0.5])}
    sim = MotorSim(cfg, 1, seed=0, trajectories=traj)
    assert sim.state.error.tolist() == [[1.0]] and sim.state.error_integral.item() == pytest.approx(0.01)
    r = sim.step(torch.tensor([[12.0]]))  # clipped to 10
    a = g = 1 - math.exp(-0.2)  # 0.18127
    torque = a * 10.0  # 1.8127
    omega = g * (torque - 0.2)  # 0.29234
    theta = -0.5 + 0.01 * omega  # -0.49708
    assert (torque, omega, theta) == (pytest.approx(1.8127, abs=1e-4), pytest.approx(0.29234, abs=1e-5),
                                      pytest.approx(-0.49708, abs=1e-5))
    s = sim.state
    assert s.torque.item() == pytest.approx(torque) and s.omega.item() == pytest.approx(omega)
    assert s.theta.item() == pytest.approx(theta)
    assert s.error.item() == pytest.approx(0.5 - theta)
    assert s.error_integral.item() == pytest.approx(0.01 + 0.01 * (0.5 - theta))
    assert r.item() == pytest.approx(-((0.5 - theta) + 0.1 * 12.0))  # the raw command's change from u_-1 = 0


def test_the_motor_step_tends_to_eulers_as_dt_shrinks_and_keeps_the_light_loads_stable():
    """The exact gains are Euler's dt / tau_m and dt / J to first order in dt; at dt = 0.01 Euler's friction factor
    1 - b dt / J would be -2 at the lightest shifted load (J = 0.005, b = 1.5), the exact exp(-3) is 0.05."""
    from peglab.envs.motor.sim import inertia_gain, lag_gain

    t = {"J": torch.tensor([0.005, 0.1], dtype=torch.float64), "b": torch.tensor([1.5, 1.0], dtype=torch.float64),
         "tau_m": torch.tensor([0.025, 0.05], dtype=torch.float64)}
    dt = 1e-6
    assert torch.allclose(lag_gain(t, dt), dt / t["tau_m"], rtol=1e-4)
    assert torch.allclose(inertia_gain(t, dt), dt / t["J"], rtol=1e-3)
    friction = 1 - t["b"] * inertia_gain(t, 0.01)  # the speed's factor per step with no torque
    assert friction.tolist() == pytest.approx([math.exp(-3.0), math.exp(-0.1)])


def test_the_motor_env_passes_torchrl_checks_and_draws_the_shifted_inertias():
    cfg = compose(["env=motor"]).env
    check_env_specs(TaskEnv(cfg, num_envs=3, seed=0, horizon=10))
    env = TaskEnv(cfg, num_envs=3, seed=0, horizon=10)
    assert set(env.observation_spec.keys()) == {"angle_error", "angle_error_integral"}
    assert env.action_spec.shape == (3, 1)
    t = MotorSim.sample(cfg, 20000, torch.Generator().manual_seed(0), "shifted", torch.device("cpu"))
    assert 0.005 <= t["J"].min() < 0.006 and 0.14 < t["J"].max() <= 0.15  # J^n (1 +- 0.5), J^n in [0.01, 0.1]
    assert 0.5 <= t["b"].min() and t["b"].max() <= 1.5 and 0.025 <= t["tau_m"].min() and t["tau_m"].max() <= 0.075


def _p_control(cfg, kp: float, J: float, steps: int) -> torch.Tensor:
    """|e| over the last 500 steps of a P controller u = kp e on one trajectory of inertia J, no load."""
    traj = {"J": torch.tensor([J]), "b": torch.tensor([cfg.b]), "tau_m": torch.tensor([cfg.tau_m]),
            "T_L": torch.tensor([0.0]), "theta_d": torch.tensor([0.05]), "theta0": torch.tensor([0.0])}
    sim = MotorSim(cfg, 1, seed=0, trajectories=traj)
    errors = []
    for _ in range(steps):
        sim.step(kp * sim.state.error)
        errors.append(sim.state.error.abs().item())
    return torch.tensor(errors[-200:])


def test_the_heavier_load_loses_a_gain_the_lighter_one_keeps():
    """Routh's bound for u = kp e through the lag: kp < b / tau_m + b^2 / J, 20 + 100 = 120 at J = 0.01 and
    20 + 10 = 30 at J = 0.1 (the discrete loop's at dt = 0.01: ~232 and ~35, docs/tasks.md). kp = 40 settles the
    light load within 6 s and oscillates the heavy one away from the goal (the torque box then bounds the swing: a
    limit cycle); kp = 25 settles both."""
    cfg = compose(["env=motor"]).env
    assert _p_control(cfg, 40.0, 0.01, 600).max() < 1e-4
    heavy = _p_control(cfg, 40.0, 0.1, 600)
    assert heavy.max() > 0.05
    assert _p_control(cfg, 25.0, 0.1, 1200).max() < 1e-3


class _Linear(nn.Module):
    def __init__(self, kp: float, ki: float):
        super().__init__()
        self.kp, self.ki = kp, ki

    def forward(self, e: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        return self.kp * e + self.ki * sigma


def test_an_integral_holds_the_goal_against_the_load_through_torchrl():
    """A PI controller run by TorchRL's own rollout on the motor env: the load torque is held at zero error."""
    cfg = dataclasses.replace(compose(["env=motor"]).env, T_L_range=[0.4, 0.4], J_range=[0.02, 0.02])
    env = TaskEnv(cfg, num_envs=4, seed=0, horizon=1200)
    policy = TensorDictModule(_Linear(8.0, 8.0), in_keys=MOTOR.observation_keys(True), out_keys=["action"])
    td = env.rollout(1200, policy, break_when_any_done=False)
    assert td["next", "angle_error"][:, -1].abs().max() < 1e-3


def _string_constants(path: Path) -> list[tuple[int, str]]:
    return [(n.lineno, n.value) for n in ast.walk(ast.parse(path.read_text()))
            if isinstance(n, ast.Constant) and isinstance(n.value, str)]


# the same words in another sense: provenance.json's error message (names.PROVENANCE_ERROR)
OTHER_SENSES = {("names.py", "error")}


@pytest.mark.parametrize("name", sorted(TASKS))
def test_no_module_outside_a_tasks_folder_names_its_observation_keys(name):
    """The networks, the env adapter, the rollout and the evaluation read a task's keys from its entry."""
    t = task(name)
    keys = {t.error_key, t.integral_key}
    home = PACKAGE / "envs" / name
    found = [f"{p.relative_to(PACKAGE)}:{line} {value!r}" for p in sorted(PACKAGE.rglob("*.py"))
             if home not in p.parents for line, value in _string_constants(p)
             if value in keys and (str(p.relative_to(PACKAGE)), value) not in OTHER_SENSES]
    assert not found, f"the {name} task's observation keys named outside peglab/envs/{name}/: {found}"


def _motor_jacobian(kp: float, ki: float, J: torch.Tensor, b: float, tau_m: float, dt: float) -> torch.Tensor:
    """The motor's closed-loop Jacobian under u = kp e + ki sigma (unclipped), derived by hand: state (theta,
    omega, torque, sigma_k-1), sigma_k = sigma_k-1 + dt e_k, e = theta_d - theta; [N, 4, 4] for inertias J [N]. The
    step's gains: a = 1 - exp(-dt / tau_m), g = (1 - exp(-b dt / J)) / b (peglab/envs/motor/sim.py)."""
    a, n = 1 - math.exp(-dt / tau_m), len(J)
    du_dth, du_ds = -(kp + ki * dt), ki
    M = torch.zeros(n, 4, 4, dtype=torch.float64)
    M[:, 2, 0], M[:, 2, 2], M[:, 2, 3] = a * du_dth, 1 - a, a * du_ds  # torque' = torque + a (u - torque)
    g = -torch.expm1(-b * dt / J.double()) / b  # omega' = omega + g (torque' - b omega - T_L)
    M[:, 1, 0], M[:, 1, 1], M[:, 1, 2], M[:, 1, 3] = g * M[:, 2, 0], 1 - g * b, g * M[:, 2, 2], g * M[:, 2, 3]
    M[:, 0] = dt * M[:, 1]  # theta' = theta + dt omega'
    M[:, 0, 0] += 1
    M[:, 3, 0], M[:, 3, 3] = -dt, 1.0
    return M


def test_the_motors_audit_finds_the_unstable_heavy_loads_the_hand_derived_loop_predicts():
    """A PI law through the registry's audit on the motor (no rollout): its goal equilibria are unstable exactly
    where the hand-derived Jacobian's spectral radius exceeds 1, and its audit has none of the peg's own metrics."""
    from peglab.stability.audit import audit_policy
    from peglab.stability.jacobian import spectral_radius

    cfg = compose(["env=motor", "algo=pi", "audit.samples=400"])
    kp = ki = 40.0  # unstable for the heavier loads (the P part alone at dt = 0.01: from J ~ 0.074 on)
    res = audit_policy(_Linear(kp, ki), cfg.env, cfg.audit, integral_input=True, bounds=None, distribution="train",
                       seed=5, device="cpu")
    assert set(res.fractions) == {"pred_gt_0.2", "pred_gt_0.4", "eq_windup", "eq_missing", "eq_unstable",
                                  "eq_unstable_osc", "eq_unstable_drift"}
    J = res.per_sample["J"]
    rho, _ = spectral_radius(_motor_jacobian(kp, ki, J, cfg.env.b, cfg.env.tau_m, cfg.env.dt))
    expected = rho > 1 + cfg.audit.rho_tol
    assert 0.2 < float(expected.double().mean()) < 0.9  # the gain splits the training inertias
    assert torch.equal(res.per_sample["eq_unstable"], expected)
    assert res.fractions["eq_missing"] == 0.0  # u* = T_L inside the torque box: sigma* = T_L / ki
    heavy = J[expected].min()
    assert float(J[~expected].max()) < float(heavy)  # one boundary in J: every heavier load unstable


def test_env_motor_runs_through_the_cli_the_api_and_the_arms_report(tmp_path):
    """The tiny motor sweep: ppo, ppo_tc and its PI baseline through the command line (one multirun), evaluated on
    both distributions and audited; the API reads a cell and evaluates its policy again; the aggregator's arms
    report holds the arms and its PI baseline, results.csv the motor's own metric."""
    import subprocess
    import sys

    import pandas as pd
    from conftest import TINY

    from peglab import names
    from peglab.aggregate.__main__ import main as aggregate_main
    from peglab.api import load_cell

    args = ["-m", "env=motor", "algo=ppo,ppo_tc,pi", *TINY, "scale.eval_distributions=[train,shifted]",
            "audit.samples=500", f"out_dir={tmp_path}", "name=motor"]
    proc = subprocess.run([sys.executable, "-m", "peglab", *args], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    sweep = tmp_path / "motor" / "tiny"
    import yaml

    cells = {yaml.safe_load((c / names.CONFIG_FILE).read_text())["algo"]["name"]: c for c in sweep.iterdir()
             if (c / names.DONE_FILE).exists()}
    assert set(cells) == {"ppo", "ppo_tc", "pi"}
    for cell in cells.values():
        ev = pd.read_csv(cell / names.EVAL_FILE)
        assert set(ev[names.DISTRIBUTION]) == {"train", "shifted"} and "final_e_theta" in ev
        assert ev[names.PRED_KIND].notna().all()
        assert "eq_unstable" in set(pd.read_csv(cell / names.AUDIT_FILE).metric)
    pi = pd.read_csv(cells["pi"] / names.AUDIT_FILE).set_index(["distribution", "metric"])["value"]
    assert pi["train", "eq_unstable"] == 0 and pi["train", "eq_missing"] == 0  # the analytic PI: stable everywhere
    cell = load_cell(cells["ppo_tc"])
    again = cell.evaluate(16, distribution="shifted", mark=32, samples=200, log=False)
    assert len(again.rows) == 16 and "final_e_theta" in again.rows.columns
    assert aggregate_main([str(sweep)]) == 0
    arms = (sweep / "report" / "arms.md").read_text()
    assert "| ppo 3x32 |" in arms and "| ppo_tc 3x32 |" in arms and "## PI baseline" in arms
    assert "not_certified" not in arms  # the motor certifies nothing: no column of n/a
    metrics = set(pd.read_csv(sweep / "results.csv").metric)
    assert "mean_final_e_theta" in metrics and "mean_final_e_x" not in metrics  # the motor's own channel
    # `peglab evaluate` prints the motor's audit metrics, `peglab knobs` reads its one-channel policies
    out = subprocess.run([sys.executable, "-m", "peglab", "evaluate", str(cells["ppo_tc"]), "--trajectories", "8",
                          "--samples", "100"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "eq_unstable" in out.stdout and "not_certified" not in out.stdout
    out = subprocess.run([sys.executable, "-m", "peglab", "knobs", str(sweep)], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    knobs = pd.read_csv(sweep / "knobs.csv")
    assert {"u0_theta", "kp_theta", "ki_theta", "std_theta", "cross"} <= set(knobs.knob)
    assert set(knobs[knobs.knob == "cross"].value) == {0.0}  # one channel: no off-diagonal
    assert aggregate_main([str(sweep)]) == 0  # a knobs.csv of the motor's knobs is read, not refused
