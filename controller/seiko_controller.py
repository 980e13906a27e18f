"""SEIKO Controller (paper eqs. 4–7, 10–12): joint-command corrections from the flexibility model.

The robot is modelled as rigid links with one linear spring per joint, ``τ = K (θcmd − q_j)``. The
controller integrates a predicted flexible state — posture ``q̃`` (nq), contact wrenches ``λ̃`` (m),
command offset ``δ`` (n) with ``θcmd = q^d_j + δ`` — that satisfies the flexible equilibrium

    G(q̃, λ̃, θ) = g(q̃) − Σ J_kᵀ λ̃_k − S K (θ − q̃_j) = 0.

Each tick one QP over ``x = [ṽ (nv), λ̃̇ (m)]`` (rates) linearises ``G`` over one step; its base rows
are an equality (11f) and its joint rows give the command rate ``δ̇ = K⁻¹ (A_j x + G_j/dt)`` (eq. 7),
so ``Δθcmd`` is never a variable. Costs: wrench-rate tracking of the feedback law (11b), free
effectors on their retargeted pose (11c), command offset (11d) and command rate (11e). Constraints:
enabled contacts fixed (11g), command position and offset limits (11h), torques within the adapted
bound (11i). The measured state never overwrites ``q̃``: sensors act only through the target rates
(10) and the torque bound (12).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import proxsuite

from controller.equilibrium import EquilibriumModel
from controller.errors import SolverError
from controller.geometry import rotation_error
from controller.robot import Robot

SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED


class SeikoController:
    """The flexible-state QP, its integration and the static re-initialisation (``init``)."""

    def __init__(self, robot: Robot, eps_abs: float = 1e-6):
        self.robot = robot
        self.dt = robot.dt
        c = robot.control
        nv, m, n = robot.nv, robot.wrench_size, robot.n
        self.nv, self.m, self.n = nv, m, n
        self.nx = nv + m
        self.slices = robot.wrench_slices()
        self.effectors = list(robot.effectors.values())
        self.K = robot.stiffness.copy()
        self.K_inv = 1.0 / self.K
        self.eq = EquilibriumModel(robot)
        self.n_eq = 6 + m
        self.n_in = 2 * n
        self.wrench_weight = np.concatenate([np.full(e.size, c.for_kind(e.kind).wrench_weight)
                                             for e in self.effectors])
        self.H = np.zeros((self.nx, self.nx))
        self.g = np.zeros(self.nx)
        self.A = np.zeros((self.n_eq, self.nx))
        self.b = np.zeros(self.n_eq)
        self.C = np.zeros((self.n_in, self.nx))
        self.l = np.zeros(self.n_in)
        self.u = np.zeros(self.n_in)
        self.A_full = np.zeros((nv, self.nx))
        self.qp = proxsuite.proxqp.dense.QP(self.nx, self.n_eq, self.n_in, False)
        self.qp.settings.eps_abs = eps_abs
        self.qp.settings.eps_rel = 0.0
        self.qp.settings.max_iter = 1000
        self.qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self.initialised = False
        # state
        self.q = robot.q_default.copy()
        self.wrenches = np.zeros(m)
        self.offset = np.zeros(n)
        self.command = robot.q_default[7:].copy()
        self.torques = np.zeros(n)
        self.wrench_rates = np.zeros(m)
        self.frozen: dict[str, pin.SE3] = {}
        self.active = np.zeros(len(self.effectors), bool)
        self.rotations = {e.name: np.eye(3) for e in self.effectors}
        self.last_iterations = 0
        self.last_status = "reset"

    # --- state --------------------------------------------------------------------------------
    def reset(self, q_desired: np.ndarray, wrenches: np.ndarray, active: np.ndarray,
              rotations: dict[str, np.ndarray]) -> None:
        """Start from the retargeted state: ``q̃ = q^d``, ``λ̃ = λ^d``, ``δ = 0``; then ``init``."""
        self.q = np.array(q_desired, float)
        self.wrenches = np.array(wrenches, float)
        self.offset[:] = 0.0
        self.wrench_rates[:] = 0.0
        self.rotations = {k: np.array(v) for k, v in rotations.items()}
        self.active = np.array(active, bool)
        self.wrenches[~np.repeat(self.active, [e.size for e in self.effectors])] = 0.0
        self.frozen = {}
        self._freeze_all()
        self.command = q_desired[7:].copy()
        self.initialised = False
        for _ in range(self.robot.control.init_iterations):
            self.init(q_desired)

    def _freeze_all(self) -> None:
        self.eq.update(self.q, self.wrenches, self.rotations, self.active, derivatives=False)
        for i, e in enumerate(self.effectors):
            if self.active[i] and e.name not in self.frozen:
                self.frozen[e.name] = self.eq.placements[e.name].copy()

    def set_contacts(self, active: np.ndarray, rotations: dict[str, np.ndarray], q_desired: np.ndarray) -> bool:
        """Mirror the retargeting's contact set; a new contact freezes its *flexible* pose.

        Returns True when the set changed (then the flexible state is re-initialised).
        """
        active = np.array(active, bool)
        if np.array_equal(active, self.active):
            return False
        for i, e in enumerate(self.effectors):
            if not active[i]:
                self.frozen.pop(e.name, None)
                self.wrenches[self.slices[e.name]] = 0.0
            self.rotations[e.name] = np.array(rotations[e.name])
        self.active = active
        self._freeze_all()
        for _ in range(self.robot.control.init_iterations):
            self.init(q_desired)
        return True

    # --- static re-initialisation ---------------------------------------------------------------
    def init(self, q_desired: np.ndarray) -> None:
        """One Newton step on the flexible equilibrium with the command ``θ = q^d_j + δ`` fixed.

        All nv equilibrium rows plus one row per wrench component (enabled contacts stay put, free
        ones keep a zero wrench) make a square system in ``[Δq̃, Δλ̃]``: the joint springs alone fix
        the wrench distribution of the closed chain, so no cost is needed. Updates ``q̃``, ``λ̃``, ``τ``.
        """
        robot, nv = self.robot, self.nv
        theta = q_desired[7:] + self.offset
        A, b = self._flexible_system(theta)
        try:
            x = np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            raise SolverError("controller init: the flexible equilibrium is singular (no support?)") from None
        if not np.all(np.isfinite(x)):
            raise SolverError("controller init: non-finite step")
        self.q = pin.integrate(robot.model, self.q, x[:nv])
        self.wrenches += x[nv:]
        self.torques = self.K * (theta - self.q[7:])
        self.command = theta

    def _flexible_system(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The square Newton system ``A [Δq̃; Δλ̃] = b`` of the flexible equilibrium at command θ."""
        nv, m = self.nv, self.m
        eq = self.eq
        eq.update(self.q, self.wrenches, self.rotations, self.active)
        G = eq.residual.copy()
        G[6:] -= self.K * (theta - self.q[7:])
        A = np.zeros((nv + m, self.nx))
        b = np.zeros(nv + m)
        A[:nv, :nv] = eq.d_residual_dq
        A[6:nv, 6:nv] += np.diag(self.K)
        A[:nv, nv:] = eq.d_residual_dlambda
        b[:nv] = -G
        self._contact_rows(A[nv:], b[nv:], dt=1.0)
        return A, b

    def predict_wrench_change(self, delta_theta: np.ndarray) -> np.ndarray:
        """Δλ̃ (m,) the flexibility model predicts for a small command change Δθ (n,) at the current
        flexible state, contacts held fixed: ``A [Δq; Δλ] = [S K Δθ; 0]`` (paper eq. 5)."""
        A, _ = self._flexible_system(self.command)
        rhs = np.zeros(self.nv + self.m)
        rhs[6:self.nv] = self.K * delta_theta
        return np.linalg.solve(A, rhs)[self.nv:]

    def _contact_rows(self, A: np.ndarray, b: np.ndarray, dt: float) -> None:
        """Rows keeping enabled contacts at their frozen pose; free contacts' wrench change = 0."""
        nv, eq = self.nv, self.eq
        for i, e in enumerate(self.effectors):
            sl = self.slices[e.name]
            rows = slice(sl.start, sl.stop)
            if self.active[i]:
                J = eq.jacobians_world[e.name]
                pose, target = eq.placements[e.name], self.frozen[e.name]
                A[rows, :nv] = J[:e.size]
                b[sl.start:sl.start + 3] = (target.translation - pose.translation) / dt
                if e.kind == "plane":
                    b[sl.start + 3:sl.stop] = rotation_error(target.rotation, pose.rotation) / dt
            else:
                A[rows, nv + sl.start:nv + sl.stop] = np.eye(e.size)
                b[rows] = 0.0

    # --- one tick -------------------------------------------------------------------------------
    def step(self, q_desired: np.ndarray, target_rates: np.ndarray, free_targets: dict[str, pin.SE3],
             torque_bound: np.ndarray, integrate: bool = True) -> np.ndarray:
        """Solve (11) and integrate; returns the joint command ``θcmd`` (n,) rad.

        ``target_rates``: the feedback-law wrench rates Δλ_effort/dt (m,). ``free_targets``: the
        retargeted poses of free effectors. ``torque_bound``: τ̃max (n,) N·m. Raises
        :class:`SolverError` (state unchanged) when the QP fails.
        """
        robot, dt, nv, n = self.robot, self.dt, self.nv, self.n
        c = robot.control
        theta = q_desired[7:] + self.offset
        eq = self.eq
        eq.update(self.q, self.wrenches, self.rotations, self.active)
        G = eq.residual.copy()
        tau = self.K * (theta - self.q[7:])
        G[6:] -= tau
        A_full = self.A_full
        A_full[:, :nv] = eq.d_residual_dq
        A_full[6:, 6:nv] += np.diag(self.K)
        A_full[:, nv:] = eq.d_residual_dlambda
        A_j, G_j = A_full[6:], G[6:]
        # δ̇ = M x + r  (eq. 7)
        M = self.K_inv[:, None] * A_j
        r = self.K_inv * G_j / dt
        H, g = self.H, self.g
        H.fill(0.0)
        g.fill(0.0)
        H[:6, :6] += c.weight_base * np.eye(6)
        W = self.wrench_weight
        H[nv:, nv:] += np.diag(W)                              # (11b)
        g[nv:] -= W * target_rates
        H += c.weight_command_rate * (M.T @ M)                 # (11e) ‖δ̇‖²
        g += c.weight_command_rate * (M.T @ r)
        off = self.offset + dt * r                             # (11d) ‖δ + dt δ̇‖²
        H += c.weight_command_offset * dt * dt * (M.T @ M)
        g += c.weight_command_offset * dt * (M.T @ off)
        for i, e in enumerate(self.effectors):                 # (11c) free effectors on X^d
            if self.active[i] or e.name not in free_targets:
                continue
            kc = c.for_kind(e.kind)
            J = eq.jacobians_world[e.name]
            pose, target = eq.placements[e.name], free_targets[e.name]
            err = np.concatenate([target.translation - pose.translation,
                                  rotation_error(target.rotation, pose.rotation)]) / dt
            w = np.repeat(kc.pose_weight, 3) if e.kind == "plane" else np.array([kc.pose_weight[0]] * 3 + [0.0] * 3)
            WJ = w[:, None] * J
            H[:nv, :nv] += J.T @ WJ
            g[:nv] -= WJ.T @ err
        A, b = self.A, self.b
        A.fill(0.0)
        A[:6] = A_full[:6]                                     # (11f)
        b[:6] = -G[:6] / dt
        self._contact_rows(A[6:], b[6:], dt)                   # (11g)
        # (11h) command limits on θ + dt δ̇ and |δ + dt δ̇| ≤ δmax, both bounds on dt·M x
        C, l, u = self.C, self.l, self.u
        C[:n] = dt * M
        base = theta + dt * r
        l[:n] = np.maximum(robot.position_lower - base, -c.max_command_offset - off)
        u[:n] = np.minimum(robot.position_upper - base, c.max_command_offset - off)
        np.minimum(l[:n], u[:n], out=l[:n])
        # (11i) τ⁺ = τ + G_j + dt (A_j x − K ṽ_j) within ±τ̃max
        C[n:] = dt * A_j
        C[n:, 6:nv] -= dt * np.diag(self.K)
        l[n:] = -torque_bound - tau - G_j
        u[n:] = torque_bound - tau - G_j
        np.minimum(l[n:], u[n:], out=l[n:])
        qp = self.qp
        if not self.initialised:
            qp.init(H, g, A, b, C, l, u)
            self.initialised = True
        else:
            qp.update(H=H, g=g, A=A, b=b, C=C, l=l, u=u, update_preconditioner=False)
        qp.solve()
        status = qp.results.info.status
        self.last_iterations = int(qp.results.info.iter)
        if status != SOLVED:     # a warm start can misreport infeasibility: retry once cold
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            qp.init(H, g, A, b, C, l, u)
            qp.solve()
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            status = qp.results.info.status
            self.last_iterations += int(qp.results.info.iter)
        x = qp.results.x
        if status != SOLVED or not np.all(np.isfinite(x)):
            self.initialised = False
            self.last_status = status.name
            raise SolverError(f"controller QP: {status.name} after {self.last_iterations} iterations")
        self.last_status = "solved"
        v, lam_dot = x[:nv], x[nv:].copy()
        delta_dot = M @ x + r
        for i, e in enumerate(self.effectors):
            if not self.active[i]:
                lam_dot[self.slices[e.name]] = 0.0
        self.wrench_rates = lam_dot
        if integrate:
            self.q = pin.integrate(robot.model, self.q, v * dt)
            self.wrenches = self.wrenches + dt * lam_dot
            self.offset = np.clip(self.offset + dt * delta_dot, -c.max_command_offset, c.max_command_offset)
            self.offset = np.clip(self.offset, robot.position_lower - q_desired[7:],
                                  robot.position_upper - q_desired[7:])
        self.command = q_desired[7:] + self.offset
        self.torques = self.K * (self.command - self.q[7:])
        return self.command
