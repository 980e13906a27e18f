"""A point contact's force estimated from measured joint torques (reference implementation §5.3
step 3: a hand without a force sensor; its force comes from 4 arm joint torques).

Quasi-static balance of the chosen joints j (rows of the joint-space equilibrium, no inertia):
``τ_j + J_jᵀ f = g_j(q)``, so ``J_jᵀ f = g_j(q) − τ_j`` solved in least squares for ``f``:

- ``f`` (N, 3): the force of the environment on the effector, at the effector frame's origin, in
  that frame (the same convention as a hand F/T reading, docs/conventions.md);
- ``J_j`` (3 × |j|): the linear rows of the effector frame's LOCAL Jacobian, columns of the joints;
- ``g_j`` (N·m): the generalised gravity of the model at the measured configuration ``q``
  (base orientation from the IMU, measured joint positions): model errors (mass, CoM) go straight
  into the estimate, as on the robot;
- ``τ_j`` (N·m): the measured joint torques (the actuator's torque along each joint axis).

At least 3 joints whose Jacobian columns span 3-D are needed (the reference uses arm joints 1–4).

Selected per effector in the robot config (``[[effectors]]``): ``force_source = "joint_torques"``
(default ``"ft"``: the wrist F/T reading) and ``force_joints = [joint names]``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from seiko_teleop.controller.robot import Robot, RobotConfigError

LOCAL = pin.ReferenceFrame.LOCAL


class JointTorqueForce:
    """Least-squares force of one point effector from the torques of ``joints`` (see the module)."""

    def __init__(self, robot: Robot, effector: str, joints: list[str]):
        e = robot.effector(effector)
        where = f"effectors[{effector}].force_joints"
        if e.kind != "point":
            raise RobotConfigError(f"effectors[{effector}].force_source: joint_torques needs a point effector")
        if len(joints) < 3 or len(set(joints)) != len(joints):
            raise RobotConfigError(f"{where}: needs at least 3 distinct joints (3 force components)")
        unknown = [j for j in joints if j not in robot.joint_names]
        if unknown:
            raise RobotConfigError(f"{where}: unknown joint(s) {unknown}")
        model = robot.model
        self.model, self.data = model, model.createData()
        self.frame = robot.frame_ids[effector]
        self.index = np.array([robot.joint_names.index(j) for j in joints])   # in the (n,) joint arrays
        self.columns = self.index + 6                                        # in v (nv,)
        supports = set(model.supports[model.frames[self.frame].parentJoint])
        outside = [j for j in joints if model.getJointId(j) not in supports]
        if outside:
            raise RobotConfigError(f"{where}: {outside} do not move {e.frame!r}")

    def estimate(self, q: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """``f`` (3,) N in the effector frame, from the configuration ``q`` (nq) and torques ``tau`` (n,) N·m."""
        model, data = self.model, self.data
        g = pin.computeGeneralizedGravity(model, data, q)
        J = pin.computeFrameJacobian(model, data, q, self.frame, LOCAL)[:3, self.columns]
        rhs = g[self.columns] - tau[self.index]
        return np.linalg.lstsq(J.T, rhs, rcond=None)[0]


def torque_force_estimators(robot: Robot) -> dict[str, JointTorqueForce]:
    """The effectors whose config says ``force_source = "joint_torques"``, with their estimator
    (``force_source`` / ``force_joints`` are checked when the config is read: controller/robot_config.py)."""
    return {e.name: JointTorqueForce(robot, e.name, list(e.force_joints))
            for e in robot.effectors.values() if e.force_source == "joint_torques"}
