"""The cells of a sweep folder as tidy tables, and the grid each experiment preset asks for (torch-free).

Reads only cell files that `cells.read_cell` verified (done, checksums match). Rows a resumed run appended twice
are deduplicated (the last copy wins). An experiment's expected cells come from its preset in
`conf/experiment/<name>.yaml` (`hydra.sweeper.params`: algo and net lists) and the scale's `seeds` recorded in the
cells' configs, so a partial sweep lists what is missing instead of averaging fewer seeds in silence.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field, replace
from pathlib import Path

import pandas as pd

from peglab import names
from peglab.aggregate.cells import Cell
from peglab.aggregate.outcomes import DEFAULT_BOX
from peglab.aggregate.stats import dedupe_rows
from peglab.algos import ALGOS
from peglab.cells.identity import flatten, format_value, label
from peglab.evaluation.confusion import BOX_EDGE, box_edge
from peglab.schema import budget
from peglab.schema.presets import Arm, planned_seeds, selected_arms


@dataclass
class Pool:
    """Every verified cell of one sweep folder, as tables with algo/actor/critic/seed/variant columns."""

    scale: dict = field(default_factory=dict)
    cells: list[Cell] = field(default_factory=list)  # all cells found, any status
    common: dict = field(default_factory=dict)  # identity overrides every cell of the folder shares
    variants: list[str] = field(default_factory=lambda: [""])  # the arms' variants, in order
    curve: pd.DataFrame = field(default_factory=pd.DataFrame)  # training cells' curve.csv rows
    eval: pd.DataFrame = field(default_factory=pd.DataFrame)  # training cells' eval.csv rows
    general: pd.DataFrame = field(default_factory=pd.DataFrame)  # generalization cells' eval.csv rows
    pi_eval: pd.DataFrame = field(default_factory=pd.DataFrame)  # algo=pi cells (train and shifted)
    audit: pd.DataFrame = field(default_factory=pd.DataFrame)  # every done cell's audit.csv rows; `source`:
    # training, generalization or pi (the cell the rows came from)
    knobs: pd.DataFrame = field(default_factory=pd.DataFrame)  # <sweep>/knobs.csv (`peglab knobs`), done cells'
    partial: dict[str, int] = field(default_factory=dict)  # unfinished cells read (--partial): folder -> episodes
    reached: int | None = None  # the fewest training episodes among the trained cells read (None: none read)
    wide: dict | None = None  # the budget the widest cells ran (peglab.schema.budget), if any cell read ran one
    varies: tuple[str, ...] = ()  # scale keys the cells read do not share (a pool of arms only, `mixed_scale`)
    swept: tuple[str, ...] = ()  # identity keys some trained cell overrides beyond `common` (`variant_of`)
    dropped: frozenset = frozenset()  # (algo, actor, critic, variant, seed) left out on purpose (`drop_seeds`)

    @property
    def episodes(self) -> int:
        """The training episodes every claim can rely on: the scale's, or fewer where an unfinished cell was read."""
        episodes = int(self.scale.get("episodes", 0))
        return min(episodes, self.reached) if self.partial and self.reached is not None else episodes

    def arms(self, experiment: str) -> list[Arm]:
        """The preset's (algo, net) grid, once per variant found in the folder."""
        return [Arm(a.algo, a.actor, a.critic, v) for v in self.variants
                for a in selected_arms(experiment, self.scale.get("arms"))]

    def expected(self, experiment: str) -> list[tuple[Arm, int]]:
        """The (arm, seed) cells the scale trains: every seed of each arm, or those its `scale.arms` entries name;
        none `drop_seeds` left out (a pool of the seeds that reached the goal waits for no other)."""
        seeds = self.scale.get("seeds") or []
        planned = planned_seeds(self.scale.get("arms"), seeds)
        return [(arm, s) for arm in self.arms(experiment)
                for s in planned.get((arm.algo, arm.actor, arm.critic), seeds)
                if (arm.algo, arm.actor, arm.critic, arm.variant, s) not in self.dropped]

    def variant_of(self, cell: Cell) -> str:
        """A trained cell's swept keys as it ran them (`arm_words`: `algo.lr=0.0001 (default)`, `algo.lr=0.0003`);
        another cell's overrides beyond the folder's common ones ('' for none)."""
        over = {k: v for k, v in cell.identity.items() if self.common.get(k, _ABSENT) != v}
        return " ".join(arm_words(cell, over, self.swept)) if self.swept and _trained(cell) else label(over)

    def status_of(self, arm: Arm, seed: int, generalization: bool = False) -> str:
        """done, another status, or missing: the cell's state in this folder."""
        for c in self.cells:
            cfg = c.config
            if (_is_general(c) == generalization and cfg.get("algo", {}).get("name") == arm.algo
                    and cfg.get("net", {}).get("actor") == arm.actor and cfg.get("net", {}).get("critic") == arm.critic
                    and cfg.get("seed") == seed and self.variant_of(c) == arm.variant):
                return c.status
        return "missing"

    def drop_seeds(self, seeds: pd.DataFrame) -> Pool:
        """The same pool without the (algo, actor, critic, variant, seed) rows listed in `seeds` (a frame with those
        columns): their training, generalisation, audit and knobs rows. PI rows stay (PI has no training seed)."""
        keys = ["algo", "actor", "critic", "variant", "seed"]
        drop = pd.MultiIndex.from_frame(seeds[keys])

        def keep(df: pd.DataFrame) -> pd.DataFrame:  # vectorised: a paper-scale pool holds ~500k eval rows
            if df.empty or drop.empty:
                return df
            return df[~pd.MultiIndex.from_frame(df[keys]).isin(drop)]

        audit = self.audit
        if not audit.empty:
            audit = pd.concat([keep(audit[audit["source"] != PI_SOURCE]), audit[audit["source"] == PI_SOURCE]])
        return replace(self, curve=keep(self.curve), eval=keep(self.eval), general=keep(self.general),
                       audit=audit, knobs=keep(self.knobs),
                       dropped=self.dropped | set(seeds[keys].itertuples(index=False, name=None)))

    def only(self, variant: str) -> Pool:
        """The same pool restricted to one variant's cells."""
        pick = lambda df: df[df["variant"] == variant] if not df.empty else df  # noqa: E731
        return replace(self, cells=[c for c in self.cells if self.variant_of(c) == variant], variants=[variant],
                       curve=pick(self.curve), eval=pick(self.eval), general=pick(self.general),
                       knobs=pick(self.knobs),
                       audit=self.audit[(self.audit["variant"] == variant) | (self.audit["source"] == PI_SOURCE)]
                       if not self.audit.empty else self.audit)

    def with_scale(self, scale: dict) -> Pool:
        """The same pool read under another scale section (an arm's own, in a pool of arms that differ in it)."""
        return replace(self, scale=scale)


