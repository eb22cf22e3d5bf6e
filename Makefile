# The two set-up commands of README: `make demo` and `make test`. Both idempotent, both from a fresh clone.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.owmm-installed
PYTEST_ARGS ?=

.PHONY: install demo test test-host test-vcan browser-deps lint format bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# Reinstall only when the project's dependencies change; constraints.txt pins the versions the
# harness's figures were measured with.
$(STAMP): pyproject.toml constraints.txt | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e '.[test]'
	touch $@

install: $(STAMP)

# Grasp targets from the camera pipeline (harness/experiments/perception.toml), not the simulator's geometry.
demo: $(STAMP)
	$(VENV)/bin/owmm --config harness/experiments/perception.toml demo

test: $(STAMP)
	$(MAKE) --no-print-directory lint
	$(MAKE) --no-print-directory test-host
	$(MAKE) --no-print-directory test-vcan

# Every tier that runs on this kernel (unit, sim, e2e, slow, browser).
test-host: $(STAMP) browser-deps
	$(PY) -m pytest -m "not vcan" $(PYTEST_ARGS)

# The vcan tier: on the host's vcan0 when the kernel has CAN, otherwise in a guest kernel (QEMU, else
# User-Mode Linux); once as it is, then VCAN_HOG_PASSES more times with every guest CPU kept busy
# (`make test-vcan VCAN_HOG_PASSES=3`). 2 in `make test` (CI), the stress job issue 24 asked for: the
# tier passed plain and then 10 hog passes in a row (docs/experiments.md); 0 skips the stress.
VCAN_HOG_PASSES ?= 2
test-vcan: $(STAMP)
	OWMM_VCAN_HOG_PASSES=$(VCAN_HOG_PASSES) $(PY) tests/vcan/run.py $(PYTEST_ARGS)

# The browser tier's chromium (Debian's package): installed when missing; the tier fails without it.
browser-deps:
	@command -v chromium >/dev/null || { [ "$$(id -u)" = 0 ] && apt-get install -y --no-install-recommends chromium \
	  || { apt-get update && apt-get install -y --no-install-recommends chromium; }; } \
	  || { echo "the browser tier needs chromium: apt-get install chromium (as root)" >&2; exit 1; }

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

# Figures only; never part of pass/fail.
bench: $(STAMP)
	$(PY) -m benchmarks

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
