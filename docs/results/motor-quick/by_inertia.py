"""The reading by the load's inertia: by_inertia.csv and by_inertia.png from the cells' eval.csv at their last mark.

    python docs/results/motor-quick/by_inertia.py outputs/motor/quick docs/results/motor-quick

Per test trajectory eval.csv holds its inertia J, its measured final error and the audit's prediction for its own
(mu, goal) (`predicted_equilibrium`: stable, or how it fails). Binned by J: the share the audit finds unstable
(anything but stable) and the share whose final error exceeds 0.2, per seed and distribution, and the final errors
themselves against J.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import yaml  # noqa: E402

BINS = [0.0, 0.02, 0.04, 0.06, 0.08, 0.10, 0.12, 0.15]


def cells(sweep: Path) -> list[tuple[str, pd.DataFrame]]:
    out = []
    for cell in sorted(sweep.iterdir()):
        if not (cell / "DONE").exists():
            continue
        cfg = yaml.safe_load((cell / "config.yaml").read_text())
        label = "PI" if cfg["algo"]["name"] == "pi" else f"{cfg['algo']['name']} seed {cfg['seed']}"
        ev = pd.read_csv(cell / "eval.csv")
        out.append((label, ev[ev["mark"] == ev["mark"].max()]))
    return out


def table(runs: list[tuple[str, pd.DataFrame]]) -> pd.DataFrame:
    rows = []
    for label, ev in runs:
        for dist, g in ev.groupby("distribution"):
            g = g.assign(J_bin=pd.cut(g["J"], BINS))
            for b, h in g.groupby("J_bin", observed=True):
                rows.append({"policy": label, "mark": int(h["mark"].iloc[0]), "distribution": dist,
                             "J_lo": b.left, "J_hi": b.right, "n": len(h),
                             "audit_unstable": round(float((h["predicted_equilibrium"] != "stable").mean()), 4),
                             "final_error_gt_0.2": round(float((h["final_error"] > 0.2).mean()), 4),
                             "final_error_median": round(float(h["final_error"].median()), 4),
                             "final_error_max": round(float(h["final_error"].max()), 4)})
    return pd.DataFrame(rows)


def figure(runs: list[tuple[str, pd.DataFrame]], tab: pd.DataFrame, path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    colors = {label: f"C{i}" for i, (label, _) in enumerate(runs)}
    for ax, dist in zip(axes[:2], ("train", "shifted"), strict=True):
        for label, ev in runs:
            g = ev[ev["distribution"] == dist]
            unstable = g["predicted_equilibrium"] != "stable"
            ax.scatter(g["J"][~unstable], g["final_error"][~unstable], s=3, color=colors[label], alpha=0.35)
            ax.scatter(g["J"][unstable], g["final_error"][unstable], s=9, color=colors[label], marker="x",
                       alpha=0.6, label=f"{label}: x = audit finds the goal unstable")
        ax.axhline(0.2, color="k", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.set_ylim(1e-5, 3)
        ax.set_xlabel("load inertia J (kg m^2)")
        ax.set_ylabel("final error (rad), log")
        ax.set_title(f"{dist} distribution: each test trajectory (dashed: 0.2)")
    axes[1].legend(fontsize=7, loc="lower right")
    ax = axes[2]
    for (label, dist), g in tab.groupby(["policy", "distribution"], sort=False):
        mid = (g["J_lo"] + g["J_hi"]) / 2
        ax.plot(mid, 100 * g["audit_unstable"], color=colors[label], ls="-" if dist == "train" else "--",
                marker="o", ms=3, label=f"{label}, {dist}")
    ax.set_xlabel("load inertia J (kg m^2), bins")
    ax.set_ylabel("% of draws whose goal equilibrium is unstable (audit)")
    ax.set_title("the audit by inertia (solid: train, dashed: shifted)")
    ax.legend(fontsize=7)
    fig.suptitle("motor/quick at the last mark: PPO-TC's goal is unstable for the heavy loads, where the rollouts "
                 "oscillate (mostly below 0.2)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(sweep: str, dest: str) -> None:
    runs = cells(Path(sweep))
    tab = table(runs)
    tab.to_csv(Path(dest) / "by_inertia.csv", index=False)
    figure(runs, tab, Path(dest) / "by_inertia.png")


if __name__ == "__main__":
    main(*sys.argv[1:3])
