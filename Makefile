# Two commands do everything on a fresh machine with only Python 3.10+:
#   make study   set up .venv, then run the whole study (profile quick) on the synthetic data
#   make test    set up .venv, then run the test suite
VENV ?= .venv
PYTHON ?= python3
PROFILE ?= quick
JOBS ?= 1
DATA ?=
OUTPUT ?= outputs
PY := $(VENV)/bin/python

.PHONY: setup study test bench clean-outputs

$(VENV)/.installed: environment.txt pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r environment.txt
	$(PY) -m pip install --quiet --no-deps -e .
	$(PY) -m ipykernel install --sys-prefix --name gaitlib --display-name "Python (gaitlib)"
	touch $@

setup: $(VENV)/.installed

study: setup
	$(PY) -m gaitlib.batch --profile $(PROFILE) --jobs $(JOBS) --output-dir $(OUTPUT) --data-path "$(DATA)"

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) -m gaitlib.bench --output-dir $(OUTPUT)

clean-outputs:
	find $(OUTPUT) -mindepth 1 ! -name .gitkeep -exec rm -rf {} +
