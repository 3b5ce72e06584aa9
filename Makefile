# Tandem: every target builds and reuses .venv/ in the repo root.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.tandem-installed
# numba caches the compiled mechanics next to their sources; compile them once here, not in every test worker.
KERNELS := $(VENV)/.tandem-kernels
DEMO_SPEED ?= 20
# pytest-xdist workers for the test targets (the machines have 2 cores); PYTEST_WORKERS=0 runs in one process.
# loadgroup keeps each xdist_group on one worker: the tests of the one recorded run share it (tests/conftest.py).
PYTEST_WORKERS ?= 2
XDIST  := -n $(PYTEST_WORKERS) --dist loadgroup

.PHONY: setup demo test test-fast lint typecheck bench soak clean

setup: $(STAMP) $(KERNELS)

# Re-install only when the project definition changes; the install is editable, so code edits need nothing.
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "tandem needs Python >= 3.11, found " + sys.version.split()[0])'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]'
	@touch $(STAMP)

$(KERNELS): $(STAMP) $(wildcard sim_backend/mechanics/compiled_*.py) planner/phi_check.py
	$(PY) -m tandem.warm_cache
	@touch $(KERNELS)

# The main job: the L-shape assembly task end to end through the runtime (Zenoh, daemons, ptys) in the sim backend.
demo: setup
	$(VENV)/bin/tandem run scenarios/assembly.toml --speed $(DEMO_SPEED)

# The whole gate: lint (with the import contracts), mypy --strict, then every test.
test: setup lint typecheck
	$(PY) -m pytest -q $(XDIST)

# The edit loop: the unit tests (and whatever tests/oracle holds) but those marked slow, which `make test` runs.
test-fast: setup
	$(PY) -m pytest -q $(XDIST) -m "not slow" tests/unit tests/oracle

lint: setup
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

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
	find . -path ./.git -prune -o -name '*.nb[ic]' -print -delete
