# Quick start: `make demo` (main job on packaged data) and `make test` (whole suite).
# Each target sets up the local virtual environment it needs (`.[dev]`: the package with every extra,
# the test, lint and docs tools).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint docs venv bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/triaxds reproduce --out demo_output

test: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# ruff (lint; `ruff format --check` joins once the tree is formatted) and mypy on the public modules
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# API reference and the science, schema and DEM pages; warnings are errors
docs: $(STAMP)
	$(BIN)/python -m sphinx -W --keep-going -q -b html docs docs/_build/html

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b; done

clean:
	rm -rf $(VENV) demo_output .pytest_cache docs/_build
