"""The benchmark's yardsticks compute what peglab computes (no timing here): benchmarks/reference_ppo.py against
TorchRL's GAE and ClipPPOLoss as peglab configures them, the eager evaluation rollout against peglab's, the SB3
gym env against PegSim, and a one-window smoke run of benchmarks/bench.py."""

from __future__ import annotations

import csv

import numpy as np
import pandas as pd
import pytest
import torch
from torchrl.collectors import Collector

from benchmarks import bench, sb3_ppo
from benchmarks.reference_ppo import ReferencePPO, gae
from peglab.cli import compose
from peglab.envs.env import TaskEnv
from peglab.envs.peg.sim import PegSim
from peglab.evaluation.rollout import rollout
from peglab.jobs import run_cell
from peglab.learning.policy import build_actor, build_critic, gaussian_head
from peglab.learning.ppo import make_loss, settings

CPU = torch.device("cpu")
# 16 envs x 16 steps, episodes of 8 steps: two truncations inside the batch, one on its last step
# 8-step episodes in a batch of 16 steps per env (episode ends inside the batch); a batch finishes 32 episodes,
# so the marks are whole batches' (validation.validate_rounds)
SMALL = ["env.train_horizon=8", "algo.frames_per_batch=256", "progress=none", "threads=1", "scale.episodes=32",
         "scale.checkpoint_marks=[32]", "scale.eval_marks=[32]"]


@pytest.fixture(autouse=True)
def _one_thread():
    """As the cells and the benchmark run (conftest restores the count afterwards)."""
    torch.set_num_threads(1)


def _load_peglab_weights(ref: ReferencePPO, actor, critic) -> None:
    head = gaussian_head(actor)
    ref.actor.load_state_dict(head.mean.net.state_dict())
    ref.critic.load_state_dict(critic.module.net.state_dict())
    with torch.no_grad():
        ref.log_std.copy_(head.log_std)


