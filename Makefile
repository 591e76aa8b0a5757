# Two entry points: `make demo` (the main job) and `make test`. Each builds .venv when missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
WORKSPACE ?= ghost_workspace
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test lint venv clean

$(BIN)/ghost: pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(BIN)/ghost

venv: $(BIN)/ghost

# The whole pipeline on a fresh workspace, one `ghost` command a step.
demo: venv
	rm -rf $(WORKSPACE)
	$(BIN)/ghost logs synth --workspace $(WORKSPACE) --episodes 3 --seed 0
	$(BIN)/ghost logs check $(WORKSPACE)/episodes/*.mcap
	$(BIN)/ghost logs info $(WORKSPACE)/episodes/synthetic-00000.mcap

test: venv
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: venv
	$(BIN)/ruff check .

clean:
	rm -rf $(WORKSPACE) .pytest_cache
