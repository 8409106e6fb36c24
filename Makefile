# Two commands on a fresh machine with only Python 3.11+:
#   make demo   set up .venv and run the demo on the embedded default (no download)
#   make test   set up .venv and run the test suite
#   make lint   ruff and mypy
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench setup clean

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

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
