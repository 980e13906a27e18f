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
#: hard budget of ProxSuite iterations (its ``info.iter``: inner steps + outer steps) per
#: :meth:`DenseQP.solve` / :meth:`DenseQP.solve_cold` call, retries included. ProxSuite's caps are
#: per outer step (``max_iter`` outer × ``max_iter_in`` inner): alone they allowed 1000 × 201
#: iterations per solve, twice with the cold retry — an override of [0, 0, 1e308] N made the
#: controller QP run 402 000 iterations per tick (12–55 s on this machine). A solve runs in chunks
#: of outer steps that fit in what is left of the budget, warm from the chunk before. At 20 000 a
#: chunk is 99 outer steps, which no solve of the shipped scenarios reaches, so they solve in one
#: call as without a budget; at 1000 (4 outer steps a chunk) inconsistent_reference failed 172
#: solves and lockstep runs slowed 1.5-3x (RTF 1.23 against 1.87 there).
TICK_ITERATIONS = 20000
#: problem data (costs, matrices; bounds apart from ±inf) above this magnitude are refused like
#: non-finite data: no double-precision solve to eps_abs ~1e-7 exists at that scale
DATA_LIMIT = 1e15
MAX_ITER_REACHED = proxsuite.proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED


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
        self.budget_exhausted = 0    # solve calls stopped at TICK_ITERATIONS (count)
        self.budget = TICK_ITERATIONS
        self._refresh = False
        self._abs = np.zeros_like(self._finite)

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
        """Solve within what is left of :data:`TICK_ITERATIONS` for this call: chunks of outer
        steps, each warm from the last, while ProxSuite stops at its outer cap and budget is left."""
        s, step = self.qp.settings, MAX_ITER_IN + 1          # an outer step costs at most this
        outer_left = MAX_ITER
        while True:
            left = self.budget - self.iterations
            s.max_iter = max(1, min(outer_left, left // step))
            self.qp.solve()
            info = self.qp.results.info
            self.status = info.status
            self.iterations += int(info.iter)
            outer_left -= int(info.iter_ext)
            if self.status != MAX_ITER_REACHED or outer_left <= 0:
                break
            if self.budget - self.iterations < step:
                self.budget_exhausted += 1
                break
            s.initial_guess = WARM                            # go on from this chunk's iterate

    def data_usable(self) -> bool:
        """No NaN anywhere in the problem, no ±inf but in the bounds, no cost or matrix entry
        above :data:`DATA_LIMIT` (three reductions, a few µs): ProxSuite fed a NaN iterates to its
        cap, a warm start from its NaN result poisons the solves after it, and absurd finite data
        (1e300) only exhaust the budget."""
        np.abs(self._finite, out=self._abs)
        return self._abs.max() <= DATA_LIMIT and not math.isnan(self._bounds.min())   # NaN > x is False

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
        if self.budget - self.iterations < MAX_ITER_IN + 1:   # the call's budget is spent: no retry
            self.budget_exhausted += 1
            self.initialised = False      # the next call starts from scratch
            return False
        self.qp.settings.initial_guess = COLD
        self._init(l_box, u_box)
        self._run()
        self.qp.settings.initial_guess = WARM
        return self.status == SOLVED

    def failure(self, name: str, iterations: int) -> str:
        """A one-line reason for a failed solve of the problem ``name``."""
        if self.status == NOT_RUN:
            return f"{name}: non-finite problem data (NaN or inf), not solved"
        spent = " (the tick's iteration budget)" if iterations > self.budget - MAX_ITER_IN - 1 else ""
        return f"{name}: {self.status.name} after {iterations} iterations{spent}"

    def result_ok(self) -> bool:
        """Solved, and the result is finite (its sum is: a NaN or ±inf anywhere makes it non-finite)."""
        return self.status == SOLVED and math.isfinite(self.qp.results.x.sum())
