# Two commands on a fresh machine with only Python 3.11+:
#   make demo   set up .venv and run the demo on the embedded default (no download)
#   make test   set up .venv and run the test suite
#   make lint   ruff and mypy
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench setup clean ros1

setup: $(STAMP)

# Reinstall when the dependencies change; requirements.lock pins what CI tested.
$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -c 'import sys; sys.exit("Python >= 3.11 is required, found " + sys.version.split()[0]) if sys.version_info < (3, 11) else None'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c requirements.lock -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/wvn demo

test: $(STAMP)
	$(BIN)/python -m pytest

# ruff (config in pyproject.toml) over the code and tests; mypy (config in pyproject.toml) over the package
lint: $(STAMP)
	$(BIN)/ruff check wvn_plugins wvn_builtins tests benchmarks
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

# ROS 1 from Debian's repositories, for `wvn ros1` and tests/runtime/test_ros1.py (docs/ros.md); needs root (or sudo)
ROS1_PACKAGES := ros-core python3-rospy python3-sensor-msgs python3-nav-msgs python3-geometry-msgs python3-tf2-msgs \
                 python3-std-srvs
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
ros1:
	$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get update -o Acquire::Retries=3
	$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends -o Acquire::Retries=3 \
		$(ROS1_PACKAGES)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
