"""One warm-started ProxSuite dense QP with preallocated problem data.

Shared by the SEIKO Retargeting (:mod:`controller.retargeting`) and the SEIKO Controller
(:mod:`controller.seiko_controller`): both build ``min ½xᵀHx + gᵀx  s.t.  Ax = b,  l ≤ Cx ≤ u``
(and, for the retargeting, the box ``l_box ≤ x ≤ u_box``) in place every tick, then solve it from the
previous solution. ProxSuite's infeasibility detection can misfire from a warm start near active
constraints, so a failed warm solve is retried once from scratch (new preconditioner, equality-
constrained initial guess).

The problem is scaled by the (Ruiz) preconditioner computed at the last ``init``; warm updates keep
it. It goes stale when the problem drifts far from the one it was computed on — after a contact
switch, the rows of a contact that was free then are live now — and warm solves can then take
hundreds of iterations per tick (``step_up``: 600–1300 per tick for a second after the right foot's
contact was re-enabled, 8–17 ms each, against 2 normally). So the next solve recomputes it, keeping
the warm start, when the owner says the contact set changed (:meth:`refresh_preconditioner`) and
after any warm solve that needed more than ``SLOW_SOLVE_ITERATIONS``. (Following a slow solve with
one from scratch instead cured more episodes, but in some runs those cold solves took thousands of
iterations tick after tick: it was dropped.)
"""

from __future__ import annotations

import math

import numpy as np
import proxsuite

SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
NOT_RUN = proxsuite.proxqp.QPSolverOutput.PROXQP_NOT_RUN     # the data were refused (non-finite)
WARM = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
COLD = proxsuite.proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
#: ProxSuite outer / inner iteration caps per solve: its semi-smooth Newton can cycle up to its
#: default 1500 inner steps per outer step on degenerate active sets (seen at contact switches);
#: capped, the outer augmented-Lagrangian loop takes over (step_up p99: 1095 → 5 iterations)
MAX_ITER, MAX_ITER_IN = 1000, 200
#: a warm solve needing more iterations than this refreshes the preconditioner at the next solve
SLOW_SOLVE_ITERATIONS = 100


