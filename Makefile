# Quick start: `make demo` (set up, run the main job) and `make test` (set up, run all tests).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test test-versions versions-setup images mypy-cache lint bench clean system

# Everything: every role's extra and the development tools.
$(BIN)/.installed: pyproject.toml src/cotransport/numerics/_kernels.c
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[all,dev]'
	touch $@

demo: $(BIN)/.installed
	$(BIN)/cotransport demo --out results/demo

system:
	scripts/setup-system

# Foxglove's own MCAP reader and ajv, which the recording and contract tests run under node
tests/node/node_modules/.installed: tests/node/package.json tests/node/package-lock.json
	cd tests/node && npm ci --no-audit --no-fund
	touch $@

# Everything the tests need is fetched and built at once (the installs wait on the network
# and the disk more than on the cores): this venv, node's packages, the other Pythons' venvs,
# the images of tests/deploy and mypy's cache (tests/test_style.py's check is then
# incremental).
test: system
	$(MAKE) -j4 $(BIN)/.installed tests/node/node_modules/.installed versions-setup images \
		mypy-cache
	$(BIN)/python -m pytest
	$(MAKE) test-versions

versions-setup:
	for v in $(OTHER_PYTHONS); do scripts/test-python $$v --setup || exit 1; done

images:
	scripts/build-images

# Its findings are the style test's to report.
mypy-cache: $(BIN)/.installed
	-$(BIN)/mypy >/dev/null

# The other supported Pythons, at once, each in a venv of its own (.venv-3.12, .venv-3.13)
# without torch: the tests that need neither torch nor rospy, the wheel's, a short stack
# (scripts/test-python). A missing interpreter fails the target.
OTHER_PYTHONS ?= 3.12 3.13
test-versions:
	scripts/test-versions $(OTHER_PYTHONS)

lint: $(BIN)/.installed
	$(BIN)/ruff check . && $(BIN)/ruff format --check . && $(BIN)/mypy

bench: $(BIN)/.installed
	$(BIN)/cotransport bench --json results/bench.json

clean:
	rm -rf $(VENV) $(VENV)-3.* build results src/*.egg-info src/cotransport/numerics/*.so
