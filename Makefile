# Tandem: every target builds and reuses .venv/ in the repo root, installed from uv.lock and nothing else.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
UV     := $(VENV)/bin/uv
STAMP  := $(VENV)/.tandem-installed
# numba caches the compiled mechanics next to their sources; compile them once here, not in every test worker.
KERNELS := $(VENV)/.tandem-kernels
DEMO_SPEED ?= 20
# pytest-xdist workers for the test targets (the machines have 2 cores); PYTEST_WORKERS=0 runs in one process.
# loadgroup keeps each xdist_group on one worker: the tests of the one recorded run share it (tests/conftest.py).
PYTEST_WORKERS ?= 2
XDIST  := -n $(PYTEST_WORKERS) --dist loadgroup
# uv never fetches an interpreter (pyproject.toml says so too); the venv's own Python is the one it installs into.
export UV_PYTHON_DOWNLOADS := never
export UV_PYTHON := $(abspath $(PY))

.PHONY: setup lock demo test test-fast lint typecheck bench soak wheel wheel-check clean

setup: $(STAMP) $(KERNELS)

# Install exactly uv.lock: the venv, then uv at its locked version and hashes, then `uv sync --frozen` (every
# package at its locked version and hash, the project editable, anything else removed). Re-runs only when the
# lock or the project definition changes; code edits need nothing.
$(STAMP): pyproject.toml uv.lock
	@$(PYTHON) -c 'import sys; v = sys.version_info[:2]; sys.exit(0 if (3, 11) <= v < (3, 14) else "tandem needs Python 3.11 to 3.13 (the lock serves these), found " + sys.version.split()[0])'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) tools/lock.py bootstrap > $(VENV)/uv-requirement.txt
	@test -x $(UV) && $(UV) --version | grep -qF "$$(cut -d' ' -f1 $(VENV)/uv-requirement.txt | cut -d= -f3)" || \
	    $(PY) -m pip install --quiet --disable-pip-version-check --no-deps --require-hashes -r $(VENV)/uv-requirement.txt
	$(UV) sync --frozen --quiet --compile-bytecode
	@touch $(STAMP)

# Re-resolve every package to its newest release (on purpose, never by accident); then `make test` and commit
# pyproject.toml and uv.lock together.
lock:
	@test -x $(UV) || $(MAKE) --no-print-directory $(STAMP)
	$(UV) lock --upgrade
	@echo "uv.lock re-resolved: run make test, then commit uv.lock (and pyproject.toml) together"

$(KERNELS): $(STAMP) $(wildcard sim_backend/mechanics/compiled_*.py) planner/phi_check.py
	$(PY) -m tandem.compute.warm_cache
	@touch $(KERNELS)

# The main job: the L-shape assembly task end to end through the runtime (Zenoh, daemons, ptys) in the sim backend.
demo: setup
	$(VENV)/bin/tandem run assembly --speed $(DEMO_SPEED)

# The whole gate: lint (with the import contracts), mypy --strict, then every test.
test: setup lint typecheck
	$(PY) -m pytest -q $(XDIST)

# The edit loop: the unit tests (and whatever tests/oracle holds) but those marked slow, which `make test` runs.
test-fast: setup
	$(PY) -m pytest -q $(XDIST) -m "not slow" tests/unit tests/oracle

# Lint includes the install: pyproject.toml must match uv.lock (uv lock --check) and the venv must be the lock.
lint: setup
	$(UV) lock --check --quiet
	$(PY) tools/lock.py check-venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports --no-cache --no-logo

typecheck: setup
	$(VENV)/bin/mypy

bench: setup
	$(PY) bench/run_all.py

# A long simulated task at high speed (also part of `make bench`): memory flat, no missed period, log complete.
soak: setup
	$(PY) bench/soak.py

# The wheel (dist/), built with the venv's locked setuptools; wheel-check installs it into a fresh venv and runs
# Tandem from outside the repository with site-packages read-only (docs/install.md).
wheel: setup
	$(PY) -m build --wheel --no-isolation --outdir dist .
	@rm -rf build

wheel-check: setup
	$(PY) tools/wheel_check.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
	find . -path ./.git -prune -o -name '*.nb[ic]' -print -delete
