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

from controller.contacts import PLANE_ROWS, POINT_ROWS, plane_polytope_matrix, point_polytope_matrix, polytope_offset
from controller.equilibrium import EquilibriumModel
from controller.errors import SolverError
from controller.geometry import clamp_norm, rotation_error
from controller.robot import Robot
from controller.switching import ContactState

SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED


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
    """Builds and solves the retargeting QP; owns one ProxSuite object of fixed dimension."""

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
        self.H = np.zeros((self.nx, self.nx))
        self.g = np.zeros(self.nx)
        self.A = np.zeros((self.n_eq, self.nx))
        self.b = np.zeros(self.n_eq)
        self.C = np.zeros((self.n_in, self.nx))
        self.l = np.zeros(self.n_in)
        self.u = np.zeros(self.n_in)
        self.l_box = np.zeros(self.nx)
        self.u_box = np.zeros(self.nx)
        self.joint_weight_diag = np.zeros(self.nx)
        self.joint_weight_diag[:6] = robot.base_weight
        self.joint_weight_diag[6:nv] = robot.posture_velocity_weight + robot.posture_weight
        self.H0 = np.diag(self.joint_weight_diag)
        self.A_full = np.zeros((nv, self.nx))
        self.eye = {k: np.eye(k) for k in (3, 6)}
        self.offsets = {e.name: polytope_offset(self.polytopes[e.name].shape[0], 0.0, 0.0) for e in self.effectors}
        self.qp = proxsuite.proxqp.dense.QP(self.nx, self.n_eq, self.n_in, True)
        self.qp.settings.eps_abs = eps_abs
        self.qp.settings.eps_rel = 0.0
        self.qp.settings.max_iter = 1000
        self.qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self.initialised = False
        self.last_status = None
        self.last_iterations = 0
        self.base_residual = np.zeros(6)

    def build(self, state: RetargetingState, contacts: dict[str, ContactState],
              frozen: dict[str, pin.SE3], targets: dict[str, pin.SE3], q_ref: np.ndarray,
              kinematics_done: bool = False) -> None:
        """Fill H, g, A, b, C, l, u and the box bounds for one tick.

        With ``kinematics_done`` the caller has already run ``self.eq.update`` at ``state.q``.
        """
        robot, dt, nv = self.robot, self.dt, self.robot.nv
        rotations = {name: s.rotation for name, s in contacts.items()}
        active = np.array([contacts[e.name].in_contact for e in self.effectors])
        eq = self.eq
        if not kinematics_done:
            eq.update(state.q, state.wrenches, rotations, active)
        F = eq.residual
        A_full = self.A_full                                           # (nv, nx)
        A_full[:, :nv] = eq.d_residual_dq
        A_full[:, nv:] = eq.d_residual_dlambda
        A_j, F_j = A_full[6:], F[6:]
        H, g = self.H, self.g
        # (9f) step regularisation and (9c) reference posture
        np.copyto(H, self.H0)
        g.fill(0.0)
        posture_err = np.clip(q_ref[7:] - state.q[7:], -robot.posture_clamp, robot.posture_clamp)
        g[6:nv] = -robot.posture_weight * posture_err / dt
        # (9d) joint torques after the step: ‖F_j + dt A_j x‖²_W  →  ‖A_j x + F_j/dt‖²_W
        WA = robot.torque_weight[:, None] * A_j
        H += A_j.T @ WA
        g += WA.T @ (F_j / dt)
        A, b, C, l, u = self.A, self.b, self.C, self.l, self.u
        A.fill(0.0)
        C.fill(0.0)
        # (9g) floating-base equilibrium after the step
        A[:6] = A_full[:6]
        b[:6] = -F[:6] / dt
        self.base_residual[:] = F[:6]
        # (9j) torque limits at the predicted state
        C[:robot.n] = A_j
        l[:robot.n] = (-robot.torque_limit - F_j) / dt
        u[:robot.n] = (robot.torque_limit - F_j) / dt
        row = 6
        for e in self.effectors:
            s = contacts[e.name]
            sl = self.slices[e.name]
            col = slice(nv + sl.start, nv + sl.stop)
            J = eq.jacobians_world[e.name]
            placement = eq.placements[e.name]
            rs = self.row_slices[e.name]
            k = e.size
            if s.in_contact:
                # (9h) the contact stays at its frozen pose
                target = frozen[e.name]
                e_p = target.translation - placement.translation
                if e.kind == "plane":
                    A[row:row + 6, :nv] = J
                    b[row:row + 3] = e_p / dt
                    b[row + 3:row + 6] = rotation_error(target.rotation, placement.rotation) / dt
                else:
                    A[row:row + 3, :nv] = J[:3]
                    b[row:row + 3] = e_p / dt
                    # soft orientation of an enabled point contact
                    e_R = clamp_norm(rotation_error(target.rotation, placement.rotation), e.pose_clamp[1]) / dt
                    Ja = J[3:]
                    H[:nv, :nv] += e.pose_weight[1] * (Ja.T @ Ja)
                    g[:nv] -= e.pose_weight[1] * (Ja.T @ e_R)
                # (9e) wrench toward its target (regularisation, disabling or pushing)
                w = s.wrench_weight()
                lam = state.wrenches[sl]
                H[col, col] += w * self.eye[k]
                g[col] -= w * (s.wrench_target() - lam) / dt
                # (9k) polytope at the predicted wrench, (9m) rates
                P = self.polytopes[e.name]
                C[rs, col] = P
                c = self.offsets[e.name]
                c[0], c[1] = -s.f_min, s.f_max
                l[rs] = -(P @ lam + c) / dt
                u[rs] = np.inf
            else:
                # free effector: wrench rate pinned to zero, pose toward the processed target (9b)
                A[row:row + k, col] = self.eye[k]
                b[row:row + k] = 0.0
                l[rs], u[rs] = -1.0, 1.0
                self.l_box[col] = -e.rate_limits
                self.u_box[col] = e.rate_limits
                target = targets[e.name]
                err = np.concatenate([
                    clamp_norm(target.translation - placement.translation, e.pose_clamp[0]),
                    clamp_norm(rotation_error(target.rotation, placement.rotation), e.pose_clamp[1]),
                ]) / dt
                wv = np.repeat(e.pose_weight, 3)
                WJ = wv[:, None] * J
                H[:nv, :nv] += J.T @ WJ
                g[:nv] -= WJ.T @ err
            row += k
        # (9m) wrench rates, (9i, 9l) joint positions and velocities as box bounds on v
        qj = state.q[7:]
        self.l_box[:6], self.u_box[:6] = -np.inf, np.inf
        self.l_box[nv:], self.u_box[nv:] = -self.rate_limits, self.rate_limits
        self.l_box[6:nv] = np.minimum(np.maximum(-robot.velocity_limit, (robot.position_lower - qj) / dt), 0.0)
        self.u_box[6:nv] = np.maximum(np.minimum(robot.velocity_limit, (robot.position_upper - qj) / dt), 0.0)
        self._A_j, self._F_j = A_j, F_j

    def solve(self) -> np.ndarray:
        """Solve the built problem; raises :class:`SolverError` unless ProxSuite reports success."""
        qp = self.qp
        if not self.initialised:
            qp.init(self.H, self.g, self.A, self.b, self.C, self.l, self.u, self.l_box, self.u_box)
            self.initialised = True
        else:
            qp.update(H=self.H, g=self.g, A=self.A, b=self.b, C=self.C, l=self.l, u=self.u,
                      l_box=self.l_box, u_box=self.u_box, update_preconditioner=False)
        qp.solve()
        self.last_status = qp.results.info.status
        self.last_iterations = int(qp.results.info.iter)
        x = qp.results.x
        if self.last_status != SOLVED or not np.all(np.isfinite(x)):
            raise SolverError(f"retargeting QP: {self.last_status.name} after {self.last_iterations} iterations")
        return x.copy()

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
