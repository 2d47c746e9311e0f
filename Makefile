# Everything a fresh machine needs: `make test` and `make demo` create .venv and install.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint typecheck browser demo live bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first and pinned: 2.13.0 is a local CPU wheel here; any other version downloads gigabytes.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks experiments
	$(BIN)/ruff format --check src tests benchmarks experiments

typecheck: $(STAMP)
	$(BIN)/mypy src

# The dashboard's browser tests drive Debian's chromium through its chromedriver (browser
# downloads are blocked). Installed here when missing and root (CI); otherwise a hint, and
# the browser tests skip with the reason (under CI=true they fail instead).
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ]; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver; \
	else echo "browser tests need chromium and chromedriver: sudo apt-get install chromium chromium-driver" >&2; fi

# Two workers, one test file each (module fixtures are built once): much of the suite waits on
# sockets, browsers and served clocks, so two processes use the two cores.
PYTEST_WORKERS ?= 2

test: lint typecheck browser
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) --dist loadfile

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
