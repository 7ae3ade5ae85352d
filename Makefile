# Every target installs what it needs on a fresh machine; a second call skips the install.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The CPU build, from local disk here. A GPU user: make TORCH='torch==2.13.0 --index-url ...'
TORCH ?= torch==2.13.0
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYTHONUNBUFFERED := 1
# Test processes (pytest-xdist; tests/conftest.py groups and orders the tests), one torch thread each
TEST_JOBS ?= 2
PYTEST := OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist loadgroup

.PHONY: install test test-fast demo bench lint clean-venv

install: $(STAMP)

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -e '.[dev,ray]'
	touch $@

test: $(STAMP)
	$(PYTEST)

test-fast: $(STAMP)
	$(PYTEST) -m "not slow"

demo: $(STAMP)
	$(BIN)/nerfrl run experiments/demo.toml --jobs 2

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py $(ONLY)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks experiments
	$(BIN)/ruff format --check src tests benchmarks experiments

clean-venv:
	rm -rf $(VENV)
