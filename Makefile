# Quick start: `make demo` (main job on packaged data) and `make test` (whole suite).
# Each target sets up the local virtual environment it needs: `.venv`, installed from the lock file
# requirements/dev.lock (exact versions with hashes, the `.[dev]` extra: the package with every extra,
# the test, lint and docs tools), so that every machine runs the same versions.  pyproject.toml keeps
# the ranges for users who install the package; `make test-latest` and `make test-minimum` run the suite
# at the newest versions those ranges allow and at their lower bounds.  `make lock` updates the locks.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK := requirements/dev.lock
MIN_LOCK := requirements/minimum.lock
LATEST := .venv-latest
MINIMUM := .venv-minimum

.PHONY: demo test test-latest test-minimum lock lint docs venv bench clean

$(STAMP): pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q --require-hashes -r $(LOCK)
	$(BIN)/python -m pip install -q --no-deps -e .
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/triaxds reproduce --out demo_output

test: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# the suite on the newest releases that pyproject.toml's ranges allow (resolved today, not locked)
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install -q --upgrade pip
	$(LATEST)/bin/python -m pip install -q --upgrade --upgrade-strategy eager -e ".[test]"
	$(LATEST)/bin/python -m ipykernel install --sys-prefix --name python3 >/dev/null
	$(LATEST)/bin/python -m pip freeze --exclude-editable > $(LATEST)/versions.txt
	$(LATEST)/bin/python -m pytest $(PYTEST_ARGS)

# the suite at the lower bounds of pyproject.toml's ranges (every direct dependency at its minimum,
# requirements/minimum.lock, for Python 3.11)
test-minimum:
	rm -rf $(MINIMUM)
	$(PYTHON) -m venv $(MINIMUM)
	$(MINIMUM)/bin/python -m pip install -q --upgrade pip
	$(MINIMUM)/bin/python -m pip install -q --require-hashes -r $(MIN_LOCK)
	$(MINIMUM)/bin/python -m pip install -q --no-deps -e .
	$(MINIMUM)/bin/python -m ipykernel install --sys-prefix --name python3 >/dev/null
	$(MINIMUM)/bin/python -m pytest $(PYTEST_ARGS)

# regenerate both lock files from pyproject.toml (uv, from the locked environment)
lock: $(STAMP)
	$(BIN)/uv pip compile -q pyproject.toml --extra dev --universal --python-version 3.11 --generate-hashes --upgrade -o $(LOCK)
	$(BIN)/uv pip compile -q pyproject.toml --extra test --resolution lowest-direct --python-version 3.11 --generate-hashes --upgrade -c requirements/minimum-constraints.txt -o $(MIN_LOCK)

# ruff (lint and `ruff format --check`), mypy on the whole package, and the structure limits: no
# function above cyclomatic complexity 20 (radon) or 80 body lines, no import circle
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -p no:cacheprovider tests/test_structure.py

# API reference and the science, schema and DEM pages; warnings are errors
docs: $(STAMP)
	$(BIN)/python -m sphinx -W --keep-going -q -b html docs docs/_build/html

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b; done

clean:
	rm -rf $(VENV) $(LATEST) $(MINIMUM) demo_output .pytest_cache docs/_build
