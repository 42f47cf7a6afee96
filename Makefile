# PMS servo toolkit: `make demo` runs the lab on the simulated motor, `make test` runs every test.
# Both set up first; `make setup` only sets up (idempotent).
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-requirements
COLCON := $(VENV)/bin/colcon --log-base build/log
# DDS traffic stays on this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export MPLBACKEND := Agg

.PHONY: setup demo test test-fast lint clean node-deps

setup: $(STAMP)
	$(COLCON) build --base-paths src --build-base build/colcon --install-base $(VENV) \
	    --merge-install --event-handlers console_cohesion- summary-

$(STAMP): requirements.txt constraints.txt
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet -r requirements.txt -c constraints.txt
	touch $@

demo: setup
	$(VENV)/lib/pms_ident/lab --output lab_report

test: setup
	$(VENV)/bin/python -m pytest

# The core and node tiers: every test that starts no process (see conftest.py).
test-fast: setup
	$(VENV)/bin/python -m pytest -m 'not system'

# The Foxglove client library test/test_live.py drives (pinned in test/js/package-lock.json).
node-deps:
	cd test/js && npm ci --no-audit --no-fund

lint: setup
	$(VENV)/bin/python -m flake8 src test benchmarks

clean:
	rm -rf build lab_report