_ABSENT = object()
PI_SOURCE = names.PI_SOURCE


class MixedScale(ValueError):
    """The cells differ in their scale section, which the paper's claims cannot take (`_shared_scale`)."""


def common_overrides(cells: list[Cell]) -> dict:
    """The identity overrides (key and value) that every cell shares: shown once, not in each arm's label."""
    if not cells:
        return {}
    first = dict(cells[0].identity)
    return {k: v for k, v in first.items() if all(c.identity.get(k, _ABSENT) == v for c in cells[1:])}


def arm_words(cell: Cell, over: dict, swept: tuple[str, ...] | list[str]) -> list[str]:
    """Each swept key as the cell ran it: `key=value` where it overrides it (`over`), else the value its config.yaml
    holds, marked `(default)` (a key its config does not hold is left out)."""
    config = flatten(cell.config)
    return [f"{k}={format_value(over[k])}" if k in over else f"{k}={format_value(config[k])} (default)"
            for k in swept if k in over or k in config]


def swept_keys(cells: list[Cell], common: dict) -> tuple[str, ...]:
    """The identity keys (sorted) some trained cell of `cells` overrides beyond `common`."""
    return tuple(sorted({k for c in cells if _trained(c) and not _is_general(c)
                         for k, v in c.identity.items() if common.get(k, _ABSENT) != v}))


