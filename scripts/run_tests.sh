#!/usr/bin/env bash
# `make test`: every test, in two phases that run at the same time (docs/benchmarks.md, "How `make
# test` runs the suite"):
#   - live (foreground, ordinary priority, one test at a time): `pytest -m live`, the tests of real
#     processes, sockets, the browser and Dask clusters, whose waits are on the wall clock;
#   - CPU-bound (background, idle priority): `pytest -m "not live" -n $TEST_WORKERS`, the lockstep
#     simulations and QPs, whose assertions hold no clock. They take only the CPU the live phase
#     leaves: their own session (so their own autogroup, the unit the kernel shares the CPU between
#     sessions by) at autogroup nice 19, every process at nice 19. A live node that wakes preempts
#     them at once, so the live tests see the machine as if it were theirs alone.
# The live phase alone used 1.3 of the 2 cores on average (its processes start, wait and sleep);
# the CPU-bound phase fills the rest, then the whole machine once the live phase ends.
# Its output goes to test-artifacts/cpu_phase.log, printed after the live phase's. Fails when either
# phase fails, also with pytest's exit code 5 (no test collected).
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
WORKERS=${TEST_WORKERS:-2}
mkdir -p test-artifacts
LOG=test-artifacts/cpu_phase.log
BASETEMP=$(mktemp -d "${TMPDIR:-/tmp}/seiko-cpu-phase.XXXXXX")

# the pytest timeout (600 s, pyproject.toml) guards against a hang; at idle priority a test can wait
# for the CPU as long as the browser test keeps both cores busy (minutes), so it is 1800 s here
setsid bash -c '{ echo 19 > /proc/self/autogroup; } 2>/dev/null; exec nice -n 19 "$@"' cpu-phase \
    "$PY" -m pytest -q -m "not live" -n "$WORKERS" --dist loadgroup --no-loadscope-reorder \
    -o timeout=1800 --basetemp "$BASETEMP/t" > "$LOG" 2>&1 &
CPU_PID=$!
trap 'kill -- -"$CPU_PID" 2>/dev/null; rm -rf "$BASETEMP"' EXIT
trap 'exit 130' INT TERM

START=$SECONDS
"$PY" -m pytest -q -m live
LIVE_RC=$?
# (on a line of its own: the live phase may end with an unterminated line, nanobind's leak report)
printf '\n== live phase: exit %s after %s s; waiting for the CPU-bound phase\n' "$LIVE_RC" "$((SECONDS - START))"
wait "$CPU_PID"
CPU_RC=$?
printf '== CPU-bound phase (test-artifacts/cpu_phase.log): exit %s after %s s\n' "$CPU_RC" "$((SECONDS - START))"
cat "$LOG"
[ "$LIVE_RC" -eq 0 ] && [ "$CPU_RC" -eq 0 ]