@pytest.fixture
def collected():
    """One batch collected by peglab's own pieces (TaskEnv, actor, Collector) and its GAE, as in _train."""
    cfg = compose(SMALL)
    torch.manual_seed(0)
    env = TaskEnv(cfg.env, seed=0, device=CPU)
    actor, critic = build_actor(cfg, CPU), build_critic(cfg, CPU)
    collector = Collector(env, actor, frames_per_batch=cfg.algo.frames_per_batch, total_frames=-1, device=CPU,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    loss_module, torchrl_gae = make_loss(cfg, actor, critic)
    with torch.no_grad():
        torchrl_gae(batch)
    ref = ReferencePPO(cfg)
    _load_peglab_weights(ref, actor, critic)
    return cfg, batch, actor, critic, loss_module, ref


def _obs(td) -> torch.Tensor:
    return torch.cat([td["error"], td["error_integral"]], -1)


def test_reference_gae_equals_torchrl_gae(collected):
    cfg, batch, _, _, _, ref = collected
    done = batch["next", "done"].squeeze(-1)
    assert done[:, 7].all() and done[:, 15].all() and not done[:, :7].any()  # truncations mid-batch and at its end
    b = {"obs": _obs(batch), "next_obs": _obs(batch["next"]), "reward": batch["next", "reward"].squeeze(-1),
         "done": done}
    ref.advantages(b)
    assert torch.allclose(b["value"], batch["state_value"].squeeze(-1), atol=1e-6)
    assert torch.allclose(b["advantage"], batch["advantage"].squeeze(-1), atol=1e-5)
    assert torch.allclose(b["value_target"], batch["value_target"].squeeze(-1), atol=1e-5)
    # by hand at one truncation: the last step of an episode bootstraps from its own final state, nothing more
    with torch.no_grad():
        v_final = ref.critic(_obs(batch["next"])[:, 7]).squeeze(-1)
    delta = b["reward"][:, 7] + cfg.algo.gamma * v_final - b["value"][:, 7]
    assert torch.allclose(b["advantage"][:, 7], delta, atol=1e-5)


def test_reference_loss_and_gradients_equal_clip_ppo_loss(collected):
    cfg, batch, actor, critic, loss_module, ref = collected
    torch.manual_seed(1)
    with torch.no_grad():  # move both policies away from the batch's so that both clips bind
        for p in (*actor.parameters(), *critic.parameters()):
            p.add_(0.1 * torch.randn_like(p))
    _load_peglab_weights(ref, actor, critic)
    flat = batch.reshape(-1)
    idx = torch.randperm(flat.shape[0])[: settings(cfg).minibatch_size]
    mb = flat[idx]
    out = loss_module(mb.unsqueeze(0))  # a group of one: per-sample losses [1, m]
    out = out.set("loss_objective", out["loss_objective"].mean()).set("loss_critic", out["loss_critic"].mean())
    assert float(out["clip_fraction"]) > 0 and float(out["value_clip_fraction"]) > 0
    objective, value_loss = ref.loss(_obs(mb), mb["action"], mb["action_log_prob"], mb["advantage"].squeeze(-1),
                                     mb["value_target"].squeeze(-1), mb["state_value"].squeeze(-1))
    assert abs(objective.item() - out["loss_objective"].item()) < 1e-5
    assert abs(value_loss.item() - out["loss_critic"].item()) < 1e-5

    (out["loss_objective"] + out["loss_critic"]).backward()
    (objective + value_loss).backward()
    head = gaussian_head(actor)
    pairs = [(head.log_std, ref.log_std), *zip(head.mean.net.parameters(), ref.actor.parameters(), strict=True),
             *zip(critic.module.net.parameters(), ref.critic.parameters(), strict=True)]
    for theirs, ours in pairs:
        assert torch.allclose(theirs.grad, ours.grad, atol=1e-5)


def test_reference_reproduces_a_peglab_cell(tmp_path):
    """Same seed, same settings: two iterations of the reference land on the cell's checkpoint (float rounding)."""
    cfg = compose(["env.train_horizon=256", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[]",
                   "progress=none", "threads=1"])
    run_cell(cfg, tmp_path / "cell")
    (ckpt,) = (tmp_path / "cell" / "checkpoints").glob("*.pt")
    state = torch.load(ckpt, weights_only=True)
    ref = ReferencePPO(cfg)
    ref.iteration()
    ref.iteration()
    actor = {k.removeprefix("module.0.module.mean.net."): v for k, v in state["actor"].items()}
    assert torch.allclose(ref.log_std.detach(), actor.pop("module.0.module.log_std"), atol=1e-5)
    for k, v in ref.actor.state_dict().items():
        assert torch.allclose(v, actor[k], atol=1e-5), k
    for k, v in ref.critic.state_dict().items():
        assert torch.allclose(v, state["critic"]["module.net." + k], atol=1e-5), k
    with open(tmp_path / "cell" / "curve.csv", newline="") as f:
        returns = [float(r["value"]) for r in csv.DictReader(f) if r["metric"] == "train_return"]
    assert returns == pytest.approx(ref.episode_returns, rel=1e-4)


def test_gae_by_hand():
    r = torch.tensor([[1.0, 2.0, 3.0]])
    v, vn = torch.tensor([[0.5, 0.5, 0.5]]), torch.tensor([[1.0, 1.0, 1.0]])
    done = torch.tensor([[False, True, False]])
    adv, ret = gae(r, v, vn, done, gamma=0.5, lmbda=0.5)
    d = r + 0.5 * vn - v  # [1, 2, 3]: every delta bootstraps; done only stops the carry
    assert adv.tolist() == [[d[0, 0] + 0.25 * d[0, 1], d[0, 1], d[0, 2]]]
    assert torch.equal(ret, adv + v)


def test_eager_rollout_equals_peglab_rollout():
    cfg = compose(["progress=none"])
    torch.manual_seed(0)
    policy = gaussian_head(build_actor(cfg, CPU)).mean
    kw = dict(n=32, horizon=300, seed=5, final_window=5, tail_window=100)
    ours = bench.eager_rollout(policy.net, cfg.env, **kw)
    theirs = rollout(policy, cfg.env, distribution="train", integral_input=True, **kw)
    for key, value in ours.items():
        assert torch.allclose(value.to(theirs[key].dtype), theirs[key], rtol=1e-5, atol=1e-5), key


@pytest.mark.skipif(not sb3_ppo.AVAILABLE, reason=sb3_ppo.MISSING)
def test_gym_env_steps_as_pegsim():
    cfg = compose(["progress=none"])
    sim = PegSim(cfg.env, 1, seed=3)
    env = sb3_ppo.PegGymEnv(cfg.env, seed=0)
    obs = env.set_trajectory({k: float(v[0]) for k, v in sim.traj.items()})
    gen = torch.Generator().manual_seed(0)
    for _ in range(60):
        s = sim.state
        assert obs == pytest.approx(torch.cat([s.error, s.error_integral], -1)[0].tolist(), rel=1e-4, abs=1e-5)
        u = torch.tensor([[2.0, 0.0]]) + torch.randn(1, 2, generator=gen)
        reward = float(sim.step(u)[0])
        obs, r, terminated, truncated, _ = env.step(u[0].numpy())
        assert r == pytest.approx(reward, rel=1e-4, abs=1e-5) and not terminated and not truncated


def test_bench_smoke_writes_the_table(tmp_path):
    res = bench.main(["--quick", "--widths", "32", "--windows", "1", "--iters-per-window", "1", "--warmup", "1",
                      "--eval-n", "32", "--eval-h", "100", "--audit-samples", "500", "--no-rss", "--no-learning",
                      "--no-phases", "--groups-w32", "", "--flops-arms", "ppo_tc:32,cppo:32", "--flops-rounds", "1",
                      "--flops-reps", "1", "--no-flops-compile", "--speedups-names", "fused_adam,weight_cache",
                      "--speedups-rounds", "1", "--speedups-iters", "1", "--speedups-warmup", "1",
                      "--speedups-group", "2", "--out", str(tmp_path)])
    by = {(r["metric"], r["impl"]): r for r in res["rows"]}
    expected = ["peglab", "reference", "peglab/reference"] + (["sb3", "peglab/sb3"] if sb3_ppo.AVAILABLE else [])
    for impl in expected:
        assert by["training W=32", impl]["center"] > 0
    assert by["evaluation 32x100, W=32", "peglab/reference"]["n"] == 1
    assert by["training W=32, compiled", "compiled/eager"]["center"] > 0  # eager and compiled side by side
    assert by["evaluation 32x100, W=32, compiled", "compiled/eager"]["n"] == 1
    header = "| measurement | unit | peglab | reference | sb3 | peglab/reference | peglab/sb3 | vs eager |"
    assert header in res["table"] and res["markdown"].read_text() == res["table"]
    # the update's FLOPs, by formula: per epoch and frame, both 3x32 MLPs' matmuls (4->32, 32->32 twice, 32->2 or
    # 32->1) forward, their weight gradients, and the input gradients of every layer but the first (the input
    # needs none); 2 FLOPs a multiply-add, 10 epochs. FlopCounterMode counts the same.
    macs = sum(3 * (4 * 32 + 2 * 32 * 32 + 32 * out) - 4 * 32 for out in (2, 1))
    assert by["ppo_tc 3x32", "FLOPs per env-step"]["center"] == pytest.approx(10 * 2 * macs / 1e6, rel=1e-6)
    assert 0 < by["ppo_tc 3x32", "share of sgemm"]["center"] < 1.5 and by["sgemm 512^3", "torch.mm, one thread"]
    assert by["cppo 3x32", "time vs ppo_tc"]["center"] > 0
    assert "| arm | FLOPs per env-step | update env-steps/s | achieved | share of sgemm |" in res["table"]
    # each switch on and off, on its workload (C-PPO for the weight cache), and every plain path at once
    # (each at the phase where it acts: Adam in the update, the cache in the collection, all of them in the total)
    for switch, phase in (("fused_adam", "update"), ("weight_cache", "collection"), ("all (the plain path)", "total")):
        on, off = by[switch, "on"], by[switch, "off"]
        assert on["center"] > 0 and off["center"] > 0 and on["phase"] == phase
        assert by[switch, "phase off / on"]["center"] == pytest.approx(off["center"] / on["center"])
        assert by[switch, "iteration off / on"]["center"] > 0
    assert by["weight_cache", "on"]["workload"].startswith("cppo 3x32, group of 2")
    assert "| switch | off runs | workload | phase | on | off | phase off / on | iteration off / on |" in res["table"]
    with open(res["csv"], newline="") as f:
        rows = list(csv.DictReader(f))
    assert {r["impl"] for r in rows if r["metric"] == "training W=32"} == set(expected)


def test_child_process_reports_time_and_peak_rss():
    args = bench.parse_args(["--quick", "--eval-n", "16", "--eval-h", "50"])
    res = bench.run_child("eval-eager", args)
    assert res["seconds"] > 0 and res["peak_rss_mib"] >= res["start_rss_mib"] > 0


def test_learning_table_names_failure_modes_by_hand():
    """benchmarks/learning.py's row: four trajectories, one pinned at x = 1, one off the surface, two settled."""
    from benchmarks.learning import eval_row, table

    ev = pd.DataFrame({"final_error": [0.0, 0.0, 1.2, 0.5], "final_e_x": [0.0, 0.0, 1.2, 0.0],
                       "final_e_f": [0.0, 0.0, 0.0, 0.5], "x_d": [1.5, 2.0, 2.2, 2.5], "f_d": [-1.0, -1.0, -1.0, -0.5],
                       "return_train_horizon": [-100.0, -200.0, -300.0, -400.0],
                       "failure_class": ["stuck", "stuck", "stuck", "drifting"]})
    row = eval_row("peglab", "ppo_tc", 0, 800, ev, [-10.0, -20.0], 0.25, x_lo=1.0)
    assert row["frac_gt_0.4"] == 0.5 and row["frac_gt_0.2"] == 0.5
    assert row["x_at_edge"] == 0.25 and row["no_contact"] == 0.25  # 2.2 - 1 = 1.2; |f_d| = 0.5
    assert row["det_return"] == -250.0 and row["train_return"] == -15.0
    assert row["failures_gt_0_4"] == "drifting 1 stuck 1"
    assert "| peglab | ppo_tc | 0 | 800 | -15 | -250 | 50.0% | 50.0% |" in table([row])


def test_value_clip_rule_clipped_scores_the_clipped_prediction_alone(collected):
    """algo.value_clip_rule=clipped (Stable-Baselines3's value loss): per sample critic_coeff (R - V_clip)^2 with
    V_clip = V_old + clamp(V - V_old, -eps, eps), so no critic gradient where the clamp binds; the default `max`
    (baselines) is never smaller and is larger where V moved away from R past the clip."""
    cfg, batch, actor, critic, max_loss, _ = collected
    clipped_loss, _ = make_loss(compose([*SMALL, "algo.value_clip_rule=clipped"]), actor, critic)
    mb = batch.reshape(-1)[: settings(cfg).minibatch_size].unsqueeze(0)
    v_old, target = mb["state_value"], mb["value_target"]
    assert (target < v_old).all()  # here every return lies below the critic's start: V moving up moves away
    torch.manual_seed(1)
    with torch.no_grad():  # move the critic so that V - V_old spreads both ways, past the clip on many samples
        for p in critic.parameters():
            p.add_(0.1 * torch.randn_like(p))
        critic.module.net[-1].bias.sub_((critic(mb.clone())["state_value"] - v_old).median())
    eps, coeff = cfg.algo.clip_epsilon, settings(cfg).critic_coeff
    v = critic(mb.clone())["state_value"]
    by_hand = coeff * (target - (v_old + (v - v_old).clamp(-eps, eps))).pow(2)
    got = clipped_loss.loss_critic(mb.clone())[0]
    assert torch.allclose(got, by_hand, rtol=1e-6, atol=1e-6)
    bound = ((v - v_old).abs() > eps).squeeze(-1)
    assert 0 < int(bound.sum()) < bound.numel()  # the clamp binds on some samples, not all
    grads = torch.autograd.grad(got.sum(), list(critic.parameters()), allow_unused=True, retain_graph=True)
    only_free = torch.autograd.grad(got.squeeze(-1)[~bound].sum(), list(critic.parameters()), allow_unused=True)
    for g, h in zip(grads, only_free, strict=True):  # the bound samples give the critic nothing
        assert torch.allclose(g, h, atol=1e-6)
    pessimistic = max_loss.loss_critic(mb.clone())[0]
    assert (pessimistic >= got - 1e-6).all() and (pessimistic > got + 1e-3).any()


def test_learning_tabulates_given_cells_by_their_overrides(tmp_path):
    """`python -m benchmarks.learning --cells ...`: a finished cell of any sweep is tabulated at the marks it
    evaluated, labelled by its identity overrides beyond the budget; an unfinished one is left out."""
    from omegaconf import OmegaConf

    from benchmarks import learning

    cell = tmp_path / "ppo_tc-net32c32-seed4-algo.value_clip_rule=clipped,scale.episodes=32"
    cell.mkdir()
    OmegaConf.save(compose(["seed=4", "algo.value_clip_rule=clipped"]), cell / "config.yaml")
    (cell / "provenance.json").write_text('{"identity": {"algo.value_clip_rule": "clipped", "scale.episodes": 32}}')
    ep = np.arange(1, 33)
    curve = pd.concat([pd.DataFrame({"iteration": (ep - 1) // 16, "episodes": ep, "metric": "train_return",
                                     "value": -ep.astype(float)}),
                       pd.DataFrame({"iteration": [0, 1], "episodes": [16, 32], "metric": "action_std",
                                     "value": [0.9, 0.7]})])
    curve.to_csv(cell / "curve.csv", index=False)
    pd.DataFrame({"mark": 32, "distribution": "train", "final_error": [0.1, 0.3], "final_e_x": [0.1, 0.3],
                  "final_e_f": [0.0, 0.0], "x_d": [2.0, 2.0], "f_d": [-1.0, -1.0],
                  "return_train_horizon": [-100.0, -300.0], "failure_class": ["none", "none"]}).to_csv(
        cell / "eval.csv", index=False)
    (cell / "DONE").write_text("")
    going = tmp_path / "ppo_tc-net32c32-seed5"
    going.mkdir()
    assert learning.main(["--cells", str(cell), str(going), "--marks", "16,32", "--out", str(tmp_path),
                          "--name", "t"]) == 0
    rows = pd.read_csv(tmp_path / "t" / "learning.csv")
    assert len(rows) == 1  # only mark 32 was evaluated; the unfinished cell is left out
    r = rows.iloc[0]
    assert r["impl"] == "peglab algo.value_clip_rule=clipped" and r["seed"] == 4 and r["mark"] == 32
    assert r["det_return"] == -200.0 and r["frac_gt_0.2"] == 0.5 and r["action_std"] == 0.7
    assert r["train_return"] == pytest.approx(-np.arange(17, 33).mean())  # the 16 episodes before the mark
    assert "peglab algo.value_clip_rule=clipped ppo_tc seed 4" in (tmp_path / "t" / "learning.md").read_text()
