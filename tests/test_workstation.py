"""scale=workstation: `scale.arms` (validated, narrowing the report's expected cells, a resumable runtime key),
`peglab reproduce`'s queue of arms and its FLOP cost model for wide cells, checked by hand."""

from __future__ import annotations

import subprocess as sp

import pytest

from peglab.cells.store import config_diff
from peglab.cli import compose
from peglab.cli import reproduce as rp
from peglab.schema import costs
from peglab.schema.presets import Arm, arm_of, selected_arms


def test_the_workstation_scale_lists_its_arms_in_the_claims_order():
    cfg = compose(["scale=workstation", "experiment=overfitting"])
    assert cfg.scale.arms[:3] == ["ppo_tc:256", "ppo_tc:32", "cppo:512c32@0+1"] and cfg.scale.wide is None
    assert cfg.scale.episodes == 3000 and cfg.scale.eval_trajectories == 1000
    assert arm_of("cppo:512c32") == ("cppo", "512c32", Arm("cppo", 512, 32))
    assert selected_arms("overfitting", ["cppo:512c32", "ppo_tc:256"]) == [Arm("ppo_tc", 256, 256),
                                                                           Arm("cppo", 512, 32)]  # grid order
    assert len(selected_arms("overfitting", None)) == 12


@pytest.mark.parametrize("arms, match", [("[ppo_tc:77]", r"scale.arms\[0\].*net one of"),
                                         ("[ppo_tc]", r"scale.arms\[0\].*algo:net"),
                                         ("[ppo:256]", r"scale.arms\[0\].*in no grid"),
                                         ("[ppo_tc:256,ppo_tc:256]", r"scale.arms\[1\].*seeds \[0, 1, 2\] an earlier"),
                                         ("[ppo_tc:256@0+1,ppo_tc:256@1]", r"scale.arms\[1\].*seeds \[1\] an earlier"),
                                         ("[ppo_tc:256@7]", r"scale.arms\[0\].*seeds \[7\] are not in scale.seeds"),
                                         ("[ppo_tc:256@x]", r"scale.arms\[0\].*integers joined by \+"),
                                         ("[ppo_tc:32@0]", r"scale.arms\[0\].*narrow arm.*from 128 units"),
                                         ("[]", "non-empty")])
def test_a_bad_arm_is_refused_naming_the_key(arms, match):
    with pytest.raises(ValueError, match=match):
        compose(["scale=workstation", f"scale.arms={arms}"])


def test_an_entry_names_the_seeds_it_trains_and_the_report_expects_their_union():
    from peglab.aggregate.data import Pool
    from peglab.schema.presets import entry_seeds, planned_seeds

    assert entry_seeds("cppo:512@2+0", [0, 1, 2]) == [0, 2] and entry_seeds("cppo:512", [0, 1, 2]) == [0, 1, 2]
    assert arm_of("cppo:512@1+2") == ("cppo", "512", Arm("cppo", 512, 512))
    arms = ["ppo_tc:32", "cppo:512@0", "ppo_tc:256@1", "cppo:512@2"]
    assert planned_seeds(arms, [0, 1, 2]) == {("ppo_tc", 32, 32): [0, 1, 2], ("cppo", 512, 512): [0, 2],
                                              ("ppo_tc", 256, 256): [1]}
    cfg = compose(["scale=workstation", f"scale.arms=[{','.join(arms)}]"])  # valid: no (arm, seed) twice
    jobs = rp.arm_jobs({**rp.scale_config("workstation"), "arms": list(cfg.scale.arms)}, [], 1)
    assert [label for label, _, _ in jobs] == ["ppo_tc 3x32 seeds [0, 1, 2]", "cppo 3x512 seed 0",
                                               "ppo_tc 3x256 seed 1", "cppo 3x512 seed 2"]
    assert jobs[2][1][-1] == "seed=1"
    pool = Pool(scale={"seeds": [0, 1, 2], "arms": arms})
    assert pool.expected("overfitting") == [(Arm("ppo_tc", 32, 32), 0), (Arm("ppo_tc", 32, 32), 1),
                                            (Arm("ppo_tc", 32, 32), 2), (Arm("ppo_tc", 256, 256), 1),
                                            (Arm("cppo", 512, 512), 0), (Arm("cppo", 512, 512), 2)]
    # the estimate counts the seeds the entries train: two cppo 3x512 seeds, one ppo_tc 3x256
    by = {label: hours for label, _, hours in jobs}
    assert rp.estimate_cpu_hours({**rp.scale_config("workstation"), "arms": arms})["overfitting"] == pytest.approx(
        sum(by.values()))


def test_arms_is_a_runtime_key_a_cell_written_without_it_resumes():
    old = {"scale": {"episodes": 3000, "seeds": [0, 1, 2]}, "algo": {"name": "ppo_tc"}}
    new = {"scale": {"episodes": 3000, "seeds": [0, 1, 2], "arms": ["ppo_tc:256"]}, "algo": {"name": "ppo_tc"}}
    assert config_diff(old, new) == []


