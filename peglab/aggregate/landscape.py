"""Fig. 1(a) of the paper made real: the return landscape of a PI force controller and its stability boundary.

Reads `landscape_points.csv` (written by the landscape job), writes `landscape.csv` (the grid behind the figure)
and `landscape.png` / `landscape.pdf`: the expected return over the training distribution and the fraction of
trajectories that do not settle, over (p, q), with the boundaries K_sur (p + dt q / 2) = 9 for several K_sur
(above a line, every surface at least that stiff oscillates).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from peglab import names

BOUNDARY_K = (5.0, 10.0, 15.0, 21.0, 31.0)


def landscape_figure(folder: Path | str, dt: float = 0.002) -> list[Path]:
    folder = Path(folder)
    src = folder / names.LANDSCAPE_POINTS_FILE
    try:
        points = pd.read_csv(src)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ValueError(f"{src} cannot be read ({exc})") from exc
    missing = {"p", "q", "mean_return", "frac_unsettled"} - set(points.columns)
    if missing:
        raise ValueError(f"{src} lacks the columns {sorted(missing)}")
    points = points.drop_duplicates(subset=["p", "q"], keep="last").sort_values(["q", "p"])
    grid = points.copy()
    for K in BOUNDARY_K:
        grid[f"stable_K{K:g}"] = K * (grid.p + dt * grid.q / 2) < 9
    csv = folder / names.LANDSCAPE_FILE
    grid.to_csv(csv, index=False)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ps, qs = np.sort(points.p.unique()), np.sort(points.q.unique())
    shape = (len(qs), len(ps))
    ret = points.pivot(index="q", columns="p", values="mean_return").reindex(index=qs, columns=ps).to_numpy()
    uns = points.pivot(index="q", columns="p", values="frac_unsettled").reindex(index=qs, columns=ps).to_numpy()
    assert ret.shape == shape
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, data, title, cmap in ((axes[0], ret, "expected return (training distribution, 4000 steps)", "viridis"),
                                  (axes[1], uns, "fraction of trajectories that do not settle", "magma")):
        mesh = ax.pcolormesh(ps, qs, data, shading="nearest", cmap=cmap)
        fig.colorbar(mesh, ax=ax)
        p_line = np.linspace(ps.min(), ps.max(), 200)
        for K in BOUNDARY_K:
            q_line = 2 * (9 / K - p_line) / dt
            ok = (q_line >= qs.min()) & (q_line <= qs.max())
            if ok.any():
                ax.plot(p_line[ok], q_line[ok], "w--", lw=1)
                ax.annotate(f"K={K:g}", (p_line[ok][0], q_line[ok][0]), color="w", fontsize=8)
        ax.set_xlabel("p = du_z/de_f")
        ax.set_ylabel("q = du_z/dsigma_f")
        ax.set_title(title, fontsize=10)
    best = points.loc[points.mean_return.idxmax()]
    for ax in axes:
        ax.plot([best.p], [best.q], marker="*", color="red", ms=12, ls="none", label="highest return")
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle("PI force gains over the training distribution; dashed: K_sur (p + dt q/2) = 9, above a line "
                 "every surface at least that stiff oscillates", fontsize=10)
    outs = [folder / names.LANDSCAPE_FIG_PNG, folder / names.LANDSCAPE_FIG_PDF]
    for path in outs:
        fig.savefig(path, dpi=150)
    plt.close(fig)
    return [csv, *outs]
