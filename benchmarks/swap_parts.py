"""Which part of a C-PPO policy moved its deterministic return between two checkpoints? (an analysis, not a test)

`python -m benchmarks.swap_parts CELL EARLY LATE [--trajectories N]`: loads the checkpoints at episodes EARLY and
LATE of a done C-PPO cell and rolls out, deterministically on the cell's own test trajectories (first N of them),
the late policy with one part put back to its early value at a time: the biases `b`, the gain knobs `mix`, the
monotone nets `N`. The part whose swap restores the early return is what changed it. Then both means under both
checkpoints' exploration noise (4000-step episodes, a fixed noise stream): what the training return's rise is
made of. Prints one line per variant.
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import torch
import yaml

from peglab.cells.store import CellFiles
from peglab.evaluation.protocol import eval_seed
from peglab.evaluation.rollout import rollout
from peglab.learning.policy import build_actor, gaussian_head
from peglab.schema.validation import from_dict


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cell", type=Path)
    ap.add_argument("early", type=int)
    ap.add_argument("late", type=int)
    ap.add_argument("--trajectories", type=int, default=256)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = from_dict(yaml.safe_load((args.cell / "config.yaml").read_text()))
    files = CellFiles(args.cell)

    def load(episode: int):
        actor = build_actor(cfg, torch.device("cpu"))
        actor.load_state_dict(CellFiles.load_checkpoint(files.checkpoint_at(episode, cfg.env.num_envs))["actor"])
        head = gaussian_head(actor)
        return head.mean, head.log_std.detach().exp()

    (early, std_early), (late, std_late) = load(args.early), load(args.late)

    def run(policy, horizon: int) -> dict:
        return rollout(policy, cfg.env, n=args.trajectories, horizon=horizon, seed=eval_seed(cfg, "train"),
                       distribution="train", integral_input=cfg.algo.integral_input)

    print(f"{args.cell.name}: b at {args.early} {[round(v, 3) for v in early.b.tolist()]}, at {args.late} "
          f"{[round(v, 3) for v in late.b.tolist()]}")
    variants = {f"episode {args.early}": early, f"episode {args.late}": late}
    for part in ("b", "mix", "N"):
        m = copy.deepcopy(late)
        with torch.no_grad():
            src, dst = getattr(early, part), getattr(m, part)
            dst.copy_(src) if isinstance(src, torch.nn.Parameter) else dst.load_state_dict(src.state_dict())
        variants[f"episode {args.late}, {part} from {args.early}"] = m
    for name, m in variants.items():
        r = run(m, cfg.env.test_horizon)
        print(f"  deterministic  {name:<28} return {float(r['return_train_horizon'].mean()):9.1f}  "
              f"> 0.4: {float((r['final_error'] > 0.4).float().mean()):.2%}")
    for name in (f"episode {args.early}", f"episode {args.late}", f"episode {args.late}, b from {args.early}"):
        for std_name, std in ((f"std of {args.early}", std_early), (f"std of {args.late}", std_late)):
            gen = torch.Generator().manual_seed(7)
            mean = variants[name]

            def noisy(*x, mean=mean, std=std, gen=gen):
                u = mean(*x)
                return u + std * torch.randn(u.shape, generator=gen)

            r = run(noisy, cfg.env.train_horizon)
            print(f"  with noise     {name:<28} {std_name:<14} return {float(r['return_train_horizon'].mean()):9.1f}")


if __name__ == "__main__":
    main()
