#!/usr/bin/env bash
# Byte-identity of results across a refactor: the same tiny sweep (experiment=stability: ppo_tc and cppo 3x32,
# seeds 0 and 1; experiment=generalization on their checkpoints; the PI baseline) run by two checkouts, then every
# metrics table (curve.csv, eval.csv, audit.csv) compared byte for byte, cell by cell (matched by algo and seed:
# folder names may differ across versions). Usage: benchmarks/identical.sh BEFORE_CHECKOUT AFTER_CHECKOUT OUT_DIR
set -euo pipefail
before=$1 after=$2 out=$3
mkdir -p "$out"
py=${PYTHON:-$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/python}
common=(scale.episodes=16 "scale.checkpoint_marks=[16]" "scale.eval_marks=[16]" scale.generalization_episode=16
        progress=none)
for side in before after; do
  src=${!side}
  (cd "$src" && "$py" -m peglab -m experiment=stability "${common[@]}" "out_dir=$out/$side" >"$out/$side.log" 2>&1 &&
   "$py" -m peglab -m experiment=generalization "${common[@]}" "out_dir=$out/$side" >>"$out/$side.log" 2>&1 &&
   "$py" -m peglab algo=pi "${common[@]}" "out_dir=$out/$side" name=paper >>"$out/$side.log" 2>&1)
done
"$py" - "$out" <<'PY'
import sys, pathlib, yaml
out = pathlib.Path(sys.argv[1])
def cells(side):
    found = {}
    for cfg in (out / side).rglob("config.yaml"):
        if cfg.parent.name == ".hydra":
            continue
        c = yaml.safe_load(cfg.read_text())
        found[(c["job"], c["algo"]["name"], c["seed"])] = cfg.parent
    return found
b, a = cells("before"), cells("after")
assert b.keys() == a.keys() and len(b) >= 9, (sorted(b), sorted(a))
same = 0
for key in sorted(b):
    for table in ("curve.csv", "eval.csv", "audit.csv"):
        pb, pa = b[key] / table, a[key] / table
        if not pb.exists() and not pa.exists():
            continue
        ok = pb.read_bytes() == pa.read_bytes()
        same += ok
        print(f"{'identical' if ok else 'DIFFERENT'}  {key[0]:<10} {key[1]:<7} seed {key[2]}  {table:<10} "
              f"{pb.stat().st_size:>9} bytes")
        if not ok:
            sys.exit(1)
print(f"{same} tables in {len(b)} cells: byte-identical")
PY
