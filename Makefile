PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
BENCH_STAMP := $(VENV)/.installed-bench
# numba's cache filled after an install, so that the first run is as fast as the next (the
# kernels of what the extras add, the example controller plugin, cached too)
PIP_INSTALL := $(BIN)/python -m pip install --quiet
WARMUP := $(BIN)/rlfj warmup $(sort $(shell find scenarios -name '*.yaml'))

.PHONY: demo test lint docs bench clean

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

# what CI runs (.ci/run): lint and types, the docs built strict, then every test
test: $(TEST_STAMP)
	$(MAKE) lint
	$(MAKE) docs
	bash tests/setup_system.sh
	$(BIN)/python -m pytest -q

LINTED := rlfj tests benchmarks docs/hooks examples

lint: $(TEST_STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)
	$(BIN)/mypy rlfj

# the docs site into site/; the scenario reference is generated from the schema as it builds
docs: $(TEST_STAMP)
	$(BIN)/mkdocs build --strict --site-dir site

$(BENCH_STAMP): $(BIN)/python pyproject.toml
	$(PIP_INSTALL) -e '.[bench]'
	$(WARMUP)
	touch $@ $(STAMP)

bench: $(BENCH_STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) build site *.egg-info
