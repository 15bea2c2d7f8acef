# gluepump: every target sets up .venv first, so a fresh clone needs only `make run` or `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PKGS := src/gluepump_common src/gluepump_plant src/gluepump_observers src/gluepump_controller src/gluepump_bringup
# ament_index_python needs the prefix; the venv is it (the .msg files live in .venv/share).
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

EDITABLES := $(foreach p,$(PKGS),-e $(p))
# pip's and setuptools' output goes to this log, not the terminal; a failing step shows its tail
SETUP_LOG := $(VENV)/setup.log
quietly = @$(1) >>$(SETUP_LOG) 2>&1 || { echo "[make] failed: $(1); the end of $(SETUP_LOG):"; tail -n 40 $(SETUP_LOG); exit 1; }

.PHONY: venv run test test-unit lint results check-docs figures identify bench colcon clean

$(VENV)/.stamp-deps: requirements.txt
	@echo "[make] setting up $(VENV): the Python packages of requirements.txt (a minute or two; log: $(SETUP_LOG))"
	@mkdir -p $(VENV)
	$(call quietly,$(PYTHON) -m venv $(VENV))
	$(call quietly,$(PY) -m pip install --upgrade pip)
	$(call quietly,$(PY) -m pip install -r requirements.txt)
	@touch $@

$(VENV)/.stamp-pkgs: $(VENV)/.stamp-deps $(foreach p,$(PKGS),$(p)/setup.py)
	@echo "[make] installing the gluepump packages into $(VENV) (editable)"
	$(call quietly,$(PY) -m pip install --no-deps $(EDITABLES))
	@touch $@

venv: $(VENV)/.stamp-pkgs

run: venv
	@echo "[make] running the default loop (python -m gluepump_bringup.run: case2-sine, lockstep)"
	@$(PY) -m gluepump_bringup.run

# the unit suite on both cores (ROS-free, no timing); the integration tests that run nothing on
# the wall clock two at a time (each worker its own ROS domain); then the wallclock ones alone
# (realtime runs must not compete with each other: test/conftest.py marks them); slowest listed
test: venv
	$(PY) -m pytest -q -n 2 test/unit
	$(PY) -m pytest -q -n 2 -m "integration and not docs_expensive and not wallclock" --durations=15
	$(PY) -m pytest -q -m "integration and not docs_expensive and wallclock" --durations=25

# the ROS-free suite (test/unit/: no ROS graph, no processes), under a minute
test-unit: venv
	$(PY) -m pytest -q -n 2 test/unit

lint: venv
	$(VENV)/bin/ruff check src test bench

results: venv
	$(PY) -m gluepump_bringup.results --out docs/results.md --readme README.md
	$(PY) -m gluepump_bringup.findings --write docs/paper.md --figure docs/figures/discretization.png
	$(PY) -m gluepump_bringup.compare --scenario gmd-a --out docs/compare-gmd-a
	$(PY) -m gluepump_bringup.rearm --write docs/rearm.md
	$(PY) -m gluepump_bringup.compare --scenario line-shift --out docs/compare-line-shift
	$(PY) -m gluepump_bringup.production --runs docs/compare-line-shift/runs --write docs/production.md
	$(PY) -m pytest -q -m docs_expensive test/test_docs_fresh.py

# the committed numbers of docs/ against their commands, without rewriting anything
check-docs: venv
	$(PY) -m pytest -q -m docs_expensive test/test_docs_fresh.py

figures: venv
	$(PY) -m gluepump_bringup.figures --docs --out docs/figures

identify: venv
	$(PY) -m gluepump_bringup.identify --docs

bench: venv
	$(PY) bench/run.py

colcon: venv
	$(VENV)/bin/colcon build --base-paths src --build-base build --install-base install

clean:
	rm -rf $(VENV) build install log
