# peglab: `make help` lists the targets. `run` and `test` install into .venv first (once; later calls reuse it).
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=
SCALE ?= tiny
JOBS ?= $(shell nproc 2>/dev/null || echo 2)
TEST_JOBS ?= $(JOBS)

.DEFAULT_GOAL := help
.PHONY: help install run test test-slow lint clean reproduce-paper status pack unpack bench bench-learning identical

help: ## list the targets
	@awk 'BEGIN {FS = ":.*## "} /^[a-zA-Z_-]+:.*## / {printf "  make %-16s %s\n", $$1, $$2}' $(MAKEFILE_LIST)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade --quiet pip
	$(PY) -m pip install --quiet torch==2.13.0  # the CPU wheel first, so nothing pulls a CUDA build
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP) ## create .venv and install peglab with its pinned dependencies (idempotent)

run: $(STAMP) ## train and evaluate the default cell (ppo_tc, net=32, seed=0) at the tiny budget
	$(PY) -m peglab $(ARGS)

test: $(STAMP) ## run the test suite (without the tests marked slow), one worker per core (TEST_JOBS=1: one process)
	$(PY) -m pytest -m "not slow" -n $(TEST_JOBS) --dist loadfile --durations=15 $(PYTEST_ARGS)

test-slow: $(STAMP) ## run only the tests marked slow: ppo_tc over 800 episodes (its deterministic policy judged), the kill/resume, stopped-sweep and pack/unpack runs
	$(PY) -m pytest -m slow -n $(TEST_JOBS) --dist loadfile --durations=15 $(PYTEST_ARGS)

reproduce-paper: $(STAMP) ## the scale's presets (scale.presets) + report: SCALE=tiny (a smoke test) | quick (the phenomenon, widths <= 64) | workstation (the overfitting preset's arms, scale.arms) | paper; JOBS=jobs in parallel (a job: one (algo, net), every seed; a wide arm of scale.arms: one seed)
	$(PY) -m peglab.cli.reproduce --scale $(SCALE) --jobs $(JOBS) $(ARGS)

status: $(STAMP) ## where each cell of the paper's sweeps stands: make status SCALE=quick (launches nothing)
	$(PY) -m peglab.status outputs/paper/$(SCALE)

pack: ## a sweep folder's resumable state as one archive, to carry a long run to another machine: make pack DIR=outputs/paper/paper TO=run.tar.xz [LATEST=1: each cell's latest checkpoint only, what a resume needs] [LIVE=1: no checkpoints of done cells, which are not rerun (their weights: peglab policies)]
	@test -d "$(DIR)" -a -n "$(TO)" || { echo "make pack: give DIR=<sweep folder> TO=<archive.tar.xz>"; exit 2; }
	cd $(dir $(abspath $(DIR))) && find $(notdir $(abspath $(DIR))) -type f ! -name .lock ! -path '*/report/*' | sort \
	  $(if $(LIVE),| awk '{ line[NR] = $$0 } /\/DONE$$/ { d = $$0; sub(/\/DONE$$/, "", d); done[d] = 1 } END { for (i = 1; i <= NR; i++) { c = line[i]; if (sub(/\/checkpoints\/.*/, "", c) && (c in done)) continue; print line[i] } }') \
	  $(if $(LATEST),| awk '/\/checkpoints\/[^/]*\.pt$$/ { d = $$0; sub(/\/[^/]*$$/, "", d); last[d] = $$0; next } { print } END { for (d in last) print last[d] }') \
	  | tar -cJf $(abspath $(TO)) --no-recursion -T -
	@ls -l $(TO)

unpack: ## restore it under the folder it came from, then rerun the same command to resume: make unpack FROM=run.tar.xz DIR=outputs/paper
	@test -f "$(FROM)" -a -n "$(DIR)" || { echo "make unpack: give FROM=<archive.tar.xz> DIR=<parent folder>"; exit 2; }
	mkdir -p $(DIR) && tar -xJf $(FROM) -C $(DIR)

bench: $(STAMP) ## benchmarks: peglab eager and compiled (lone cells, groups) vs a pure-torch PPO vs SB3, eval, audit, RSS, phases, each speed-up on/off (ARGS="--windows 3 --widths 32" for one width; durations: docs/performance.md)
	$(PY) -m benchmarks.bench $(ARGS)

bench-learning: $(STAMP) ## does PPO learn? ppo_tc, cppo 3x32, seeds 0-2, 800 episodes, beside reference + SB3 (a long run; durations: docs/performance.md)
	$(PY) -m benchmarks.learning $(ARGS)

identical: $(STAMP) ## results byte-identical to REV's (a git revision) on a tiny sweep: make identical REV=a992997
	rm -rf .identical-before
	git worktree add -f --detach .identical-before $(REV)
	out=$$(mktemp -d /tmp/peglab-identical.XXXXXX); benchmarks/identical.sh .identical-before . $$out; rc=$$?; \
	git worktree remove --force .identical-before; \
	if [ $$rc -eq 0 ]; then rm -rf $$out; else echo "the two sweeps and their logs: $$out"; fi; exit $$rc

lint: $(STAMP) ## ruff over the package, the tests and the benchmarks
	$(PY) -m ruff check peglab tests benchmarks

clean: ## remove outputs/ (all cell folders!) and caches; keeps .venv
	rm -rf outputs .pytest_cache .ruff_cache
