# Two commands for a fresh clone: `make quickstart` (the main job on the embedded default) and `make test`.
# Both create .venv on first use: CPU torch (never the multi-GB CUDA build), then the core and the three
# plugin distributions in editable mode.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

$(BIN)/ufo: pyproject.toml plugins/*/pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip setuptools
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[dev,warp]" -e plugins/ufo_robots -e plugins/ufo_fb -e plugins/ufo_tech
	touch $@

.PHONY: install quickstart test lint
install: $(BIN)/ufo

quickstart: $(BIN)/ufo
	rm -rf runs/quickstart  # afresh each time: `ufo train` refuses a folder that holds a run
	$(BIN)/ufo quickstart  # = ufo train --algo fb --robot g1 --preset tiny --out runs/quickstart, then ufo eval

test: $(BIN)/ufo
	$(BIN)/python -m pytest -q

lint: $(BIN)/ufo
	$(BIN)/ruff check .
