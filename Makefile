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

DEMO_DATASET := data/iss-small-1.0.0
RECOVERY := none arnoldi-tikhonov hgmres gk-tikhonov
LEARNED := unet gk-unet
POSE_RECOVERY := none gk-tikhonov gk-unet unet

demo: $(STAMP)
	$(BIN)/rsobench generate --out data
	for method in $(RECOVERY); do $(BIN)/rsobench evaluate $$method --dataset $(DEMO_DATASET) --out results || exit 1; done
	for method in $(LEARNED); do $(BIN)/rsobench train $$method --dataset $(DEMO_DATASET) --out checkpoints --results results \
		&& $(BIN)/rsobench evaluate $$method --dataset $(DEMO_DATASET) --out results || exit 1; done
	for recovery in $(POSE_RECOVERY); do \
		$(BIN)/rsobench train resnet18-svd --recovery $$recovery --dataset $(DEMO_DATASET) --out checkpoints --results results \
		&& $(BIN)/rsobench evaluate resnet18-svd --recovery $$recovery --dataset $(DEMO_DATASET) --out results || exit 1; \
		$(BIN)/rsobench evaluate nearest-train --recovery $$recovery --dataset $(DEMO_DATASET) --out results || exit 1; \
	done
	$(BIN)/rsobench evaluate random --recovery none --dataset $(DEMO_DATASET) --out results
	$(BIN)/rsobench leaderboard --results results --out results/leaderboard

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