class DenseQP:
    """Preallocated ``H, g, A, b, C, l, u`` (and ``l_box, u_box`` if ``box``) and one ProxSuite
    dense QP object, warm-started from the previous result."""

    def __init__(self, nx: int, n_eq: int, n_in: int, box: bool, eps_abs: float):
        # views into two buffers, so that one reduction checks each (data_usable): the costs and
        # equality / constraint matrices (finite), and all the bounds (±inf allowed)
        sizes = [nx * nx, nx, n_eq * nx, n_eq, n_in * nx]
        self._finite = np.zeros(sum(sizes))
        H, g, A, b, C = np.split(self._finite, np.cumsum(sizes)[:-1])
        self.H, self.g, self.A, self.b, self.C = H.reshape(nx, nx), g, A.reshape(n_eq, nx), b, C.reshape(n_in, nx)
        self.box = box
        self._bounds = np.zeros(2 * n_in + (2 * nx if box else 0))
        self.l, self.u = self._bounds[:n_in], self._bounds[n_in:2 * n_in]
        self.l_box = self._bounds[2 * n_in:2 * n_in + nx] if box else None
        self.u_box = self._bounds[2 * n_in + nx:] if box else None
        self.qp = proxsuite.proxqp.dense.QP(nx, n_eq, n_in, box)
        s = self.qp.settings
        s.eps_abs, s.eps_rel = eps_abs, 0.0
        s.max_iter, s.max_iter_in = MAX_ITER, MAX_ITER_IN
        s.initial_guess = WARM
        #: False forces a cold start (new preconditioner, no initial guess) at the next solve
        self.initialised = False
        self.status = SOLVED
        self.iterations = 0          # of the last solve() / solve_cold(), retries included
        self.cold_restarts = 0       # warm solves that failed and were retried cold (count)
        self.preconditioner_refreshes = 0   # warm solves that recomputed the preconditioner (count)
        self.slow_solves = 0         # warm solves above SLOW_SOLVE_ITERATIONS (each refreshes the scaling)
        self.refused = 0             # solves refused for non-finite data (status NOT_RUN)
        self._refresh = False

    @property
    def x(self) -> np.ndarray:
        """The last result (a view into ProxSuite's buffer: copy to keep)."""
        return self.qp.results.x

    def _init(self, l_box: np.ndarray | None, u_box: np.ndarray | None) -> None:
        if self.box:
            self.qp.init(self.H, self.g, self.A, self.b, self.C, self.l, self.u, l_box, u_box)
        else:
            self.qp.init(self.H, self.g, self.A, self.b, self.C, self.l, self.u)

    def _run(self) -> None:
        self.qp.solve()
        info = self.qp.results.info
        self.status = info.status
        self.iterations += int(info.iter)

    def data_usable(self) -> bool:
        """No NaN anywhere in the problem, no ±inf but in the bounds (two reductions, ≈ 3 µs):
        ProxSuite fed a NaN iterates to its cap, and a warm start from its NaN result poisons the
        solves after it."""
        return math.isfinite(self._finite.sum()) and not math.isnan(self._bounds.min())   # min: NaN if any

    def _refuse(self) -> bool:
        self.status = NOT_RUN
        self.refused += 1
        return False

    def refresh_preconditioner(self) -> None:
        """Recompute the preconditioner at the next solve (still warm-started): the problem's
        structure changed (e.g. the contact set)."""
        self._refresh = True

    def solve(self) -> bool:
        """Solve the problem now in the arrays, warm; once cold if that fails. True if solved."""
        qp = self.qp
        self.iterations = 0
        if not self.data_usable():
            return self._refuse()
        refresh, self._refresh = self._refresh, False
        if not self.initialised:
            self._init(self.l_box, self.u_box)
            self.initialised = True
            refresh = False
        elif self.box:
            qp.update(H=self.H, g=self.g, A=self.A, b=self.b, C=self.C, l=self.l, u=self.u,
                      l_box=self.l_box, u_box=self.u_box, update_preconditioner=refresh)
        else:
            qp.update(H=self.H, g=self.g, A=self.A, b=self.b, C=self.C, l=self.l, u=self.u,
                      update_preconditioner=refresh)
        self.preconditioner_refreshes += refresh
        self._run()
        if self.status != SOLVED:
            self.cold_restarts += 1
            return self.solve_cold(self.l_box, self.u_box, reset_count=False)
        if self.iterations > SLOW_SOLVE_ITERATIONS:
            self._refresh = True          # rescale at the next solve (a solve from scratch here can
            self.slow_solves += 1         # itself take thousands of iterations, tick after tick)
        return True

    def solve_cold(self, l_box: np.ndarray | None = None, u_box: np.ndarray | None = None,
                   reset_count: bool = True) -> bool:
        """Solve from scratch, with other box bounds if given (the next warm solve goes back to
        the arrays' own). True if solved."""
        if reset_count:
            self.iterations = 0
        if not self.data_usable():        # (other box bounds are derived from the checked ones)
            return self._refuse()
        self.qp.settings.initial_guess = COLD
        self._init(l_box, u_box)
        self._run()
        self.qp.settings.initial_guess = WARM
        return self.status == SOLVED

    def failure(self, name: str, iterations: int) -> str:
        """A one-line reason for a failed solve of the problem ``name``."""
        if self.status == NOT_RUN:
            return f"{name}: non-finite problem data (NaN or inf), not solved"
        return f"{name}: {self.status.name} after {iterations} iterations"

    def result_ok(self) -> bool:
        """Solved, and the result is finite (its sum is: a NaN or ±inf anywhere makes it non-finite)."""
        return self.status == SOLVED and math.isfinite(self.qp.results.x.sum())