def test_update_flops_by_hand():
    # ppo_tc 3x256, per epoch and frame: actor 4-256-256-256-2, critic 4-256-256-256-1; forward + weight gradients
    # of every layer, input gradients of all but the first; 2 FLOPs a multiply-add, 10 epochs
    actor = 4 * 256 + 2 * 256 * 256 + 256 * 2
    critic = 4 * 256 + 2 * 256 * 256 + 256 * 1
    assert costs.update_flops("ppo_tc", 256, 256) == 10 * 2 * (3 * actor - 4 * 256 + 3 * critic - 4 * 256)
    # C-PPO: two monotone nets 1-512-512-512-1 (one per channel) and a 3x32 critic: twice PPO's actor FLOPs
    mono = 512 + 2 * 512 * 512 + 512
    critic32 = 4 * 32 + 2 * 32 * 32 + 32
    assert costs.update_flops("cppo", 512, 32) == 10 * 2 * (2 * (3 * mono - 512) + 3 * critic32 - 4 * 32)
    ratio = costs.update_flops("cppo", 512, 32) / costs.update_flops("ppo_tc", 512, 32)
    assert 1.95 < ratio < 2.05
    # wide cells cost their FLOPs at UPDATE_GFLOPS plus the rest of an iteration; narrow ones the measured table
    secs = 4000 * costs.update_flops("ppo_tc", 256, 256) / (costs.UPDATE_GFLOPS * 1e9) / (1 - costs.COLLECTION_SHARE)
    assert costs.seconds_per_episode("ppo_tc", 256, 256, True) == pytest.approx(secs)
    assert costs.seconds_per_episode("ppo_tc", 32, 32, False) == costs.SECONDS_PER_EPISODE[32]


def test_the_queue_runs_each_arm_in_order_wide_seeds_apart():
    scale = rp.scale_config("workstation")
    jobs = rp.arm_jobs(scale, ["scale=workstation"], threads=1)
    labels = [label for label, _, _ in jobs]
    assert labels[:5] == ["ppo_tc 3x256 seed 0", "ppo_tc 3x256 seed 1", "ppo_tc 3x256 seed 2",
                          "ppo_tc 3x32 seeds [0, 1, 2]", "cppo 3x512/3x32 seed 0"]
    # every claim's arm has a seed before the costliest arms' others run
    assert labels[5:] == ["cppo 3x512/3x32 seed 1", "cppo 3x32 seeds [0, 1, 2]", "cppo 3x512/3x32 seed 2",
                          "ppo_tc 3x512/3x32 seed 0", "cppo 3x512 seed 0", "ppo_tc 3x512/3x32 seed 1",
                          "ppo_tc 3x512/3x32 seed 2", "cppo 3x512 seed 1", "cppo 3x512 seed 2"]
    first = jobs[0][1]
    assert first[:3] == ["-m", "experiment=overfitting", "threads=1"] and first[-3:] == ["algo=ppo_tc", "net=256",
                                                                                        "seed=0"]
    assert not any(a.startswith("seed=") for a in jobs[3][1])  # a narrow arm: its seeds as one replicate group
    # threads on the command line (`make reproduce-paper ARGS=threads=1`) replace the share of the cores per job
    given = rp.arm_jobs(scale, ["scale=workstation", "threads=1"], threads=2)[0][1]
    assert [a for a in given if a.startswith("threads=")] == ["threads=1"]
    assert [a for a in rp.arm_jobs(scale, [], threads=2)[0][1] if a.startswith("threads=")] == ["threads=2"]
    by = {label: hours for label, _, hours in jobs}
    # a wide seed's hours: 3000 episodes at the FLOP model's seconds, plus 4 evaluations of 1000 x 8000 steps
    train = 3000 * costs.seconds_per_episode("cppo", 512, 32, True)
    evals = 4 * 1000 * 8000 / 1e6 * costs.EVAL_SECONDS_PER_MILLION_STEPS[512] / costs.EVAL_COMPILE_GAIN
    assert by["cppo 3x512/3x32 seed 0"] == pytest.approx((train + evals) / 3600)
    assert rp.estimate_cpu_hours(scale)["overfitting"] == pytest.approx(sum(by.values()))


def test_reproduce_runs_the_queue_on_its_workers_then_pi_knobs_and_the_report(tmp_path, monkeypatch, capsys):
    calls, live = [], []

    class Job:
        def __init__(self, cmd, **kw):
            calls.append(cmd[3:])
            live.append(self)
            self.pid, self.returncode, self.polls = len(calls), None, 0

        def poll(self):  # each job runs for two polls; never more than --jobs at once
            assert sum(j.returncode is None for j in live) <= 2
            self.polls += 1
            if self.polls > 2:
                self.returncode = 0
            return self.returncode

        def wait(self):
            self.returncode = 0
            return 0

    monkeypatch.setattr(rp.subprocess, "Popen", Job)
    monkeypatch.setattr(rp.subprocess, "run", lambda cmd, **kw: calls.append(cmd[2:]) or sp.CompletedProcess(cmd, 0))
    monkeypatch.setattr(rp.time, "sleep", lambda s: None)
    assert rp.main(["--scale", "workstation", "--jobs", "2", "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "scale.arms, in the order they run:" in out and "cppo 3x512 seed 2" in out
    jobs = rp.arm_jobs(rp.scale_config("workstation"), [], 1)
    trained = [c for c in calls if c[:2] == ["-m", "experiment=overfitting"]]
    assert len(trained) == len(jobs) == 14
    assert [c[-1] for c in trained[:3]] == ["seed=0", "seed=1", "seed=2"]
    timings = (tmp_path / "paper" / "workstation" / "reproduce_timings.csv").read_text().splitlines()
    assert len(timings) == 1 + 14 + 2 and timings[1].startswith("ppo_tc 3x256 seed 0,")
