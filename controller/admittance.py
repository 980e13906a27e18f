"""Admittance laws: the free-effector admittance (paper eq. 14) and the baseline (supplement eqs. 15–16).

- :func:`free_effector_twist`: a free (disabled) effector yields along the external wrench it
  measures (deadband, gain, norm clamp); the twist enters command processing (eq. 8).
- :class:`EffectorAdmittance`: the "effector admittance" baseline SEIKO is compared with. Every
  effector's retargeted pose is offset by ``Δr``, driven by the wrench error and a return spring,
  ``Δr ← Δr + dt (K_f (λ̃_read − λ^d) − K_s Δr)``, and an IK turns the offset poses into joint
  commands. It moves effectors inside the contact null space but cannot shift the CoM on purpose.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from seiko_teleop.controller.geometry import clamp_norm, norm, rotate_world, rotation_error
from seiko_teleop.controller.robot import ContactControlConfig, Robot


def deadband(x: np.ndarray, width: float) -> np.ndarray:
    """Continuous norm deadband ``(‖x‖ − w) x/‖x‖`` (zero inside the band)."""
    n = norm(x)
    return np.zeros_like(x) if n <= width else x * ((n - width) / n)


def _yield(x: np.ndarray, width: float, gain: float, radius: float, out: np.ndarray) -> None:
    """``out ← clamp_norm(gain · deadband(x, width), radius)``; ``out`` is left at zero inside the band."""
    n = norm(x)
    if n > width:
        out[:] = clamp_norm(gain * (x * ((n - width) / n)), radius)


def free_effector_twist(cfg: ContactControlConfig, force_world: np.ndarray,
                        torque_world: np.ndarray | None = None) -> np.ndarray:
    """World twist ``[v, ω]`` (m/s, rad/s) of eq. (14) for a measured external wrench on a free effector:
    ``v = clamp(K_f deadband(f, w_f), v_max)``, ``ω`` likewise from the torque (N, N·m in; world frame)."""
    twist = np.zeros(6)
    _yield(force_world, cfg.admittance_deadband[0], cfg.admittance_gain[0], cfg.admittance_max[0], twist[:3])
    if torque_world is not None and cfg.admittance_gain[1] > 0:
        _yield(torque_world, cfg.admittance_deadband[1], cfg.admittance_gain[1], cfg.admittance_max[1], twist[3:])
    return twist


class EffectorAdmittance:
    """The effector-admittance baseline: pose offsets from wrench errors, then an IK (eqs. 15–16)."""

    def __init__(self, robot: Robot, pose_weight: tuple[float, float] = (1e3, 1e2), posture_weight: float = 1e-2,
                 damping: float = 1e-6):
        self.robot = robot
        self.dt = robot.dt
        self.data = robot.model.createData()
        self.slices = robot.wrench_slices()
        self.pose_weight = pose_weight
        self.posture_weight = posture_weight
        self.damping = damping
        self.offsets_p = {n: np.zeros(3) for n in robot.effectors}
        self.offsets_R = {n: np.zeros(3) for n in robot.effectors}
        self.q = robot.q_default.copy()

    def reset(self, q_desired: np.ndarray) -> None:
        """Zero every offset and start the IK at the retargeted posture."""
        for n in self.robot.effectors:
            self.offsets_p[n][:] = 0.0
            self.offsets_R[n][:] = 0.0
        self.q = np.array(q_desired, float)

    def step(self, q_desired: np.ndarray, desired_poses: dict[str, pin.SE3], wrench_desired: np.ndarray,
             wrench_filtered: np.ndarray, in_contact: dict[str, bool], rotations: dict[str, np.ndarray]) -> np.ndarray:
        """Advance the offsets one tick and return the joint command θ (n,) rad from one IK step."""
        robot, dt = self.robot, self.dt
        model, data = robot.model, self.data
        pin.computeJointJacobians(model, data, self.q)
        pin.updateFramePlacements(model, data)
        nv = robot.nv
        H = np.zeros((nv, nv))
        g = np.zeros(nv)
        for name, e in robot.effectors.items():
            kc = robot.control.for_kind(e.kind)
            sl = self.slices[name]
            err = wrench_filtered[sl] - wrench_desired[sl] if in_contact[name] else np.zeros(e.size)
            Xd = desired_poses[name]
            if e.kind == "plane":
                R = Xd.rotation
                rate_p = kc.baseline_gain[0] * (R @ err[:3])
                rate_R = kc.baseline_gain[1] * (R @ err[3:])
            else:
                rate_p = kc.baseline_gain[0] * (rotations[name] @ err)
                rate_R = np.zeros(3)
            self.offsets_p[name] += dt * (rate_p - kc.baseline_spring * self.offsets_p[name])
            self.offsets_R[name] += dt * (rate_R - kc.baseline_spring * self.offsets_R[name])
            target_p = Xd.translation + self.offsets_p[name]
            target_R = rotate_world(Xd.rotation, self.offsets_R[name])
            fid = robot.frame_ids[name]
            J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            pose = data.oMf[fid]
            e6 = np.concatenate([target_p - pose.translation, rotation_error(target_R, pose.rotation)])
            w = np.repeat(self.pose_weight, 3)
            if e.kind == "point":
                w[3:] *= 1e-3
            H += J.T @ (w[:, None] * J)
            g += J.T @ (w * e6)
        H[6:, 6:] += self.posture_weight * np.eye(robot.n)
        g[6:] += self.posture_weight * (q_desired[7:] - self.q[7:])
        H += self.damping * np.eye(nv)
        dq = np.linalg.solve(H, g)
        self.q = pin.integrate(model, self.q, dq)
        self.q[7:] = np.clip(self.q[7:], robot.position_lower, robot.position_upper)
        return self.q[7:].copy()
