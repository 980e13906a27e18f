"""Issue 15, item 2: a loop that never stalls — each ProxSuite QP gets a hard iteration budget per
tick (``controller.dense_qp.TICK_ITERATIONS`` ProxSuite iterations, retries and the retargeting's
relaxed solve included), absurd problem data are refused without iterating, and a failed tick
holds the last command and recovers. Iterations are counted (deterministic), not wall time.

Before (main at baff095): an override of [0, 0, 1e308] N made the controller QP run 402 000
iterations per tick (1000 outer × 201 inner, twice with the cold retry; 12–55 s per tick on this
loaded machine), and ProxSuite's caps let any one solve run 201 000.
"""

from __future__ import annotations

import numpy as np
import pytest

from seiko_teleop.controller.dense_qp import MAX_ITER_IN, NOT_RUN, TICK_ITERATIONS, DenseQP
from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import parse_scenario


def random_qp(scale: float) -> DenseQP:
    """A seeded QP whose linear cost is ``scale`` large: at 1e12 ProxSuite stops at its outer cap."""
    rng = np.random.default_rng(0)
    n, n_eq, n_in = 40, 6, 60
    q = DenseQP(n, n_eq, n_in, False, 1e-6)
    m = rng.normal(size=(n, n))
    q.H[:] = m @ m.T + 1e-6 * np.eye(n)
    q.g[:] = rng.normal(size=n) * scale
    q.A[:], q.b[:] = rng.normal(size=(n_eq, n)), rng.normal(size=n_eq)
    q.C[:], q.l[:], q.u[:] = rng.normal(size=(n_in, n)), -1.0, 1.0
    return q


def test_a_solve_that_would_run_on_stops_at_the_budget():
    q = random_qp(1e12)
    assert not q.solve()
    assert q.iterations <= TICK_ITERATIONS and q.budget_exhausted >= 1
    assert "iteration budget" in q.failure("qp", q.iterations)
    assert q.iterations > TICK_ITERATIONS - 2 * (MAX_ITER_IN + 1)    # the budget was used, not skipped
    assert random_qp(1.0).solve()                                     # a sane problem still solves


def test_absurd_data_are_refused_without_iterating():
    q = random_qp(1e300)
    assert not q.solve() and q.status == NOT_RUN and q.iterations == 0


def test_override_at_1e308_holds_the_command_and_recovers(robot):
    """The library path (the server refuses these values before: tests/test_command_bounds.py)."""
    runner = ScenarioRunner(parse_scenario({"name": "standing", "duration": 0.8, "controller": "seiko"}),
                            robot=robot)
    log = []
    schedule = {100: {"left_foot": [0.0, 0.0, 1e308]}, 150: {}, 200: {"left_foot": [0.0, 0.0, 1e9]}, 250: {}}

    def on_tick(run):
        ctrl = run.pipeline.control.controller
        log.append((run.tick, ctrl.last_iterations, run.last_report.iterations, run.last_output.controller_ok))
        if run.tick in schedule:
            run.retargeter.override_force(schedule[run.tick])

    m = runner.run(on_tick=on_tick)
    ticks, ctrl_it, rt_it, ok = (np.array(c) for c in zip(*log, strict=True))
    assert ctrl_it.max() <= TICK_ITERATIONS and rt_it.max() <= TICK_ITERATIONS
    failed = ticks[~ok]
    assert failed.size > 0                                            # the absurd overrides did fail
    assert ((failed > 100) & (failed <= 150 + 5) | (failed > 200) & (failed <= 250 + 5)).all(), failed
    assert ok[ticks > 260].all()                                      # recovered after the clears
    assert not m["fell"] and m["min_base_height_m"] > 1.0             # m, standing (1.050 at rest)
    assert np.isfinite(runner.last_output.q_command).all()


@pytest.mark.parametrize("scale", [1e12])
def test_a_retried_solve_shares_the_budget(scale):
    q = random_qp(scale)
    q.solve()
    assert q.cold_restarts == 1 and q.iterations <= TICK_ITERATIONS


def test_the_fuzzers_legal_sequence_keeps_ticks_bounded(robot):
    """Issue 15's live reproduction (disable left_foot on a fresh stack, then enable left_hand with
    no surface to touch: 5.8 s stalls, base 1.05 → 0.81 m) in lockstep: every tick within the
    budget (measured here: controller ≤ 6, retargeting ≤ 40 iterations per tick), standing."""
    runner = ScenarioRunner(parse_scenario({
        "name": "fuzz", "duration": 1.5, "controller": "seiko",
        "events": [{"at": 0.1, "contact": {"effector": "left_foot", "enabled": False}},
                   {"at": 0.2, "contact": {"effector": "left_hand", "enabled": True}}]}), robot=robot)
    its = []
    m = runner.run(on_tick=lambda run: its.append((run.pipeline.control.controller.last_iterations,
                                                   run.last_report.iterations)))
    its = np.array(its)
    assert its.max() <= TICK_ITERATIONS
    assert m["solver_failures"] == 0 and m["controller_faults"] == 0
    assert not m["fell"] and m["min_base_height_m"] > 1.04                # m (1.0495 measured over 3 s)
