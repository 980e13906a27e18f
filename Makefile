# SEIKO Teleop — one entry point for setup, running and testing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
SCENARIO ?= left_hand_reach
TEST_WORKERS ?= 2
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: setup run scenario test chromium bench figures lint clean

# prerequisites in parallel (`make test`: the venv's downloads and Debian's chromium at once, both
# quiet); a target's own recipe lines still run one after another, their output as it comes
MAKEFLAGS += --jobs=2

# the venv and the project with its dependencies, by uv (from PyPI into the venv: its parallel
# downloads and installs take ≈ 45 s here against ≈ 130 s for pip, the same versions resolved;
# docs/benchmarks.md, Test suite); by pip where uv cannot be installed. Compiled to bytecode at
# install, as pip does and uv does not by default: where PYTHONDONTWRITEBYTECODE is set (this
# machine's image sets it) no process would write a .pyc, and each would compile every module it
# imports from source (`import server.api` 3.8 s instead of 2.1 s here, `import numba` 2.0 s / 0.7 s)
$(BIN)/seiko: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	if $(BIN)/python -m pip install --quiet "uv>=0.5"; then \
		$(BIN)/uv pip install --quiet --compile-bytecode --python $(BIN)/python -e ".[dev]"; \
	else \
		echo "setup: uv not installable here, installing with pip"; \
		$(BIN)/python -m pip install --quiet --upgrade pip && $(BIN)/python -m pip install --quiet -e ".[dev]"; \
	fi
	touch $(BIN)/seiko

# the project's own modules to bytecode (for the same reason as above) and the numba kernels of the
# tick (controller/kernels.py) compiled once here, into their cache (controller/__pycache__), by a
# short lockstep run of both controllers: the first process to tick would otherwise compile them
# itself (≈ 15 s here), every test worker and node at once. The old cache is removed first: numba
# keys it on kernels.py's time stamp only, and its entries name the module they were compiled in
# (they failed to load once the package was renamed, kernels.py unchanged), so it is rebuilt
# whenever the install changes (pyproject.toml) or the kernels do
$(VENV)/.compiled: $(BIN)/seiko controller/kernels.py pyproject.toml
	rm -f controller/__pycache__/*.nbi controller/__pycache__/*.nbc
	$(BIN)/python -m compileall -q controller server sim web scenarios bench tests examples
	cd / && OPENBLAS_NUM_THREADS=1 $(CURDIR)/$(BIN)/python -c "from seiko_teleop.server.runner import ScenarioRunner; \
		[ScenarioRunner(s, controller=c, meshes=False).run(duration=0.1) for s, c in \
		 (('wall_push', 'seiko'), ('hand_push', 'kinematic'), ('g1/wall_push', 'seiko'))]"
	touch $@

setup: $(BIN)/seiko $(VENV)/.compiled

## Start the app: simulated robot, 500 Hz control loop, web UI and HTTP API on loopback (prints the URLs)
run: setup
	$(BIN)/seiko run $(RUN_ARGS)

## Run a shipped scenario headless, written to out/<scenario>.rrd and out/<scenario>.json
scenario: setup
	mkdir -p out
	$(BIN)/seiko scenario run $(SCENARIO) --record out/$(SCENARIO).rrd --metrics out/$(SCENARIO).json

## Debian's chromium for the browser end-to-end test
chromium:
	bash scripts/install_chromium.sh

## Set up and pass every test: the live ones (real processes, sockets, the browser) one at a time at
## ordinary priority, and beside them, at idle priority, the CPU-bound ones on TEST_WORKERS xdist
## workers (scripts/run_tests.sh, tests/conftest.py); pytest's "no tests collected", exit 5, fails
## like any other error
test: setup chromium
	TEST_WORKERS=$(TEST_WORKERS) bash scripts/run_tests.sh

bench: setup
	$(BIN)/python bench/bench_retargeting.py
	$(BIN)/python bench/bench_sim.py
	$(BIN)/python bench/bench_controller.py
	$(BIN)/python bench/bench_closed_loop.py
	$(BIN)/python bench/bench_damping.py

# the paper's figures on both plants (hours on 2 cores): docs/figures/<scenario>_<plant>.png, and the
# generated tables of docs/paper_results.md (Kp, Fig. S2 as the paper ran it, the step heights, Fig. 6 at 9 kg)
figures: setup
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/paper_figures.py --plant ideal
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/paper_figures.py --plant realistic
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/bench_damping.py --plant ideal --kd 0 0.01 0.05 --plot docs/figures/torso_pushes_ideal.png
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/bench_damping.py --plant realistic --kd 0 0.01 0.05 --pushes 10 --plot docs/figures/torso_pushes_realistic.png
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/bench_gain_p.py --docs docs/paper_results.md
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/bench_s2.py --docs docs/paper_results.md
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/bench_step_height.py --heights 0.15 0.20 0.25 --docs docs/paper_results.md
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/bench_far_reach.py --docs docs/paper_results.md

lint: setup
	$(BIN)/ruff check controller sim server web tests bench

clean:
	rm -rf $(VENV) out .pytest_cache
