"""Static postures and the joint commands that hold them, computed with Pinocchio only.

An independent yardstick for the simulator (tests, scenarios): a small damped Gauss-Newton IK
(:func:`solve_posture`) and the flexible-joint commands ``θ = q + K⁻¹ τ`` with ``τ`` the joint rows
of ``g(q) − Σ J_kᵀ λ_k`` (:func:`hold_commands`), the supporting wrenches λ solved from the base rows.
None of it uses the controller's QPs or MuJoCo.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from seiko_teleop.controller.equilibrium import static_residual

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
LOCAL = pin.ReferenceFrame.LOCAL


def solve_posture(robot, q0: np.ndarray, frame_targets: dict[str, pin.SE3], com_xy: np.ndarray | None = None,
                  base_upright: bool = True, iterations: int = 100, tol: float = 1e-10) -> np.ndarray:
    """A posture near ``q0`` with each frame at its target pose (m, rad), the CoM's x, y at ``com_xy``
    and the base upright. Damped Gauss-Newton on all tasks at once, joint limits clamped."""
    model, data = robot.model, robot.model.createData()
    q = np.array(q0, float)
    lower, upper = robot.position_lower, robot.position_upper
    for _ in range(iterations):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        rows, errs = [], []
        for name, target in frame_targets.items():
            fid = model.getFrameId(name)
            M = data.oMf[fid]
            J = pin.getFrameJacobian(model, data, fid, LWA)
            rows.append(J)
            errs.append(np.concatenate([target.translation - M.translation,
                                        pin.log3(target.rotation @ M.rotation.T)]))
        if com_xy is not None:
            c = pin.centerOfMass(model, data, q)
            rows.append(pin.jacobianCenterOfMass(model, data, q)[:2])
            errs.append(np.asarray(com_xy, float) - c[:2])
        if base_upright:
            R = data.oMi[1].rotation
            rows.append(np.hstack([np.zeros((3, 3)), R, np.zeros((3, model.nv - 6))]))
            errs.append(pin.log3(R.T)[:] * 1.0)
        A, e = np.vstack(rows), np.concatenate(errs)
        if np.linalg.norm(e) < tol:
            break
        dv = np.linalg.solve(A.T @ A + 1e-8 * np.eye(model.nv), A.T @ e)
        q = pin.integrate(model, q, dv)
        q[7:] = np.clip(q[7:], lower, upper)
    return q


def one_foot_posture(robot, support: str, lift: float, q0: np.ndarray | None = None,
                     shift_only: bool = False) -> np.ndarray:
    """Standing on ``support`` (a plane effector), the CoM above its sole centre, the other plane
    effectors raised by ``lift`` m (level); ``shift_only`` keeps them on the floor (CoM shifted)."""
    q0 = robot.q_default if q0 is None else q0
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    targets = {}
    for e in robot.effectors.values():
        if e.kind != "plane":
            continue
        M = data.oMf[robot.frame_ids[e.name]].copy()
        if e.name != support and not shift_only:
            M.translation = M.translation + np.array([0.0, 0.0, lift])
        targets[e.frame] = M
    com_xy = data.oMf[robot.frame_ids[support]].translation[:2]
    return solve_posture(robot, q0, targets, com_xy=com_xy)


def support_wrenches(robot, q: np.ndarray, supports: list[str]) -> np.ndarray:
    """Stacked wrenches (robot effector order) that balance gravity at ``q`` with the plane
    effectors ``supports``: the least-norm solution of the six base rows (exact for one foot)."""
    slices = robot.wrench_slices()
    m = robot.wrench_size
    active = np.array([e.name in supports for e in robot.effectors.values()])
    g = static_residual(robot, q, np.zeros(m), {}, active)
    cols = []
    for name in supports:
        for i in range(6):
            w = np.zeros(m)
            w[slices[name].start + i] = 1.0
            cols.append(g - static_residual(robot, q, w, {}, active))   # = J_kᵀ e_i
    JT = np.column_stack(cols)
    x = np.linalg.lstsq(JT[:6], g[:6], rcond=None)[0]
    lam = np.zeros(m)
    k = 0
    for name in supports:
        lam[slices[name]] = x[k:k + 6]
        k += 6
    return lam


def hold_commands(robot, q: np.ndarray, supports: list[str], stiffness_scale: float = 1.0) -> np.ndarray:
    """Joint commands θ (n,) that hold posture ``q`` on flexible joints: ``θ = q + τ / K``."""
    lam = support_wrenches(robot, q, supports)
    active = np.array([e.name in supports for e in robot.effectors.values()])
    tau = static_residual(robot, q, lam, {}, active)[6:]
    return q[7:] + tau / (robot.stiffness * stiffness_scale)
