#!/usr/bin/env bash
# The overfitting preset at scale=workstation, its arms in the order they decide a claim, on WORKERS cores: each
# worker takes the next job of the list below, one cell (or one replicate group) per job. Run it in a checkout
# with .venv installed (`make install`); rerunning it resumes every unfinished cell from its latest checkpoint and
# skips the done ones. SIGTERM (or Ctrl-C) stops each running cell after a final checkpoint.
#   docs/results/overfitting-workstation/run.sh [WORKERS]      (default 2; run from the checkout's root)
set -u
workers=${1:-2}
common=(-m experiment=overfitting scale=workstation name=paper out_dir=outputs threads=1)  # one core per worker
jobs=(
  "algo=ppo_tc net=256 seed=0"
  "algo=ppo_tc net=256 seed=1"
  "algo=ppo_tc net=256 seed=2"
  "algo=ppo_tc net=32"          # the 3x32 control: its three seeds as one replicate group
  "algo=cppo net=512c32 seed=0"
  "algo=cppo net=512c32 seed=1"
  "algo=cppo net=512c32 seed=2"
  "algo=ppo_tc net=512c32 seed=0"
  "algo=cppo net=512 seed=0"
  "algo=ppo_tc net=512c32 seed=1"
  "algo=cppo net=512 seed=1"
  "algo=ppo_tc net=512c32 seed=2"
  "algo=cppo net=512 seed=2"
)
log=outputs/paper/workstation/run-logs
mkdir -p "$log"
next=$(mktemp); echo 0 > "$next"
pids=()
trap 'kill -TERM "${pids[@]}" 2>/dev/null; wait; exit 143' TERM INT
worker() {
  while :; do
    i=$(flock "$next" bash -c 'i=$(cat "$0"); echo $((i + 1)) > "$0"; echo $i' "$next")
    [ "$i" -lt "${#jobs[@]}" ] || return 0
    read -ra job <<< "${jobs[$i]}"
    echo "$(date -u +%FT%TZ) worker $1: start ${jobs[$i]}" >> "$log/queue.log"
    .venv/bin/python -m peglab "${common[@]}" "${job[@]}" > "$log/job$i.log" 2>&1 &
    child=$!
    trap 'kill -TERM $child 2>/dev/null; wait $child; exit 143' TERM
    wait $child; rc=$?
    echo "$(date -u +%FT%TZ) worker $1: exit $rc ${jobs[$i]}" >> "$log/queue.log"
    [ "$rc" -lt 128 ] || return "$rc"
  done
}
for w in $(seq 1 "$workers"); do worker "$w" & pids+=($!); done
wait
