# radar_lidar_loc developer entry points. `make demo` and `make test` do all set-up themselves.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp

# DDS stays on this machine, on a domain of this run's own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell python3 -c 'import os; print(os.getpid() % 90 + 5)')
export RLL_TORCH_THREADS ?= 2
# Radar scans are 1.5 MB messages: shared memory large enough for them (see the file).
export FASTRTPS_DEFAULT_PROFILES_FILE ?= $(CURDIR)/config/fastdds_large_messages.xml

.PHONY: setup test test-heavy test-all lint bench endurance soak demo clean

setup: $(STAMP)

$(STAMP): requirements-dev.txt setup.py pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

# The fast tier: unit tests and the essential multi-process tests (8 min 10 s from a fresh clone
# on the quiet 2-core machine, 2026-12-18; the slow tier 8 min 57 s).
test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest -q --durations=15 test -m "not heavy and not live_load"

# The slow tier: training runs, the demo, long evaluations, endurance on a small town (CI runs it
# after `make test`).
test-heavy: setup
	$(PY) -m pytest -q --durations=15 test -m "heavy"

# Everything: both tiers, then the live fault runs whose timing depends on the machine's load
# (kidnap recovery within 40 scans, two CPU hogs beside the nodes), then the 30 minute soak.
test-all: test test-heavy
	$(PY) -m pytest -q test -m live_load
	$(MAKE) soak

soak: setup
	$(PY) -m radar_lidar_loc.evaluation.live_faults --minutes 30 --check --out runs/soak

lint: setup
	$(PY) -m ruff check .
	$(PY) -m mypy

# The previous implementation the speed figures are compared with in the same run (scripts/bench.py
# --baseline): the last commit before the speed work of issue 18.
BENCH_BASELINE ?= 14af29a

bench: setup
	$(PY) scripts/bench.py --json runs/bench.json --baseline $(BENCH_BASELINE) --table runs/bench.md

# Not part of `make test`: >= 100 km of simulated driving, hours on 2 cores (README, "Endurance").
# Maps are built once per world into ~/.cache/radar_lidar_loc/endurance and reused.
endurance: setup
	$(PY) scripts/endurance.py --km 100 --jobs 2 --out runs/endurance.json

demo: setup
	$(VENV)/bin/rll demo --out runs/demo

clean:
	rm -rf build install log runs .pytest_cache .ruff_cache .mypy_cache
