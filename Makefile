# The two commands: `make demo` and `make test`. Everything lives in .venv, made from scratch.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(CURDIR)/$(VENV)/bin
STAMP := $(VENV)/.installed
# DDS stays on loopback; each run takes its own domain (tests allocate a locked one per test).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 90 + 10 )))
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)
export PYTHONDONTWRITEBYTECODE := 1
SOURCES := $(shell find softarm_ros config msg_defs launch -type f -not -path '*/__pycache__/*' -not -name '*.so' 2>/dev/null) \
           setup.py setup.cfg package.xml

.PHONY: install test demo bench lint long clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip setuptools wheel

# Non-editable install on purpose: an editable one installs no data_files (ament index, lib/softarm_ros).
$(STAMP): $(BIN)/python $(SOURCES)
	flock $(VENV)/.lock $(BIN)/pip install -q ".[ros,test]"
	flock $(VENV)/.lock $(BIN)/pip install -q --no-deps --force-reinstall --no-build-isolation .
	touch $@

install: $(STAMP)

# ruff's settings: ruff.toml; mypy's: setup.cfg [mypy]
lint: install
	$(BIN)/ruff check softarm_ros test launch
	$(BIN)/ruff format --check softarm_ros test launch
	$(BIN)/mypy softarm_ros

test: install lint
	cd test && $(BIN)/python -m pytest -q -rs -p no:cacheprovider

long: install
	$(BIN)/pip install -q "colcon-common-extensions>=0.3"  # test_colcon.py builds the package with colcon
	cd test && $(BIN)/python -m pytest -q -p no:cacheprovider -m long --run-long

bench: install
	$(BIN)/softarm bench --json

demo: install
	$(BIN)/softarm demo

clean:
	rm -rf $(VENV) build *.egg-info .mypy_cache
