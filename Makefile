PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
BENCH_STAMP := $(VENV)/.installed-bench
# numba's cache filled after an install, so that the first run is as fast as the next. A bare
# `pip install -e .` fills it in its build environment (_build/rlfj_backend.py); make turns that
# off and warms the installed venv instead: one warm-up rather than two, no second copy of the
# dependencies in a build environment, and the kernels of what the extras add (the example
# controller plugin) cached too
PIP_INSTALL := $(BIN)/python -m pip install --quiet
WARMUP := $(BIN)/rlfj warmup $(sort $(shell find scenarios -name '*.yaml'))

.PHONY: demo test lint bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(PIP_INSTALL) -e .
	$(WARMUP)
	touch $@

$(TEST_STAMP): $(BIN)/python pyproject.toml
	$(PIP_INSTALL) -e '.[test]'
	$(PIP_INSTALL) -e examples/rlfj-example-controller
	bash tests/setup_system.sh
	$(WARMUP)
	touch $@ $(STAMP)

demo: $(STAMP)
	$(BIN)/rlfj run scenarios/planar2_circle.yaml

test: $(TEST_STAMP)
	bash tests/setup_system.sh
	$(BIN)/python -m pytest -q

lint: $(TEST_STAMP)
	$(BIN)/ruff check rlfj tests benchmarks
	$(BIN)/ruff format --check rlfj tests benchmarks
	$(BIN)/mypy rlfj

$(BENCH_STAMP): $(BIN)/python pyproject.toml
	$(PIP_INSTALL) -e '.[bench]'
	$(WARMUP)
	touch $@ $(STAMP)

bench: $(BENCH_STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info
