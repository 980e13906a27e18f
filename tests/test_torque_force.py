"""controller.torque_force alone (no simulator): the least-squares hand force recovers the force an
independent RNEA put on the hand, exactly when the torques are exact, and its constructor refuses
joint sets that cannot see a 3-D force, naming the field. (Against MuJoCo's contact force on a
static push: tests/test_plant_hand_force.py.)"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop.controller.robot import RobotConfigError, load_robot
from seiko_teleop.controller.torque_force import JointTorqueForce

ARM4 = [f"arm_right_{i}_joint" for i in range(1, 5)]      # the reference's 4 joints (ball hand)
HAND = "right_hand"


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def joint_torques_holding(robot, q, hand, f_hand) -> np.ndarray:
    """Joint torques (n,) N·m that hold ``q`` at rest with the force ``f_hand`` (N, hand frame) on the
    hand: RNEA at zero velocity and acceleration with the force on the hand's parent joint."""
    model, data = robot.model, robot.model.createData()
    fid = robot.frame_ids[hand]
    frame = model.frames[fid]
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    fext[frame.parentJoint] = frame.placement.act(pin.Force(np.asarray(f_hand, float), np.zeros(3)))
    zero = np.zeros(model.nv)
    return pin.rnea(model, data, q, zero, zero, fext)[6:]


@pytest.mark.parametrize("joints", [ARM4, [f"arm_right_{i}_joint" for i in range(1, 8)]])
def test_exact_torques_give_back_the_hand_force(robot, joints):
    est = JointTorqueForce(robot, HAND, joints)
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = robot.q_default.copy()
        q[7:] += rng.uniform(-0.15, 0.15, robot.n)                   # rad, around the default posture
        q[7:] = np.clip(q[7:], robot.position_lower, robot.position_upper)
        f = rng.uniform(-60, 60, 3)                                  # N, hand frame
        tau = joint_torques_holding(robot, q, HAND, f)
        np.testing.assert_allclose(est.estimate(q, tau), f, atol=1e-8)                    # N


def test_a_torque_error_moves_the_estimate_by_the_pseudo_inverse(robot):
    """One joint's torque off by 1 N·m moves the estimate by −(J_jᵀ)⁺ e, no more (the least squares is
    linear in the torques): the sensitivity that makes noisy torque sensors noisy forces."""
    est = JointTorqueForce(robot, HAND, ARM4)
    q = robot.q_default
    f = np.array([-40.0, 5.0, 10.0])
    tau = joint_torques_holding(robot, q, HAND, f)
    J = pin.computeFrameJacobian(robot.model, robot.model.createData(), q, robot.frame_ids[HAND],
                                 pin.ReferenceFrame.LOCAL)[:3, est.columns]
    for k in range(4):
        e = np.zeros(robot.n)
        e[est.index[k]] = 1.0                                        # N·m
        np.testing.assert_allclose(est.estimate(q, tau + e) - f, -np.linalg.pinv(J.T)[:, k], atol=1e-8)


@pytest.mark.parametrize("effector, joints, words", [
    ("left_foot", ARM4, "point effector"),
    (HAND, ARM4[:2], "at least 3 distinct joints"),
    (HAND, ARM4[:3] + [ARM4[0]], "at least 3 distinct joints"),
    (HAND, ARM4[:3] + ["no_such_joint"], "unknown joint"),
    (HAND, ["leg_left_1_joint", "leg_left_2_joint", "leg_left_3_joint"], "do not move"),
])
def test_unusable_joint_sets_are_refused_naming_the_field(robot, effector, joints, words):
    with pytest.raises(RobotConfigError, match=words) as info:
        JointTorqueForce(robot, effector, joints)
    assert f"effectors[{effector}]." in str(info.value)
