# rsobench front door: `make demo` and `make test` each set up .venv by themselves.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test venv bench clean-venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found: rsobench needs Python 3.11 (bpy 5.0.1 wheels exist only for 3.11)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

# Studies (rsobench study list): a stage is done when its outputs are in the study's board;
# datasets, restored images and training runs go to the cache ($RSOBENCH_CACHE, default
# ~/.cache/rsobench) and are regenerated when a pending stage needs them. UNTIL=2h30m stops a
# sitting at a stage boundary before that deadline; the same command goes on from there.
# make demo: the small leaderboard's stages on iss-small-1.0.0 at a demo budget (seed 0, 1 U-Net epoch,
# 3 pose epochs; the pose table's Epochs column says so), its board in results/leaderboard.
# make leaderboard: the committed leaderboard/ on iss-ladder-1.0.0 r0-105mm (3 seeds, 40,000 pose
# samples; copies what make ladder ran). The small board: rsobench study run small.
# make transfer: the committed leaderboard/transfer/ (hours on 2 cores).
# make ladder: the committed leaderboard/ladder/, the severity ladder (many hours: run it in sittings).
UNTIL ?=
STUDY_ARGS = $(if $(UNTIL),--until $(UNTIL))

.PHONY: leaderboard transfer ladder site

demo: $(STAMP)
	$(BIN)/rsobench study run demo --board results/leaderboard --no-progress $(STUDY_ARGS)

leaderboard: $(STAMP)
	$(BIN)/rsobench study run leaderboard --no-progress $(STUDY_ARGS)

transfer: $(STAMP)
	$(BIN)/rsobench study run transfer --no-progress $(STUDY_ARGS)

ladder: $(STAMP)
	$(BIN)/rsobench study run ladder --no-progress $(STUDY_ARGS)

# make site: the static leaderboard site of every committed board in site/ (open site/index.html)
site: $(STAMP)
	$(BIN)/rsobench site --results leaderboard --out site

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The pytest-benchmark suite (benchmarks/test_*.py) saves its JSON under .benchmarks/ (git-ignored);
# then the scripts. Quick run: make bench BENCH_ARGS="--benchmark-min-rounds=1 --benchmark-max-time=0.1";
# the slow (GPU-sized) cases alone: BENCH_ARGS="-m slow".
BENCH_ARGS ?=
bench: $(STAMP)
	$(BIN)/python -m pytest benchmarks --benchmark-only --benchmark-autosave --benchmark-storage=.benchmarks \
		--benchmark-columns=median,iqr,min,rounds $(BENCH_ARGS)
	$(BIN)/python benchmarks/bench_generate.py
	$(BIN)/python benchmarks/bench_evaluate.py
	$(BIN)/python benchmarks/bench_psf.py
	$(BIN)/python benchmarks/bench_import.py

clean-venv:
	rm -rf $(VENV)
