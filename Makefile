# Two entry points: `make demo` (the main job) and `make test`. Each builds .venv when missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
WORKSPACE ?= ghost_workspace
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test lint venv clean dashboard experiment bench

$(BIN)/ghost: pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(BIN)/ghost

venv: $(BIN)/ghost

# The whole pipeline on a fresh workspace, one `ghost` command a step: record robot demos of the
# three in-distribution tasks and human demos of the held-out one, validate, index, slice, train
# small π_hi, π_lo and DP runs and score π_hi's sub-goals offline.
DEMO_EPISODES ?= 2
# Training steps of the demo's small runs (a few minutes in all on 2 CPU cores; see docs/training.md).
DEMO_HI_STEPS ?= 300
DEMO_LO_STEPS ?= 100
# Trials per task of the shipped π_lo and of GHOST with the shipped π_hi (about 5 s each here).
DEMO_SHIPPED_TRIALS ?= 5
demo: venv
	rm -rf $(WORKSPACE)
	$(BIN)/ghost sim tasks
	for task in mug-in-bin plate-on-table plate-in-bin; do \
	  $(BIN)/ghost sim record --task $$task --embodiment robot --episodes $(DEMO_EPISODES) --seed 0 --workspace $(WORKSPACE) || exit 1; \
	done
	$(BIN)/ghost sim record --task mug-on-table --embodiment human --episodes $(DEMO_EPISODES) --seed 0 --workspace $(WORKSPACE)
	$(BIN)/ghost logs check $(WORKSPACE)/episodes/*.mcap
	$(BIN)/ghost index --workspace $(WORKSPACE)
	$(BIN)/ghost episodes --workspace $(WORKSPACE)
	$(BIN)/ghost split create hi-train --workspace $(WORKSPACE) --where "status = 'ok' AND success" --val-frac 0.5 --seed 0
	$(BIN)/ghost split create lo-train --workspace $(WORKSPACE) --where "kind = 'teleop' AND success" --val-frac 0.5 --seed 0
	$(BIN)/ghost split show hi-train --workspace $(WORKSPACE)
	@f=$$(ls $(WORKSPACE)/episodes/*.mcap | head -n 1); $(BIN)/ghost logs info $$f
	$(BIN)/ghost train hi --split hi-train --workspace $(WORKSPACE) --steps $(DEMO_HI_STEPS) --quiet
	$(BIN)/ghost train lo --split lo-train --workspace $(WORKSPACE) --steps $(DEMO_LO_STEPS) --set batch_size=16 --quiet
	$(BIN)/ghost train dp --split lo-train --workspace $(WORKSPACE) --steps $(DEMO_LO_STEPS) --set batch_size=16 --quiet
	$(BIN)/ghost eval-goals --run $$(basename $$(ls -d $(WORKSPACE)/runs/hi-* | tail -n 1)) --split hi-train --part val --workspace $(WORKSPACE) --quiet
	$(BIN)/ghost eval-goals --mean-baseline hi-train --split hi-train --part val --workspace $(WORKSPACE) --quiet
	$(BIN)/ghost eval --method expert --task plate-on-table --task mug-on-table --trials $(DEMO_EPISODES) --seed 0 -w $(WORKSPACE)
	hi=$$(basename $$(ls -d $(WORKSPACE)/runs/hi-* | tail -n 1)); lo=$$(basename $$(ls -d $(WORKSPACE)/runs/lo-* | tail -n 1)); \
	dp=$$(basename $$(ls -d $(WORKSPACE)/runs/dp-* | tail -n 1)); \
	$(BIN)/ghost eval --method ghost --hi $$hi --lo $$lo --task mug-on-table --trials $(DEMO_EPISODES) --seed 0 -w $(WORKSPACE) --max-steps 60 && \
	$(BIN)/ghost eval --method oracle --lo $$lo --task mug-on-table --trials $(DEMO_EPISODES) --seed 0 -w $(WORKSPACE) --max-steps 60 && \
	$(BIN)/ghost eval --method dp --run $$dp --task mug-on-table --trials $(DEMO_EPISODES) --seed 0 -w $(WORKSPACE) --max-steps 60
	@# a learned policy that works: the shipped π_lo (training/checkpoints/lo-sim60, 60 demos per task)
	@# following the simulator's true sub-goals, beside the smoke-sized runs above
	$(BIN)/ghost eval --method oracle --lo training/checkpoints/lo-sim60 --label oracle-shipped \
	  --task plate-on-table --task mug-on-table --trials $(DEMO_SHIPPED_TRIALS) --seed 0 -w $(WORKSPACE)
	@# and GHOST itself: the shipped π_hi (training/checkpoints/hi-sim60h) predicting the sub-goals
	$(BIN)/ghost eval --method ghost --hi training/checkpoints/hi-sim60h --lo training/checkpoints/lo-sim60 \
	  --label ghost-shipped --task plate-on-table --task mug-on-table --trials $(DEMO_SHIPPED_TRIALS) --seed 0 -w $(WORKSPACE)
	$(BIN)/ghost report -w $(WORKSPACE)
	@echo
	@echo "Browse it: $(BIN)/ghost dashboard -w $(WORKSPACE) --port $(DASHBOARD_PORT)   (or: make dashboard)"

# Serve the dashboard on the workspace (localhost only; --host to expose it, see README).
DASHBOARD_PORT ?= 8501
dashboard: venv
	$(BIN)/ghost dashboard -w $(WORKSPACE) --port $(DASHBOARD_PORT)

# The paper's pick-and-place protocol (record, split, train DP / GHOST robot-only / GHOST with
# human demos / MimicPlay, evaluate with the oracle, report), resumable stage by stage.
# `make experiment EXPERIMENT_FLAGS=--quick` runs the small version sized for a 2-core machine.
EXPERIMENT_FLAGS ?=
experiment: venv
	nice -n 10 $(BIN)/python -m training.eval.experiment $(EXPERIMENT_FLAGS)

# Every stage against its reference in one run; writes docs/performance.md and .json (~10 min on
# 2 cores). `make bench BENCH_FLAGS=--quick` is the smoke run at tiny sizes (under 2 minutes; it prints
# its table and leaves docs/ alone).
BENCH_FLAGS ?=
bench: venv
	nice -n 10 $(BIN)/python -m bench $(BENCH_FLAGS)

# Test files run in TEST_WORKERS processes (pytest-xdist; a file's tests stay together, so its
# fixtures are built once); TEST_WORKERS=0 runs them in this process.
TEST_WORKERS ?= 2
test: venv
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

lint: venv
	$(BIN)/ruff check .

clean:
	rm -rf $(WORKSPACE) .pytest_cache
