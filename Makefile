# Two commands do everything on a fresh machine with only Python 3.10+:
#   make study   set up .venv, then run the whole study (profile quick) on the synthetic data
#   make test    set up .venv, then run the test suite (make test-fast: the unit tests only, for the inner loop)
VENV ?= .venv
PYTHON ?= python3
PROFILE ?= quick
JOBS ?=
DATA ?=
OUTPUT ?= outputs
PY := $(VENV)/bin/python
# When this make began: `make study` ends by saying how long it took, the venv's setup included.
MAKE_STARTED := $(shell date +%s)

.PHONY: setup study test test-fast lint browser bench clean-outputs notebooks explore faults

# GPU=1: environment-gpu.txt (tensorflow[and-cuda] instead of tensorflow_cpu) for GPU nodes; see docs/cluster.md.
GPU ?=
REQUIREMENTS := $(if $(GPU),environment-gpu.txt,environment.txt)

$(VENV)/.installed: $(REQUIREMENTS) pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(if $(GPU),$(PY) -m pip uninstall --quiet -y tensorflow_cpu 2>/dev/null || true)
	$(PY) -m pip install --quiet -r $(REQUIREMENTS)
	$(PY) -m pip install --quiet --no-deps -e .
	$(PY) -m ipykernel install --sys-prefix --name gaitlib --display-name "Python (gaitlib)"
	touch $@

# gaitlib byte-compiled (only what changed): with PYTHONDONTWRITEBYTECODE set, as on this project's machines, every
# kernel and job would otherwise compile the modules it imports again (about 0.3 s each).
# rfc3987-syntax (jupyter-events asks for jsonschema's format-nongpl extra) builds a Lark grammar whenever jsonschema
# is imported: 2.1 s of the 2.9 s that `import papermill` took here, in every job's papermill process. Nothing of the
# study validates an IRI format, so it is removed (jsonschema then leaves that format unchecked; pip check is clean).
setup: $(VENV)/.installed
	@env -u PYTHONDONTWRITEBYTECODE $(PY) -m compileall -q gaitlib
	@if $(PY) -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('rfc3987_syntax') is None)"; then \
		$(PY) -m pip uninstall --quiet -y rfc3987-syntax; fi

# JOBS empty: one papermill job per core. The numbers do not depend on it (fixed threads per training).
# On the synthetic data in outputs/, the measured summary is copied to docs/ (its timing section refreshed from
# outputs/batch.json, which the batch writes after its report job) and, for the quick profile, into the README.
study: setup
	$(PY) -m gaitlib.batch --profile $(PROFILE) $(if $(JOBS),--jobs $(JOBS)) --output-dir $(OUTPUT) --data-path "$(DATA)"
	@if [ -z "$(DATA)" ] && [ "$(OUTPUT)" = "outputs" ] && [ -f outputs/tables/results.md ]; then \
		mkdir -p docs && cp outputs/tables/results.md docs/results_$(PROFILE).md && \
		$(PY) -m gaitlib.report --results docs/results_$(PROFILE).md --batch-record outputs/batch.json \
			$(if $(filter quick,$(PROFILE)),--readme README.md); fi
	@echo "make study: $$(awk "BEGIN {printf \"%.1f\", ($$(date +%s) - $(MAKE_STARTED)) / 60}") min, the venv included;" \
		"the report: $(abspath $(OUTPUT))/reports/index.html; the explorer: make explore$(if $(filter outputs,$(OUTPUT)),, OUTPUT=$(OUTPUT))" \
		"(http://127.0.0.1:$(EXPLORE_PORT)/)"

# The explorer (notebooks/07_explore) as an app: Voila on localhost, on the study in $(OUTPUT); Ctrl-C stops it.
EXPLORE_PORT ?= 8866
# JupyterLab's editor extensions in the venv (jupytext, notebook) fail to load in Voila's page: this config turns them off
EXPLORE_CONFIG := notebooks/explore-config
explore: setup
	@echo "explorer of $(abspath $(OUTPUT)): http://127.0.0.1:$(EXPLORE_PORT)/ (Ctrl-C stops it)"
	GAITLIB_EXPLORE_OUTPUT="$(abspath $(OUTPUT))" JUPYTER_CONFIG_PATH="$(abspath $(EXPLORE_CONFIG))" \
		$(VENV)/bin/voila notebooks/07_explore.ipynb --no-browser \
		--port=$(EXPLORE_PORT) --Voila.ip=127.0.0.1 --show_tracebacks=True

# One worker more than the logical CPUs (pytest-xdist; TEST_JOBS=1: one process): part of each worker's time is
# spent waiting on its children (kernels starting, a batch's one-job stretches); tests sharing a batch share a worker.
TEST_JOBS ?= $(shell echo $$(( $$(getconf _NPROCESSORS_ONLN 2>/dev/null || echo 1) + 1 )))
test: setup
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist loadgroup --ignore=tests/faults

# The inner loop: the unit tests without papermill, batches, servers or training (tests/conftest.py: SLOW_*).
test-fast: setup
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist loadgroup -m "not slow" --ignore=tests/faults

# The fault-injection suite (docs/reliability.md): real batches on the smoke profile, one fault each, FAULT_JOBS
# faults at a time (pytest-xdist; 1: one process); it prints the table of what the batch survived and writes it there.
FAULT_JOBS ?= 2
faults: setup
	$(PY) -m pytest -q -p no:cacheprovider -n $(FAULT_JOBS) --dist load tests/faults --reliability-doc docs/reliability.md

lint: setup
	$(VENV)/bin/ruff check gaitlib tests

# Debian's chromium and chromium-driver for tests/test_browser.py (skipped without them, except in CI).
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then echo "chromium: $$(command -v chromium)"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		export DEBIAN_FRONTEND=noninteractive; apt-get install -y -q chromium chromium-driver || (apt-get update -q && apt-get install -y -q chromium chromium-driver); \
	else echo "install chromium and chromium-driver (Debian) for the browser test"; fi

bench: setup
	$(PY) -m gaitlib.bench --output-dir $(OUTPUT)

clean-outputs:
	find $(OUTPUT) -mindepth 1 ! -name .gitkeep -exec rm -rf {} +

# notebooks/*.py (py:percent) are the source; this rewrites each paired .ipynb from its .py
# (keeping cell ids), without outputs, and with only the kernelspec and language_info.name metadata.
notebooks: setup
	$(VENV)/bin/jupytext --update --to ipynb notebooks/*.py
	$(VENV)/bin/jupyter nbconvert --log-level=WARN --inplace --clear-output \
		--ClearMetadataPreprocessor.enabled=True \
		--ClearMetadataPreprocessor.preserve_nb_metadata_mask="{'kernelspec', ('language_info', 'name')}" \
		--ClearMetadataPreprocessor.preserve_cell_metadata_mask="{'tags'}" notebooks/*.ipynb
