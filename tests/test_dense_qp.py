"""controller.dense_qp: warm solves, the cold retry and the preconditioner refresh (asked for, and
after a slow solve), checked against fresh ProxSuite solves of the same problems."""

import numpy as np
import proxsuite
import pytest

from seiko_teleop.controller import dense_qp
from seiko_teleop.controller.dense_qp import SOLVED, DenseQP

NX, N_EQ, N_IN = 12, 3, 8


def random_problem(dq: DenseQP, rng: np.random.Generator, scale: float = 1.0) -> None:
    """A strictly convex, feasible problem written into ``dq``'s arrays (box: |x| ≤ 5)."""
    M = rng.normal(size=(NX, NX)) * scale
    dq.H[:] = M @ M.T + np.eye(NX)
    dq.g[:] = rng.normal(size=NX) * scale
    dq.A[:] = rng.normal(size=(N_EQ, NX))
    x0 = rng.uniform(-1.0, 1.0, NX)                 # a feasible point inside every bound
    dq.b[:] = dq.A @ x0
    dq.C[:] = rng.normal(size=(N_IN, NX))
    dq.l[:] = dq.C @ x0 - rng.uniform(0.1, 1.0, N_IN)
    dq.u[:] = dq.C @ x0 + rng.uniform(0.1, 1.0, N_IN)
    dq.l_box[:], dq.u_box[:] = -5.0, 5.0


def reference(dq: DenseQP) -> np.ndarray:
    """The same problem solved by a new ProxSuite object from scratch, tightly."""
    qp = proxsuite.proxqp.dense.QP(NX, N_EQ, N_IN, True)
    qp.settings.eps_abs, qp.settings.eps_rel = 1e-10, 0.0
    qp.init(dq.H, dq.g, dq.A, dq.b, dq.C, dq.l, dq.u, dq.l_box, dq.u_box)
    qp.solve()
    assert qp.results.info.status == SOLVED
    return qp.results.x.copy()


@pytest.fixture
def dq():
    return DenseQP(NX, N_EQ, N_IN, box=True, eps_abs=1e-9)


def test_warm_solves_match_fresh_solves(dq):
    rng = np.random.default_rng(1)
    for _ in range(20):
        random_problem(dq, rng)
        assert dq.solve() and dq.result_ok()
        np.testing.assert_allclose(dq.x, reference(dq), atol=1e-6)
    assert dq.cold_restarts == 0


def test_refresh_preconditioner_rescales_once_and_keeps_the_solution(dq):
    rng = np.random.default_rng(2)
    random_problem(dq, rng)
    dq.solve()
    random_problem(dq, rng, scale=100.0)              # a problem far from the one scaled at init
    dq.refresh_preconditioner()
    assert dq.solve()
    assert dq.preconditioner_refreshes == 1
    np.testing.assert_allclose(dq.x, reference(dq), atol=1e-6)
    random_problem(dq, rng, scale=100.0)
    dq.solve()
    assert dq.preconditioner_refreshes == 1           # only the solve after the request


def test_a_slow_solve_refreshes_the_preconditioner_at_the_next_one(dq, monkeypatch):
    rng = np.random.default_rng(3)
    random_problem(dq, rng)
    dq.solve()
    assert dq.slow_solves == 0
    monkeypatch.setattr(dense_qp, "SLOW_SOLVE_ITERATIONS", -1)   # every solve counts as slow
    random_problem(dq, rng)
    dq.solve()
    assert dq.slow_solves == 1 and dq.preconditioner_refreshes == 0
    monkeypatch.setattr(dense_qp, "SLOW_SOLVE_ITERATIONS", 10**6)
    random_problem(dq, rng, scale=100.0)
    assert dq.solve()                                  # rescaled, still warm
    assert dq.preconditioner_refreshes == 1
    np.testing.assert_allclose(dq.x, reference(dq), atol=1e-6)
    random_problem(dq, rng)
    assert dq.solve()
    np.testing.assert_allclose(dq.x, reference(dq), atol=1e-6)
    assert dq.preconditioner_refreshes == 1 and dq.slow_solves == 1 and dq.cold_restarts == 0


def test_an_infeasible_problem_is_reported_not_raised(dq):
    rng = np.random.default_rng(4)
    random_problem(dq, rng)
    dq.solve()
    dq.l[0], dq.u[0] = 1.0, 1.0                       # C₀ x = 1 …
    dq.C[1] = dq.C[0]
    dq.l[1], dq.u[1] = 2.0, 2.0                       # … and C₀ x = 2
    assert not dq.solve()
    assert not dq.result_ok()
    assert dq.cold_restarts == 1                       # the warm failure was retried once from scratch


@pytest.mark.parametrize("where", ["g", "H", "b", "l", "u_box"])
def test_non_finite_data_are_refused_and_the_next_solve_is_unharmed(dq, where):
    """A NaN anywhere (or +inf in the costs) is refused before ProxSuite sees it: status NOT_RUN, a
    reason naming it, no cold retry; the warm solve of the next valid problem is as accurate as a
    fresh object's (the object was not poisoned)."""
    rng = np.random.default_rng(3)
    random_problem(dq, rng)
    assert dq.solve()
    x_before = dq.x.copy()
    random_problem(dq, rng)
    getattr(dq, where).reshape(-1)[1] = np.nan
    assert dq.solve() is False and dq.status == dense_qp.NOT_RUN and dq.refused == 1
    assert dq.cold_restarts == 0 and not dq.result_ok()
    assert "non-finite" in dq.failure("test QP", dq.iterations)
    np.testing.assert_array_equal(dq.x, x_before)                   # ProxSuite was not touched
    random_problem(dq, rng)
    dq.g[0] = np.inf
    assert dq.solve() is False and dq.refused == 2                   # +inf in a cost: refused too
    random_problem(dq, rng)
    assert dq.solve() and dq.status == SOLVED
    np.testing.assert_allclose(dq.x, reference(dq), atol=1e-6)


def test_infinite_bounds_are_accepted(dq):
    """−inf lower / +inf upper bounds are how free rows are written: not refused."""
    rng = np.random.default_rng(4)
    random_problem(dq, rng)
    dq.l[:2], dq.u[2:4], dq.l_box[:3], dq.u_box[3:6] = -np.inf, np.inf, -np.inf, np.inf
    assert dq.solve() and dq.refused == 0
    np.testing.assert_allclose(dq.x, reference(dq), atol=1e-6)
