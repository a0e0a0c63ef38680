# atmo-deploy: the two set-up commands are `make demo` and `make test`.
# Each creates .venv and installs the project into it when missing.

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Tests, the demo and the benchmarks run in a loopback-only network namespace where one can be
# made (root, as in CI): see .ci/loopback-only.
LOOPBACK := .ci/loopback-only
export TORCHINDUCTOR_CACHE_DIR := $(CURDIR)/.venv/torchinductor
export MAVLINK20 := 1
export MPLBACKEND := Agg

.PHONY: all test demo bench lint clean

all: test

# torch is installed first with the exact pin, so that pip takes the CPU wheel
# that lies on these machines and never resolves a multi-GB CUDA build itself.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev,ray]'
	touch $(STAMP)

# Two pytest workers: one flies the wall-clock tests one after another, the other computes
# (tests/conftest.py); TEST_WORKERS=0 runs the suite in one process.
TEST_WORKERS ?= 2

test: $(STAMP)
	$(LOOPBACK) $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --durations=15 tests

demo: $(STAMP)
	$(LOOPBACK) $(PY) -m atmo_deploy.demo

bench: $(STAMP)
	$(LOOPBACK) $(PY) benchmarks/run.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) sysid-out runs .pytest_cache .ruff_cache
