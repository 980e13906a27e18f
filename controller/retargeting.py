"""SEIKO Retargeting (paper eq. 9a–9m): one warm-started QP per tick over rates.

Decision vector (fixed size, ``nx = nv + m``): ``x = [v (nv), λ̇ (m)]`` — the tangent velocity of the
desired posture (Pinocchio convention, rad/s and m/s) and the rate of every effector's wrench in
config order (N/s, N·m/s). A free effector's wrench rate is pinned to 0 by an equality row, so the
QP never changes size. Errors are turned into rates by dividing by ``dt``.

Linearised equilibrium over one step (``F = g − Σ Jᵀλ``, see :mod:`controller.equilibrium`):
``F⁺ ≈ F + dt·A x`` with ``A = [∂F/∂q, ∂F/∂λ]``. Its 6 base rows are an equality (``A_b x = −F_b/dt``);
its joint rows are the torques ``τ⁺ = F_j + dt A_j x``, bounded and minimised. The contact
polytopes, torque bounds and normal-force bounds hold at the predicted state ``λ + dt λ̇``.

Costs: free-effector pose targets (9b), reference posture (9c), torques (9d), wrench targets (9e),
step regularisation (9f). Constraints: equilibrium (9g), enabled contacts fixed (9h), joint
position and velocity limits as box bounds (9i, 9l), torques (9j), polytopes (9k), wrench rates (9m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import proxsuite

from seiko_teleop.controller.contacts import (
    PLANE_ROWS,
    POINT_ROWS,
    plane_polytope_matrix,
    point_polytope_matrix,
    polytope_offset,
)
from seiko_teleop.controller.dense_qp import NOT_RUN, SOLVED, DenseQP
from seiko_teleop.controller.equilibrium import EquilibriumModel
from seiko_teleop.controller.errors import SolverError
from seiko_teleop.controller.kernels import retargeting_qp_data
from seiko_teleop.controller.robot import Robot
from seiko_teleop.controller.switching import ContactState

RATE_RELAXATION = 10.0   # × wrench-rate limits in the fallback solve of an infeasible tick


@dataclass
class RetargetingState:
    """The integrated desired state (q^d, λ^d, τ^d) and the last rates."""

    q: np.ndarray        # (nq,)
    wrenches: np.ndarray  # (m,) stacked, contact frames
    torques: np.ndarray  # (n,) N·m
    velocity: np.ndarray  # (nv,)
    wrench_rates: np.ndarray  # (m,)

    def copy(self) -> RetargetingState:
        return RetargetingState(self.q.copy(), self.wrenches.copy(), self.torques.copy(),
                                self.velocity.copy(), self.wrench_rates.copy())


class RetargetingQP:
    """Builds and solves the retargeting QP; owns one ProxSuite object of fixed dimension.

    The problem data are preallocated arrays, filled in place by :meth:`build`. The blocks that only
    depend on which effectors are in contact (identity rows pinning a free effector's wrench rate,
    polytope matrices, always-satisfied rows of free effectors, the pose-cost weights) are written
    by :meth:`_set_structure` when that set changes, not every tick.
    """

    def __init__(self, robot: Robot, eps_abs: float = 1e-7):
        self.robot = robot
        self.dt = robot.dt
        nv, m, n = robot.nv, robot.wrench_size, robot.n
        self.nx = nv + m
        self.slices = robot.wrench_slices()
        self.effectors = list(robot.effectors.values())
        self.n_eq = 6 + m
        rows = [PLANE_ROWS if e.kind == "plane" else POINT_ROWS for e in self.effectors]
        self.n_in = n + sum(rows)
        self.row_slices, r = {}, n
        for e, k in zip(self.effectors, rows):
            self.row_slices[e.name] = slice(r, r + k)
            r += k
        self.polytopes = {
            e.name: plane_polytope_matrix(e.friction, *e.cop_half_size) if e.kind == "plane"
            else point_polytope_matrix(e.friction) for e in self.effectors}
        self.rate_limits = np.concatenate([e.rate_limits for e in self.effectors])
        self.eq = EquilibriumModel(robot)
        # preallocated problem data
        self.dense = DenseQP(self.nx, self.n_eq, self.n_in, box=True, eps_abs=eps_abs)
        d = self.dense
        self.H, self.g, self.A, self.b, self.C, self.l, self.u = d.H, d.g, d.A, d.b, d.C, d.l, d.u
        self.l_box, self.u_box = d.l_box, d.u_box
        #: the ProxSuite object (settings, results)
        self.qp = d.qp
        self.joint_weight_diag = np.zeros(self.nx)
        self.joint_weight_diag[:6] = robot.base_weight
        self.joint_weight_diag[6:nv] = robot.posture_velocity_weight + robot.posture_weight
        self.H0 = np.diag(self.joint_weight_diag)
        # Stacked rows over x: [∂F/∂(q, λ) (nv rows: 6 base, n joints); pose rows (up to 6 per effector)].
        # Its rows 6: form the least-squares cost ‖M x + c‖²_w of the torques (9d) and the poses (9b).
        n_pose = 6 * len(self.effectors)
        self._rows = np.zeros((nv + n_pose, self.nx))
        self.A_full = self._rows[:nv]                     # (nv, nx) = [∂F/∂q, ∂F/∂λ]
        self._cost_c = np.zeros(n + n_pose)               # c: [F_j; −e_pose] / dt
        self._cost_w = np.zeros(n + n_pose)               # w: [torque weights; pose weights]
        self._cost_w[:n] = robot.torque_weight
        # (9m) wrench rates and the unbounded base velocity: constant box bounds
        self.l_box[:6], self.u_box[:6] = -np.inf, np.inf
        self.l_box[nv:], self.u_box[nv:] = -self.rate_limits, self.rate_limits
        self._neg_velocity_limit = -robot.velocity_limit
        self._neg_torque_limit = -robot.torque_limit
        # per effector, in config order: (effector, wrench slice, its columns in x, its polytope rows)
        self._layout = [(e, self.slices[e.name], slice(nv + self.slices[e.name].start, nv + self.slices[e.name].stop),
                         self.row_slices[e.name]) for e in self.effectors]
        #: polytopes of all effectors as one block-diagonal matrix (rows n: of C, columns λ) and offsets c
        self._polytope_all = np.zeros((self.n_in - n, m))
        for e, sl, _, rs in self._layout:
            self._polytope_all[rs.start - n:rs.stop - n, sl] = self.polytopes[e.name]
        self._polytope_offset = np.zeros(self.n_in - n)
        self._free_rows = np.zeros(self.n_in, bool)      # polytope rows of free effectors (always satisfied)
        # (9e) stacked wrench-target weights (diagonal of H's λ̇ block) and targets; 0 for free effectors
        self._wrench_weight = np.zeros(m)
        self._wrench_target = np.zeros(m)
        self._wrench_diag = np.arange(nv, self.nx) * (self.nx + 1)   # flat indices of that diagonal
        self._pose_rows = 0      # pose rows in use: 6 per free effector, 3 per enabled point contact
        self._structure: tuple[bool, ...] | None = None
        # inputs and scratch of the compiled assembly (controller/kernels.py)
        self._in_contact = np.zeros(len(self.effectors), bool)
        self._kernel_layout = np.array([[e.kind == "plane", sl.start, rs.start] for e, sl, _, rs in self._layout],
                                       dtype=np.int64)
        self._pose_clamp = np.array([e.pose_clamp for e in self.effectors], float).reshape(-1, 2)
        self._joint_consts = np.array([robot.torque_limit, robot.position_lower, robot.position_upper,
                                       robot.velocity_limit, np.broadcast_to(robot.posture_clamp, n),
                                       np.broadcast_to(robot.posture_weight, n)], float)
        placements = [self.eq.placements[e.name] for e in self.effectors]   # live views of the model data
        self._positions = tuple([p.translation for p in placements])
        self._rotations = tuple([p.rotation for p in placements])
        self._target_poses: tuple = ()
        self._target_arrays: tuple = ((), ())
        self._WM = np.zeros((len(self._rows), self.nx))
        self._HM = np.zeros((self.nx, self.nx))
        self._gM = np.zeros(self.nx)
        self._work = np.zeros((5, 3))
        self.relaxations = 0
        self.relaxed = False
        self.last_status = None
        self.last_iterations = 0
        self.base_residual = np.zeros(6)

    def _set_structure(self, in_contact: tuple[bool, ...]) -> None:
        """Write the blocks that depend only on which effectors are in contact (config order)."""
        A, b, C, l, u = self.A, self.b, self.C, self.l, self.u
        A.fill(0.0)
        b.fill(0.0)
        C.fill(0.0)
        self._free_rows.fill(False)
        self._wrench_weight.fill(0.0)
        self._wrench_target.fill(0.0)
        w, r = self._cost_w[self.robot.n:], 0
        for (e, sl, col, rs), contact in zip(self._layout, in_contact):
            if contact:
                C[rs, col] = self.polytopes[e.name]      # (9k) polytope at the predicted wrench
                u[rs] = np.inf
                if e.kind == "point":                    # soft orientation of an enabled point contact
                    w[r:r + 3] = e.pose_weight[1]
                    r += 3
            else:
                A[6 + sl.start:6 + sl.stop, col] = np.eye(e.size)   # free effector: wrench rate pinned to zero
                self._free_rows[rs] = True
                l[rs], u[rs] = -1.0, 1.0
                w[r:r + 3] = e.pose_weight[0]        # (9b) pose toward the processed target
                w[r + 3:r + 6] = e.pose_weight[1]
                r += 6
        self._pose_rows = r
        self._structure = in_contact
        self._in_contact[:] = in_contact
        self.dense.refresh_preconditioner()

    def build(self, state: RetargetingState, contacts: dict[str, ContactState],
              frozen: dict[str, pin.SE3], targets: dict[str, pin.SE3], q_ref: np.ndarray,
              kinematics_done: bool = False) -> None:
        """Fill H, g, A, b, C, l, u and the box bounds for one tick.

        With ``kinematics_done`` the caller has already run ``self.eq.update`` at ``state.q``.
        """
        n = self.robot.n
        in_contact = tuple([contacts[e.name].in_contact for e in self.effectors])
        eq = self.eq
        if not kinematics_done:
            eq.update(state.q, state.wrenches, {name: s.rotation for name, s in contacts.items()},
                      np.array(in_contact))
        if in_contact != self._structure:
            self._set_structure(in_contact)
        # per tick from Python: the switching state's wrench weights, targets and normal-force bounds
        for (e, sl, _, rs), contact in zip(self._layout, in_contact):
            if contact:
                s = contacts[e.name]
                self._wrench_weight[sl] = s.wrench_weight()
                self._wrench_target[sl] = s.wrench_target()
                self._polytope_offset[rs.start - n] = -s.f_min
                self._polytope_offset[rs.start - n + 1] = s.f_max
        tp, tR = self._target_views(contacts, frozen, targets)
        F = eq.residual
        retargeting_qp_data(self.dt, F, eq.d_residual_dq, eq.d_residual_dlambda.T, state.q, state.wrenches, q_ref,
                            tuple(eq.jacobians_world.values()), self._positions, self._rotations, tp, tR,
                            self._in_contact, self._kernel_layout, self._pose_clamp, self._joint_consts,
                            self.H0, self._cost_w, self._polytope_all, self._polytope_offset, self._free_rows,
                            self._wrench_weight, self._wrench_target,
                            self.H, self.g, self.A, self.b, self.C, self.l, self.u, self.l_box, self.u_box,
                            self._rows, self._cost_c, self._WM, self._HM, self._gM, self._work)
        self.base_residual[:] = F[:6]
        self._A_j, self._F_j = self.A_full[6:], F[6:]

    def _target_views(self, contacts, frozen, targets) -> tuple[tuple, tuple]:
        """Per effector, the target's (position, rotation) arrays: the frozen pose in contact, else the
        processed command. Views of the ``pin.SE3`` objects, re-taken only when an object changes."""
        poses = tuple([frozen[e.name] if contacts[e.name].in_contact else targets[e.name]
                       for e in self.effectors])
        if len(poses) != len(self._target_poses) or any(a is not b for a, b in zip(poses, self._target_poses)):
            self._target_poses = poses
            self._target_arrays = (tuple([p.translation for p in poses]), tuple([p.rotation for p in poses]))
        return self._target_arrays

    @property
    def initialised(self) -> bool:
        """False forces a cold start at the next solve (set after a failed tick)."""
        return self.dense.initialised

    @initialised.setter
    def initialised(self, value: bool) -> None:
        self.dense.initialised = value

    @property
    def cold_restarts(self) -> int:
        """Warm solves that failed and were retried from scratch (count)."""
        return self.dense.cold_restarts

    def solve(self) -> np.ndarray:
        """Solve the built problem; raises :class:`SolverError` unless ProxSuite reports success."""
        d = self.dense
        d.solve()
        self.relaxed = False
        iterations = d.iterations
        if d.status != SOLVED and d.status != NOT_RUN:
            # genuinely infeasible with the hard wrench-rate limits (e.g. a foot unloading while
            # the posture is saturated): degrade gracefully rather than freeze — widen the rate
            # box by RATE_RELAXATION for this tick only, and say so (StepReport.status)
            nv = self.robot.nv
            lb, ub = self.l_box.copy(), self.u_box.copy()
            lb[nv:] *= RATE_RELAXATION
            ub[nv:] *= RATE_RELAXATION
            self.relaxed = d.solve_cold(lb, ub, reset_count=False)   # within the same tick budget
            iterations = d.iterations
            self.relaxations += int(self.relaxed)
        self.last_status, self.last_iterations = d.status, iterations
        if not d.result_ok():
            raise SolverError(d.failure("retargeting QP", iterations))
        return d.x.copy()

    def predicted_torques(self, x: np.ndarray) -> np.ndarray:
        """``τ⁺ = F_j + dt A_j x`` for the last built problem (N·m)."""
        return self._F_j + self.dt * (self._A_j @ x)


class StaticInverseDynamics:
    """Contact wrenches that hold a posture (reset): min ‖τ(λ)‖²_W + ‖λ‖²_W s.t. base equilibrium."""

    def __init__(self, robot: Robot):
        self.robot = robot
        m = robot.wrench_size
        self.slices = robot.wrench_slices()
        self.effectors = list(robot.effectors.values())
        rows = sum(PLANE_ROWS if e.kind == "plane" else POINT_ROWS for e in self.effectors)
        self.n_in = robot.n + rows
        self.qp = proxsuite.proxqp.dense.QP(m, 6, self.n_in, True)
        self.qp.settings.eps_abs = 1e-9
        self.eq = EquilibriumModel(robot)

    def solve(self, q: np.ndarray, contacts: dict[str, ContactState]) -> tuple[np.ndarray, np.ndarray]:
        """Wrenches (m,) and joint torques (n,) holding ``q`` with the contacts in contact."""
        robot, m = self.robot, self.robot.wrench_size
        rotations = {name: s.rotation for name, s in contacts.items()}
        self.eq.update(q, np.zeros(m), rotations, derivatives=False)
        F0, B = self.eq.residual.copy(), self.eq.d_residual_dlambda   # F(λ) = F0 + B λ
        W = np.zeros(m)
        C = np.zeros((self.n_in, m))
        l = np.full(self.n_in, -1.0)
        u = np.full(self.n_in, 1.0)
        C[:robot.n] = B[6:]
        l[:robot.n] = -robot.torque_limit - F0[6:]
        u[:robot.n] = robot.torque_limit - F0[6:]
        lb, ub = np.zeros(m), np.zeros(m)
        r = robot.n
        for e in self.effectors:
            s, sl = contacts[e.name], self.slices[e.name]
            P = plane_polytope_matrix(e.friction, *e.cop_half_size) if e.kind == "plane" \
                else point_polytope_matrix(e.friction)
            k = P.shape[0]
            if s.in_contact:
                C[r:r + k, sl] = P
                l[r:r + k] = -polytope_offset(k, s.f_min, s.f_max)
                u[r:r + k] = np.inf
                W[sl] = e.wrench_weight_enabled * np.asarray(e.wrench_weight_shape)
                lb[sl], ub[sl] = -np.inf, np.inf
            r += k
        Wt = robot.torque_weight
        H = B[6:].T @ (Wt[:, None] * B[6:]) + np.diag(W + 1e-9)
        g = B[6:].T @ (Wt * F0[6:])
        self.qp.init(H, g, B[:6], -F0[:6], C, l, u, lb, ub)
        self.qp.solve()
        if self.qp.results.info.status != SOLVED:
            raise SolverError(f"static inverse dynamics: {self.qp.results.info.status.name} — "
                              "the posture cannot be held with the enabled contacts")
        lam = self.qp.results.x.copy()
        return lam, (F0 + B @ lam)[6:]
