"""`peglab knobs FOLDER`: every trained cell's policy at each checkpoint mark, read as a controller (knobs.csv).

For each done training cell under FOLDER and each of its checkpoints at `scale.checkpoint_marks`, the deterministic
policy at the goal with no integral, e = 0 and sigma = 0 (the state a trajectory settles to), named here for the
peg (another task's: its outputs for the actions, its channels for the errors, e.g. the motor's u0_theta, kp_theta):
- `u0_x`, `u0_z`: its action there (for C-PPO the biases b);
- `kp_x`, `kp_f`: du_x/de_x and du_z/de_f, the proportional gains (the diagonal of the policy's Jacobian);
  `ki_x`, `ki_f`: du/dsigma on the same channels (absent for algo=ppo, which does not read sigma); `cross`: the
  largest off-diagonal |du_i/de_j| and |du_i/dsigma_j| (exactly 0 for C-PPO, by construction);
- `std_x`, `std_z`: the exploration noise exp(log_std) the training return is earned with;
- a mean's own `knobs()`: C-PPO's `m_x`, `m_f`, its gain knobs sigmoid(mix) in (0, 1) (algos/cppo_mean.py: the
  slope is h_lo + (h_hi - h_lo) m N'(r)); cppo_lam's `lam_rel_x`, `lam_rel_f`, its learned lam over the nominal.
Writes FOLDER/knobs.csv (cell: the folder relative to FOLDER, algo, actor, critic, seed, episode: the checkpoint
mark, as eval.csv names its marks, knob, value);
`peglab aggregate` draws it (knobs_stability.png, a report section) when present. Reads checkpoints only: the
cells are not changed.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from pathlib import Path

import torch
import yaml

from peglab import names
from peglab.algos import spec
from peglab.cells.checkpoints import load_weights
from peglab.cells.store import CellFiles, atomic_write
from peglab.envs import task
from peglab.learning.policy import build_actor, gaussian_head
from peglab.schema.validation import from_dict

COLUMNS = ("cell", "algo", "actor", "critic", "seed", "episode", "knob", "value")


def _off_diagonal(j: torch.Tensor) -> list[float]:
    return [abs(float(j[a, c])) for a in range(j.shape[0]) for c in range(j.shape[1]) if a != c]


@torch.no_grad()
def policy_knobs(actor, integral: bool, task_name: str = "peg") -> dict[str, float]:
    """The knobs above for one (solo) actor of the task `task_name`, action i read against error channel i (the
    peg: u_x, u_z against e_x, e_f); `integral`: the policy reads sigma (algo.integral_input). Actions are named
    by the task's outputs (the peg's x, z), channels by its channels (x, f)."""
    t = task(task_name)
    acts = t.outputs if len(t.outputs) == t.actions else tuple(f"a{i}" for i in range(t.actions))
    head = gaussian_head(actor)
    mean = head.mean
    zero = torch.zeros(1, len(t.channels))
    inputs = (zero, zero) if integral else (zero,)
    u0 = mean(*inputs)[0]
    with torch.enable_grad():
        jac = torch.func.jacrev(lambda *x: mean(*x)[0], argnums=tuple(range(len(inputs))))(*inputs)
    je = jac[0][:, 0, :]  # [actions, error channels]
    out = {f"u0_{a}": float(u0[i]) for i, a in enumerate(acts)}
    out |= {f"kp_{c}": float(je[i, i]) for i, c in enumerate(t.channels)}
    cross = _off_diagonal(je)
    if integral:
        js = jac[1][:, 0, :]
        out |= {f"ki_{c}": float(js[i, i]) for i, c in enumerate(t.channels)}
        cross += _off_diagonal(js)
    out["cross"] = max(cross, default=0.0)
    std = head.log_std.detach().exp().reshape(-1)
    out |= {f"std_{a}": float(std[i]) for i, a in enumerate(acts)}
    if hasattr(mean, "knobs"):  # a mean's own readings (C-PPO's gain knobs: algos.cppo_mean)
        out |= mean.knobs()
    return out


def cell_knobs(root: Path, name: str) -> list[tuple]:
    """Rows of one done training cell, named `name` (none for a cell that is not done, not trained, or a
    generalization cell)."""
    files = CellFiles(root)
    if not (root / names.DONE_FILE).exists() or not files.config.exists():
        return []
    raw = yaml.safe_load(files.config.read_text())
    if raw.get("job") != names.JOB_CELL or not spec(raw["algo"]["name"]).trained:
        return []
    cfg = from_dict(raw)
    rows = []
    actor = build_actor(cfg, torch.device("cpu"))  # one module, each checkpoint's state loaded into it
    for mark in cfg.scale.checkpoint_marks:
        try:
            path = files.checkpoint_at(mark, cfg.env.num_envs)
        except ValueError as exc:  # a mark whose checkpoint is gone (a resumed run carries only its latest one)
            print(f"peglab knobs: skipped mark {mark}: {exc}", file=sys.stderr)
            continue
        load_weights(actor, path)
        rows += [(name, cfg.algo.name, cfg.net.actor, cfg.net.critic, cfg.seed, mark, k, v)
                 for k, v in policy_knobs(actor, cfg.algo.integral_input, cfg.env.name).items()]
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab knobs", description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="a sweep folder (outputs/<name>/<scale>)")
    args = ap.parse_args(argv)
    if not args.folder.is_dir():
        print(f"peglab knobs: error: {args.folder} is not a folder", file=sys.stderr)
        return 2
    rows = []
    for cfg_path in sorted(args.folder.rglob(names.CONFIG_FILE)):
        if cfg_path.parent.name == ".hydra":
            continue
        try:
            rows += cell_knobs(cfg_path.parent, str(cfg_path.parent.relative_to(args.folder)))
        except ValueError as exc:  # a missing or unreadable checkpoint: name it, go on with the others
            print(f"peglab knobs: error: {exc}", file=sys.stderr)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    writer.writerows(rows)
    atomic_write(args.folder / names.KNOBS_FILE, buf.getvalue())
    print(f"wrote {args.folder / names.KNOBS_FILE}: {len(rows)} rows")
    return 0


if __name__ == "__main__":
    sys.exit(main())
