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

# The demo and the committed tables run on iss-small 1.0.0 (datasets/iss-small-1.0.0.toml): the
# renders, splits and nominal frames of the default iss-small 1.1.0, without its four other
# conditions (whose ePSFs would add minutes to the demo and are scored by the transfer run).
DEMO_SPEC := iss-small-1.0.0
DEMO_DATASET := data/iss-small-1.0.0
# make demo: every row with one seed, on a demo budget (the pose table's Epochs column says so)
DEMO_UNET_EPOCHS ?= 1
DEMO_POSE_EPOCHS ?= 3
# make leaderboard: the committed tables, every learned pose row trained with 3 seeds at the presets' budgets
SEEDS ?= 0 1 2

.PHONY: leaderboard transfer

demo: $(STAMP)
	$(BIN)/rsobench generate --spec $(DEMO_SPEC) --out data
	$(BIN)/python benchmarks/leaderboard_run.py --dataset $(DEMO_DATASET) --results results --checkpoints checkpoints \
		--board results/leaderboard --seeds 0 --unet-epochs $(DEMO_UNET_EPOCHS) --pose-epochs $(DEMO_POSE_EPOCHS)

leaderboard: $(STAMP)
	$(BIN)/rsobench generate --spec $(DEMO_SPEC) --out data
	$(BIN)/python benchmarks/leaderboard_run.py --dataset $(DEMO_DATASET) --results results-published \
		--checkpoints checkpoints-published --board leaderboard --seeds $(SEEDS)

# make transfer: the transfer table (methods learnt on iss-small 1.1.0 nominal, scored on every condition,
# the high pass and the SL-16 rocket body, with in-domain references); several hours on 2 cores, resumable
transfer: $(STAMP)
	$(BIN)/python benchmarks/transfer_run.py --data data --results results-transfer --checkpoints checkpoints-transfer \
		--board leaderboard/transfer --seeds $(SEEDS)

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