def _trained(cell: Cell) -> bool:
    name = cell.config.get("algo", {}).get("name")
    return name in ALGOS and ALGOS[name].trained


def _is_general(cell: Cell) -> bool:
    return cell.config.get("job") == names.JOB_GENERALIZE


def _read(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, keep_default_na=False, na_values=[""])


def _read_unfinished(path: Path) -> pd.DataFrame:
    """A table a live or stopped cell is still appending to: its rows up to the last complete line (a row being
    written is left out, as `store.Table.read` does); no file yet: no rows."""
    if not path.exists():
        return pd.DataFrame()
    text = path.read_text()
    text = text[: text.rfind("\n") + 1]
    return pd.read_csv(io.StringIO(text), keep_default_na=False, na_values=[""]) if text.count("\n") > 1 else \
        pd.DataFrame()


PARTIAL_STATUSES = (names.RUNNING, names.INTERRUPTED)  # `peglab aggregate --partial` reads these cells too


def load_knobs(pool: Pool, path: Path) -> None:
    """Attach `peglab knobs`'s table (its rows of the pool's done cells, with their variant) when `path` exists."""
    if not path.exists():
        return
    knobs = _read(path)
    root = path.parent  # knobs.csv names each cell by its folder relative to the sweep folder
    variants = {str(c.root.relative_to(root)): pool.variant_of(c) for c in pool.cells
                if c.status == names.DONE and c.root.is_relative_to(root)}
    knobs = knobs[knobs["cell"].isin(variants)]
    pool.knobs = knobs.assign(variant=knobs["cell"].map(variants))


def _shared_scale(done: list[Cell], mixed: bool = False) -> tuple[dict, dict | None, tuple[str, ...]]:
    """(The scale section the cells share, the budget the widest of them ran or None, the keys they do not share).
    The widest cells, which run a scale's own budget for them (peglab.schema.budget), share all of it but the keys that
    budget sets; the scale given is then the other cells'. Cells that differ otherwise are a ValueError, unless
    `mixed` (an arms report: each arm runs its own cells' scale): then the scale is the keys and values every cell
    holds alike, and the third item names the others."""
    parts: dict[str, list[dict]] = {"full": [], "wide": []}
    full = []
    for c in done:
        kind, part = budget.pool_scale(c.config)
        parts[kind].append(part)
        if kind == "full":
            full.append(c)
    wide = parts["wide"][0]["wide"] if parts["wide"] else None
    reduced = [{k: v for k, v in p.items() if k not in budget.SCALE_KEYS} for p in parts["full"] + parts["wide"]]
    differ = _differ(reduced) or _differ(parts["full"]) or _differ(parts["wide"])
    if differ and mixed:
        sections = [c.config.get("scale") or {} for c in done]  # a wide cell's: its budget's values
        varies = tuple(k for k in _differ(sections) if k != "wide")  # the budget's own: `Pool.wide`
        shared = {k: v for k, v in sections[0].items() if k not in (*varies, "wide")}
        one_budget = not _differ([{"wide": p["wide"]} for p in parts["wide"]])
        return shared, (wide if one_budget else None), varies
    named = [c.config["scale"]["arms"] for c in done if (c.config.get("scale") or {}).get("arms")]
    arms = named[0] if named else None  # scale.arms: what reproduce runs (a runtime key, not every cell's)
    if differ:
        raise MixedScale(f"the folder's cells differ in {', '.join(f'scale.{k}' for k in differ)}; the paper's "
                         "claims need one scale configuration: aggregate one outputs/<name>/<scale> folder at a time")
    shared = dict((full or done)[0].config.get("scale", {})) if done else {}
    if arms is not None:  # cells written before scale.arms lack it: the report expects the arms a cell names
        shared["arms"] = arms
    return shared, wide, ()


