# Everything a fresh machine needs: `make test` and `make demo` create .venv and install.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint typecheck demo live bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first and pinned: 2.13.0 is a local CPU wheel here; any other version downloads gigabytes.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy src

test: lint typecheck
	$(BIN)/python -m pytest

demo: $(STAMP)
	$(BIN)/wetwell demo --out demo-out

# The demo's agent operating two served test days through the OPC UA loop (docs/service.md).
live: $(STAMP)
	$(BIN)/wetwell control live --demo demo-out --days 2

$(VENV)/.bench-installed: $(STAMP)
	$(BIN)/python -m pip install -q -e ".[dev,bench]"
	touch $@

# The forecasting peer (skforecast) pins pandas<3: it gets a venv of its own.
.venv-peer/.installed: benchmarks/peer-requirements.txt
	test -x .venv-peer/bin/python || $(PYTHON) -m venv .venv-peer
	.venv-peer/bin/python -m pip install -q -r benchmarks/peer-requirements.txt
	touch $@

bench: $(VENV)/.bench-installed .venv-peer/.installed
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) .venv-peer demo-out .pytest_cache .mypy_cache .ruff_cache
