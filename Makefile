# dsip-ros: two commands, `make run` and `make test`. Both set up what is missing first.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
INSTALLED := $(VENV)/.dsip-installed
MSGS_STAMP := build/msgs/stamp
KERNELS := planner_node/numba_cache.py planner_node/intake/paths.py planner_node/coordination/conflict_kernels.py \
	planner_node/safety/follow_kernels.py planner_node/safety/walk_kernel.py planner_node/safety/validity.py
KERNELS_STAMP := $(VENV)/.dsip-kernels-compiled

.PHONY: run test setup msgs lint clean-build

run: setup
	$(VENV)/bin/dsip run --record

test: setup
	$(PY) -m pytest

setup: $(INSTALLED) msgs $(KERNELS_STAMP)

$(PY):
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "dsip-ros needs Python 3.11 ($(PYTHON) not found): install it (e.g. apt-get install python3.11 python3.11-venv, or pyenv install 3.11) or pass PYTHON=/path/to/python3.11"; exit 1; }
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { echo "$(PYTHON) is not Python 3.11: the ROS 2 Jazzy wheels are cp311 only. Pass PYTHON=/path/to/python3.11"; exit 1; }
	$(PYTHON) -m venv $(VENV)

$(INSTALLED): pyproject.toml | $(PY)
	@for t in cmake make cc c++; do command -v $$t >/dev/null 2>&1 || { echo "missing system tool '$$t': install cmake, make and a C/C++ compiler (e.g. apt-get install cmake build-essential)"; exit 1; }; done
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $@

# the planner's compiled kernels (numba, cached next to their modules), compiled once here: cold,
# they take about half a minute, which a node's first start or a test would otherwise pay
$(KERNELS_STAMP): $(INSTALLED) $(KERNELS)
	$(PY) -c 'from planner_node.safety import validity, walk_kernel; walk_kernel.warm_up(); validity.warm_up()'
	touch $@

msgs: $(INSTALLED)
	@$(PY) -m dsip_ros.build_msgs

lint: setup
	$(VENV)/bin/ruff check .

clean-build:
	rm -rf build