def _differ(sections: list[dict]) -> list[str]:
    """The keys (sorted) whose value is not the same in every one of `sections` (absent counts as a value)."""
    keys = sorted({k for s in sections for k in s})
    return [k for k in keys if any(s.get(k, _ABSENT) != sections[0].get(k, _ABSENT) for s in sections)]


def load_pool(cells: list[Cell], partial: bool = False, mixed_scale: bool = False) -> Pool:
    """Tables of the done cells (ids attached); the scale is the one the cells share (ValueError if they differ,
    unless `mixed_scale`: an arms report's pool, `_shared_scale`).

    partial=True also reads the running and interrupted cells, up to the last row they wrote (their tables carry
    no checksum yet: they are unverified); `Pool.partial` then maps each such cell folder to the training
    episodes it reached, and `Pool.reached` is the least episodes any trained cell read has reached."""
    done = [c for c in cells if c.status == names.DONE or (partial and c.status in PARTIAL_STATUSES)]
    scale, wide, varies = _shared_scale(done, mixed_scale)
    common = common_overrides(cells)
    pool = Pool(scale=scale, cells=cells, common=common, wide=wide, varies=varies, swept=swept_keys(cells, common))
    pool.variants = sorted({pool.variant_of(c) for c in cells if _trained(c)}) or [""]
    curves, evals, general, pis, audits = [], [], [], [], []
    pi_jobs: set[bool] = set()
    for c in done:
        trained = _trained(c)
        if not trained:  # PI ignores its seed (no training; eval_seed's trajectories):
            if _is_general(c) in pi_jobs:  # one cell per distribution, the first (lowest seed), not copies of it
                continue
            pi_jobs.add(_is_general(c))
        ids = {"algo": c.config["algo"]["name"], "actor": c.config["net"]["actor"],
               "critic": c.config["net"]["critic"], "seed": c.config["seed"], "variant": pool.variant_of(c),
               "cell": str(c.root)}
        read = _read if c.status == names.DONE else _read_unfinished
        ev = read(c.root / names.EVAL_FILE)
        if len(ev) and names.FINAL_E_X in ev:  # where a peg's failure ended: on the command box's edge?
            env = c.config.get("env") or {}
            ev = ev.assign(**{BOX_EDGE: box_edge(ev, env.get("u_x_clip") or DEFAULT_BOX, env.get("u_z_clip"))})
        elif len(ev):  # another task's: no position box
            ev = ev.assign(**{BOX_EDGE: False})
        ev = dedupe_rows(ev.assign(**ids), [names.EVAL_MARK, names.DISTRIBUTION, names.TRAJ]) if len(ev) else None
        source = PI_SOURCE if not trained else "generalization" if _is_general(c) else "training"
        if (c.root / names.AUDIT_FILE).exists():
            au = read(c.root / names.AUDIT_FILE)
            if len(au):
                audits.append(dedupe_rows(au.assign(**ids, source=source),
                                          [names.EVAL_MARK, names.DISTRIBUTION, "metric"]))
        if ev is None:  # an unfinished cell before its first evaluation: its curve only
            ev = pd.DataFrame()
        if not trained:
            pis.append(ev)
        elif _is_general(c):
            general.append(ev)
        else:
            evals.append(ev)
            cu = read(c.root / names.CURVE_FILE)
            cu = cu[cu["metric"] == names.TRAIN_RETURN].assign(**ids) if len(cu) else cu
            if len(cu):
                curves.append(dedupe_rows(cu, ["episodes"]))
            reached = int(cu["episodes"].max()) if len(cu) else 0
            if c.status != names.DONE:
                pool.partial[str(c.root)] = reached
            pool.reached = reached if pool.reached is None else min(pool.reached, reached)
    cat = lambda frames: (pd.concat([f for f in frames if len(f)], ignore_index=True)  # noqa: E731
                          if any(len(f) for f in frames) else pd.DataFrame())
    pool.curve, pool.eval, pool.general, pool.pi_eval = cat(curves), cat(evals), cat(general), cat(pis)
    pool.audit = cat(audits)
    return pool
