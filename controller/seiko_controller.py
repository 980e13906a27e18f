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

from seiko_teleop.controller.dense_qp import DenseQP
from seiko_teleop.controller.equilibrium import EquilibriumModel
from seiko_teleop.controller.errors import SolverError
from seiko_teleop.controller.geometry import rotation_error
from seiko_teleop.controller.kernels import controller_qp_data
from seiko_teleop.controller.robot import Robot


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
        self._index = {e.name: i for i, e in enumerate(robot.effectors.values())}
        self.K_inv = 1.0 / self.K
        self.eq = EquilibriumModel(robot)
        self.n_eq = 6 + m
        self.n_in = 2 * n
        self.wrench_weight = np.concatenate([np.full(e.size, c.for_kind(e.kind).wrench_weight)
                                             for e in self.effectors])
        self.dense = DenseQP(self.nx, self.n_eq, self.n_in, box=False, eps_abs=eps_abs)
        d = self.dense
        self.H, self.g, self.A, self.b, self.C, self.l, self.u = d.H, d.g, d.A, d.b, d.C, d.l, d.u
        # step() buffers: A_j, the stacked cost rows S (n command rows + at most 6 per effector), w·S, z
        self.A_j = np.zeros((n, self.nx))
        self._S = np.zeros((n + 6 * len(self.effectors), self.nx))
        self._WS = np.zeros_like(self._S)
        self._z = np.zeros(len(self._S))
        self.weight_command = c.weight_command_rate + c.weight_command_offset * self.dt ** 2
        self._K_inv_col = self.K_inv[:, None]
        self._dt_K = self.dt * self.K
        self._neg_offset_max = -c.max_command_offset
        self._H_diag0 = np.concatenate([np.full(6, c.weight_base), np.zeros(nv - 6), self.wrench_weight])
        # writable views of diagonals: H, the K block of A_j (row i, column 6 + i), the same in C[n:]
        self._H_diag = self.H.reshape(-1)[::self.nx + 1]
        self._A_j_diag = self.A_j.reshape(-1)[6::self.nx + 1][:n]
        self._C_diag = self.C.reshape(-1)[n * self.nx + 6::self.nx + 1][:n]
        self._layout_key = None
        # inputs and outputs of the compiled assembly (controller/kernels.py)
        k = len(self.effectors)
        placements = [self.eq.placements[e.name] for e in self.effectors]   # live views of the model data
        self._positions = tuple([p.translation for p in placements])
        self._rotations = tuple([p.rotation for p in placements])
        self._mode = np.zeros(k, np.int64)
        self._kernel_layout = np.zeros((k, 3), np.int64)
        self._kernel_layout[:, 0] = [e.kind == "plane" for e in self.effectors]
        self._kernel_layout[:, 1] = [self.slices[e.name].start for e in self.effectors]
        self._w_dt = np.zeros((k, 6))
        self._target_p: list = list(self._positions)
        self._target_R: list = list(self._rotations)
        self._consts = np.zeros((3, n))
        self._consts[0], self._consts[1] = robot.position_lower, robot.position_upper
        self._consts[2, :3] = c.weight_command_rate, c.weight_command_offset, c.max_command_offset
        self._row_weights_flat = np.zeros(len(self._S))
        self._r, self._off = np.zeros(n), np.zeros(n)
        self._theta, self._tau = np.zeros(n), np.zeros(n)
        self._work = np.zeros((5, 3))
        self.qp = d.qp      # the ProxSuite object (settings, results)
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
              rotations: dict[str, np.ndarray], offset: np.ndarray | None = None) -> None:
        """Start from the retargeted state: ``q̃ = q^d``, ``λ̃ = λ^d``, ``δ = offset`` (default 0: the
        command θ = q^d_j + δ the robot is given now, for a bumpless start); then ``init`` solves the
        flexible equilibrium at that command."""
        self.q = np.array(q_desired, float)
        self.wrenches = np.array(wrenches, float)
        self.offset[:] = 0.0 if offset is None else offset
        self.wrench_rates[:] = 0.0
        self.rotations = {k: np.array(v) for k, v in rotations.items()}
        self.active = np.array(active, bool)
        self.wrenches[~np.repeat(self.active, [e.size for e in self.effectors])] = 0.0
        self.frozen = {}
        self._freeze_all()
        self.command = q_desired[7:] + self.offset
        self.dense.initialised = False      # cold start at the next step
        for _ in range(self.robot.control.init_iterations):
            self.init(q_desired)

    def _freeze_all(self) -> None:
        self._layout_key = None          # the contact rows of step() are rewritten from the new frozen poses
        self.eq.update(self.q, self.wrenches, self.rotations, self.active, derivatives=False)
        for i, e in enumerate(self.effectors):
            if self.active[i] and e.name not in self.frozen:
                self.frozen[e.name] = self.eq.placements[e.name].copy()

    def set_contacts(self, active: np.ndarray, rotations: dict[str, np.ndarray], q_desired: np.ndarray) -> bool:
        """Mirror the retargeting's contact set; a new contact freezes its *flexible* pose.

        Returns True when the set changed (then the flexible state is re-initialised).
        """
        active = np.asarray(active, bool)
        if active.shape == self.active.shape and active.tobytes() == self.active.tobytes():
            return False
        active = active.copy()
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

    def static_stiffness(self) -> np.ndarray:
        """Eigenvalues (ascending) of the flexible equilibrium's stiffness on the contact manifold.

        ``H = ∂G/∂q̃`` (gravity, the contact-wrench term at λ̃ and the joint springs ``S K Sᵀ``) reduced
        to ``Zᵀ H Z``, ``Z`` an orthonormal basis of the enabled contacts' Jacobian null space
        (Pinocchio tangent coordinates: m and rad; symmetrised). A negative eigenvalue means the
        posture is statically unstable on the servos at the current command: with fixed commands it
        falls, and the wrench loop (10) is far too slow to hold it. The count of negative eigenvalues
        does not depend on the coordinates (Sylvester's law of inertia); their size does."""
        nv, eq = self.nv, self.eq
        eq.update(self.q, self.wrenches, self.rotations, self.active)
        H = eq.d_residual_dq.copy()
        H[6:, 6:] += np.diag(self.K)
        rows = [eq.jacobians_world[e.name][:e.size] for i, e in enumerate(self.effectors) if self.active[i]]
        if rows:
            J = np.vstack(rows)
            _, s, vt = np.linalg.svd(J)
            rank = int(np.count_nonzero(s > 1e-10 * max(s[0], 1.0)))
            Z = vt[rank:].T
        else:
            Z = np.eye(nv)
        Hr = Z.T @ H @ Z
        return np.linalg.eigvalsh(0.5 * (Hr + Hr.T))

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
    def _set_layout(self, free_targets: dict[str, pin.SE3]) -> None:
        """Write the parts of (11) that depend only on the contact set and on which free effectors
        have a target; :meth:`step` calls it when either changed (and after ``_freeze_all``).

        - (11g): the rows of a free effector say ``λ̃̇_k = 0`` (identity block, b = 0); those of an
          enabled one are rewritten every tick (Jacobian rows, pose error).
        - The stacked cost rows ``S`` of :meth:`step`: the n command rows, then per free effector with a
          target its world Jacobian rows (3 for a point: position only; 6 for a plane), with weights.
        """
        nv, n, dt = self.nv, self.n, self.dt
        c = self.robot.control
        A, b = self.A[6:], self.b[6:]
        A.fill(0.0)
        b.fill(0.0)
        self._contacts_on, self._free_rows = [], []
        weights = [np.full(n, self.weight_command)]
        row = n
        for i, e in enumerate(self.effectors):
            sl = self.slices[e.name]
            plane = e.kind == "plane"
            pose = self.eq.placements[e.name]          # a live view into the model data
            if self.active[i]:
                frozen = self.frozen[e.name]
                # name, rows of (11g) in A[6:] / b[6:], is a plane, frozen pose, live views of the pose
                self._contacts_on.append((e.name, sl, plane, frozen.translation.copy(), frozen.rotation.copy(),
                                          pose.translation, pose.rotation))
                continue
            A[sl, nv + sl.start:nv + sl.stop] = np.eye(e.size)
            if e.name in free_targets:
                kc = c.for_kind(e.kind)
                w = np.repeat(kc.pose_weight, 3) if plane else np.full(3, kc.pose_weight[0])
                rows = slice(row, row + w.size)
                # name, rows of S and z, is a plane, −w/dt per row (z = −w e/dt), live views of the pose
                self._free_rows.append((e.name, rows, plane, -w / dt, pose.translation, pose.rotation))
                weights.append(w)
                row += w.size
        self._rows = row
        self._S[n:].fill(0.0)
        self._row_weights = np.concatenate(weights)[:, None]
        self._row_weights_flat[:row] = self._row_weights[:, 0]
        self._mode.fill(0)
        self._target_p, self._target_R = list(self._positions), list(self._rotations)
        for name, _, _, p_frozen, R_frozen, _, _ in self._contacts_on:
            i = self._index[name]
            self._mode[i] = 2
            self._target_p[i], self._target_R[i] = p_frozen, np.asfortranarray(R_frozen)
        for name, rows, _, w_dt, _, _ in self._free_rows:
            i = self._index[name]
            self._mode[i] = 1
            self._kernel_layout[i, 2] = rows.start
            self._w_dt[i, :w_dt.size] = w_dt
        self._free_components = ~np.repeat(self.active, [e.size for e in self.effectors])
        self._layout_key = (self.active.tobytes(), tuple(free_targets))
        self.dense.refresh_preconditioner()      # the problem's structure changed

    def step(self, q_desired: np.ndarray, target_rates: np.ndarray, free_targets: dict[str, pin.SE3],
             torque_bound: np.ndarray, integrate: bool = True) -> np.ndarray:
        """Solve (11) and integrate; returns the joint command ``θcmd`` (n,) rad.

        ``target_rates``: the feedback-law wrench rates Δλ_effort/dt (m,). ``free_targets``: the
        retargeted poses of free effectors. ``torque_bound``: τ̃max (n,) N·m. Raises
        :class:`SolverError` (state unchanged) when the QP fails.

        Cost ``½ xᵀ H x + gᵀ x`` over ``x = [ṽ, λ̃̇]`` from the stacked rows ``S = [M; J_free]`` with
        row weights ``w`` and the weighted right-hand sides ``z``:

            H = Sᵀ diag(w) S + diag(w_base I₆, 0, W),        g = Sᵀ z − [0; W Δλ_effort/dt],
            w = [w_rate + w_offset dt²;  w_pose],           z = [w_rate r + w_offset dt (δ + dt r);  −w_pose e/dt],

        which is (11e) ``w_rate ‖M x + r‖²`` plus (11d) ``w_offset ‖δ + dt (M x + r)‖²`` (the same rows
        M), (11c) ``w_pose ‖J ṽ − e/dt‖²`` per free effector (e: position and, for planes, rotation
        error to the retargeted pose) and (11b) ``‖λ̃̇ − Δλ_effort/dt‖²_W``; ``w_base ‖ṽ_base‖²``.
        """
        robot, dt, nv, n = self.robot, self.dt, self.nv, self.n
        c = robot.control
        eq = self.eq
        eq.update(self.q, self.wrenches, self.rotations, self.active)
        if self._layout_key != (self.active.tobytes(), tuple(free_targets)):
            self._set_layout(free_targets)
        target_p, target_R = self._target_p, self._target_R
        for name, _, _, _, _, _ in self._free_rows:             # (11c) free effectors on X^d
            target = free_targets[name]
            i = self._index[name]
            target_p[i], target_R[i] = target.translation, target.rotation
        controller_qp_data(dt, self.K, self.K_inv, q_desired, self.offset, self.q, eq.residual, eq.d_residual_dq,
                           eq.d_residual_dlambda.T, target_rates, torque_bound, self.wrench_weight, self._H_diag0,
                           self._row_weights_flat, tuple(eq.jacobians_world.values()), self._positions,
                           self._rotations, tuple(target_p), tuple(target_R), self._mode, self._kernel_layout,
                           self._w_dt, self._consts, self.A_j, self._S, self._WS, self._z, self.H, self.g,
                           self.A, self.b, self.C, self.l, self.u, self._r, self._off, self._theta, self._tau,
                           self._work)
        M, r = self._S[:n], self._r
        dq = self.dense
        dq.solve()                       # warm; once cold if that fails
        self.last_iterations = dq.iterations
        x = dq.x
        if not dq.result_ok():
            dq.initialised = False
            self.last_status = dq.status.name
            raise SolverError(dq.failure("controller QP", self.last_iterations))
        self.last_status = "solved"
        v, lam_dot = x[:nv], x[nv:].copy()
        lam_dot[self._free_components] = 0.0
        self.wrench_rates = lam_dot
        if integrate:
            delta_dot = M @ x + r
            self.q = pin.integrate(robot.model, self.q, v * dt)
            self.wrenches = self.wrenches + dt * lam_dot
            # δ ← clip(δ + dt δ̇) to ±δmax, then to the position limits around q^d_j
            offset = self.offset + dt * delta_dot
            np.minimum(np.maximum(offset, self._neg_offset_max, out=offset), c.max_command_offset, out=offset)
            np.maximum(offset, robot.position_lower - q_desired[7:], out=offset)
            np.minimum(offset, robot.position_upper - q_desired[7:], out=offset)
            self.offset = offset
        self.command = q_desired[7:] + self.offset
        self.torques = self.K * (self.command - self.q[7:])
        return self.command
