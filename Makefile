# SEIKO Teleop — one entry point for setup, running and testing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
SCENARIO ?= left_hand_reach
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: setup run test bench lint clean

$(BIN)/seiko: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(BIN)/seiko

setup: $(BIN)/seiko

## Run the main job: a shipped scenario, written to out/<scenario>.rrd and out/<scenario>.json
run: setup
	mkdir -p out
	$(BIN)/seiko scenario run $(SCENARIO) --record out/$(SCENARIO).rrd --metrics out/$(SCENARIO).json

## Set up and pass the tests
test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python bench/bench_retargeting.py

lint: setup
	$(BIN)/ruff check controller sim server web tests bench

clean:
	rm -rf $(VENV) out .pytest_cache
