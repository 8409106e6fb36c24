# Two commands on a fresh machine with only Python 3.11+:
#   make demo   set up .venv and run the demo on the embedded default (no download)
#   make test   set up .venv and run the test suite
#   make lint   ruff and mypy
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench setup clean ros1 chromium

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

# ROS 1 from Debian's repositories, for `wvn ros1` and tests/runtime/test_ros1.py (docs/ros.md). Idempotent: when
# roscore and the Python modules are already there it installs nothing (and needs no root); else apt-get, as root or
# through sudo. It ends by checking what it installed, and fails saying what is missing and why.
ROS1_PACKAGES := ros-core python3-rospy python3-sensor-msgs python3-nav-msgs python3-geometry-msgs python3-tf2-msgs \
                 python3-std-srvs
ROS1_CHECK := command -v roscore >/dev/null && /usr/bin/python3 -c 'import rospy, rosgraph, sensor_msgs.msg, \
	nav_msgs.msg, geometry_msgs.msg, tf2_msgs.msg, std_srvs.srv' 2>/dev/null
ros1:
	@if $(ROS1_CHECK); then echo "make ros1: ROS 1 is installed (roscore: $$(command -v roscore)); nothing to do"; exit 0; fi; \
	command -v apt-get >/dev/null || { echo "make ros1: no apt-get here; install ROS 1 (Noetic, or Debian's ros-core)" \
		"by your system's means: docs/ros.md, Install" >&2; exit 1; }; \
	if [ "$$(id -u)" = 0 ]; then sudo=; elif command -v sudo >/dev/null; then sudo=sudo; else \
		echo "make ros1: apt-get needs root, and there is no sudo; run it as root: apt-get install $(ROS1_PACKAGES)" >&2; \
		exit 1; fi; \
	set -x; \
	$$sudo env DEBIAN_FRONTEND=noninteractive apt-get update -o Acquire::Retries=3 && \
	$$sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends -o Acquire::Retries=3 \
		$(ROS1_PACKAGES) || { set +x; echo "make ros1: apt-get failed (above); Debian 12 (bookworm)" \
		"carries these packages; elsewhere install ROS 1 by other means (docs/ros.md, Install)" >&2; exit 1; }; \
	set +x; \
	$(ROS1_CHECK) || { echo "make ros1: installed, but roscore or rospy's modules are still missing" \
		"(/usr/bin/python3 -c 'import rospy')" >&2; exit 1; }; \
	echo "make ros1: ROS 1 installed (roscore: $$(command -v roscore))"

# Headless Chromium from Debian's repositories, for tests/report/test_html.py (the report opened in a browser, its
# screenshot taken, its console read). Idempotent: when chromium is on PATH it installs nothing (and needs no root);
# else apt-get, as root or through sudo.
CHROMIUM_PACKAGES := chromium fonts-dejavu-core
chromium:
	@if command -v chromium >/dev/null; then echo "make chromium: $$(command -v chromium) is installed; nothing to do"; \
		exit 0; fi; \
	command -v apt-get >/dev/null || { echo "make chromium: no apt-get here; install Chromium by your system's means" \
		"(the report tests skip without it)" >&2; exit 1; }; \
	if [ "$$(id -u)" = 0 ]; then sudo=; elif command -v sudo >/dev/null; then sudo=sudo; else \
		echo "make chromium: apt-get needs root, and there is no sudo; run it as root: apt-get install" \
		"$(CHROMIUM_PACKAGES)" >&2; exit 1; fi; \
	set -x; \
	$$sudo env DEBIAN_FRONTEND=noninteractive apt-get update -o Acquire::Retries=3 && \
	$$sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends -o Acquire::Retries=3 \
		$(CHROMIUM_PACKAGES) || { set +x; echo "make chromium: apt-get failed (above)" >&2; exit 1; }; \
	set +x; \
	command -v chromium >/dev/null || { echo "make chromium: installed, but chromium is still not on PATH" >&2; exit 1; }; \
	echo "make chromium: installed $$(command -v chromium)"

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
