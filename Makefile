# Quick start: `make demo` (set up, run the main job) and `make test` (set up, run all tests).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test lint bench clean system

$(BIN)/.installed: pyproject.toml src/cotransport/numerics/_kernels.c
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@

demo: $(BIN)/.installed
	$(BIN)/cotransport demo --out results/demo

system:
	scripts/setup-system

# Foxglove's own MCAP reader and ajv, which the recording and contract tests run under node
tests/node/node_modules/.installed: tests/node/package.json tests/node/package-lock.json
	cd tests/node && npm ci --no-audit --no-fund
	touch $@

test: system $(BIN)/.installed tests/node/node_modules/.installed
	$(BIN)/python -m pytest

lint: $(BIN)/.installed
	$(BIN)/ruff check . && $(BIN)/ruff format --check . && $(BIN)/mypy

bench: $(BIN)/.installed
	$(BIN)/cotransport bench --json results/bench.json

clean:
	rm -rf $(VENV) build results src/*.egg-info src/cotransport/numerics/*.so
