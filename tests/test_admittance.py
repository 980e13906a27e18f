"""controller.admittance alone: the free-effector admittance of eq. (14) and the effector-admittance
baseline of supplement eqs. (15–16), against the laws written out (units m/s, rad/s, N, m)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop.controller.admittance import EffectorAdmittance, deadband, free_effector_twist
from seiko_teleop.controller.robot import load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def poses(robot, q) -> dict[str, pin.SE3]:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return {n: pin.SE3(data.oMf[robot.frame_ids[n]]) for n in robot.effectors}


def test_deadband_is_continuous_and_keeps_the_direction():
    u = np.array([0.6, 0.0, -0.8])                                   # unit
    np.testing.assert_array_equal(deadband(7.0 * u, 10.0), 0.0)      # inside the band
    np.testing.assert_allclose(deadband(25.0 * u, 10.0), 15.0 * u, atol=1e-12)
    np.testing.assert_allclose(deadband((10.0 + 1e-9) * u, 10.0), 1e-9 * u, atol=1e-15)   # no jump


def test_free_effector_twist_is_eq_14(robot):
    cfg = robot.control.for_kind("point")
    w, k, vmax = cfg.admittance_deadband[0], cfg.admittance_gain[0], cfg.admittance_max[0]
    direction = np.array([-1.0, 0.0, 0.0])
    f = w + 0.5 * vmax / k                                           # N: half the speed limit
    np.testing.assert_allclose(free_effector_twist(cfg, f * direction), [*(k * (f - w) * direction), 0, 0, 0],
                               atol=1e-12)                           # m/s, and no rotation
    np.testing.assert_allclose(free_effector_twist(cfg, (w + 10 * vmax / k) * direction)[:3], vmax * direction,
                               atol=1e-12)                           # clamped at v_max
    np.testing.assert_array_equal(free_effector_twist(cfg, 0.9 * w * direction), 0.0)
    plane = robot.control.for_kind("plane")
    wt, kt, wmax = plane.admittance_deadband[1], plane.admittance_gain[1], plane.admittance_max[1]
    torque = np.array([0.0, 0.0, wt + 0.5 * wmax / kt])              # N·m about z
    np.testing.assert_allclose(free_effector_twist(plane, np.zeros(3), torque)[3:], [0, 0, 0.5 * wmax], atol=1e-12)


def test_no_wrench_error_keeps_the_retargeted_posture(robot):
    base = EffectorAdmittance(robot)
    q = robot.q_default
    base.reset(q)
    w = np.zeros(robot.wrench_size)
    contact = dict.fromkeys(robot.effectors, True)
    rotations = {n: np.eye(3) for n in robot.effectors}
    for _ in range(20):
        theta = base.step(q, poses(robot, q), w, w, contact, rotations)
    np.testing.assert_allclose(theta, q[7:], atol=1e-9)              # rad
    for n in robot.effectors:
        assert not base.offsets_p[n].any() and not base.offsets_R[n].any()


def test_offsets_follow_the_first_order_law_of_eq_15(robot):
    """A constant force error e on a contact: Δr_k = dt Σ_{i<k} (1 − K_s dt)^i K_f R e, i.e.
    Δr_k = K_f R e (1 − (1 − K_s dt)^k) / K_s (m), for the hand (contact frame C) and a sole (frame R)."""
    base = EffectorAdmittance(robot)
    q = robot.q_default
    base.reset(q)
    slices, dt = robot.wrench_slices(), robot.dt
    w_d, w_read = np.zeros(robot.wrench_size), np.zeros(robot.wrench_size)
    e_hand, e_foot = np.array([0.0, 0.0, 12.0]), np.array([3.0, -2.0, 40.0])        # N
    w_read[slices["left_hand"]] = e_hand
    w_read[slices["right_foot"]][:3] = e_foot
    contact = dict.fromkeys(robot.effectors, True)
    C = pin.rpy.rpyToMatrix(0.1, -0.4, 0.3)                          # the hand's contact frame in the world
    rotations = {n: C for n in robot.effectors}
    desired = poses(robot, q)
    k = 50
    for _ in range(k):
        base.step(q, desired, w_d, w_read, contact, rotations)
    for name, kind, f_world in (("left_hand", "point", C @ e_hand),
                                ("right_foot", "plane", desired["right_foot"].rotation @ e_foot)):
        kc = robot.control.for_kind(kind)
        ks = kc.baseline_spring
        expected = kc.baseline_gain[0] * f_world * (1 - (1 - ks * dt) ** k) / ks
        np.testing.assert_allclose(base.offsets_p[name], expected, rtol=1e-12, atol=1e-15)
    assert not base.offsets_p["left_foot"].any()                     # no error there
    contact["left_hand"] = False                                     # a free effector: no error, springs back
    before = base.offsets_p["left_hand"].copy()
    base.step(q, desired, w_d, w_read, contact, rotations)
    kc = robot.control.for_kind("point")
    np.testing.assert_allclose(base.offsets_p["left_hand"], before * (1 - kc.baseline_spring * dt), rtol=1e-12)


def test_the_ik_moves_the_effector_toward_its_offset_pose(robot):
    base = EffectorAdmittance(robot)
    q = robot.q_default
    base.reset(q)
    desired = poses(robot, q)
    offset = np.array([0.0, 0.0, 0.02])                              # m, the left hand 2 cm up
    base.offsets_p["left_hand"][:] = offset / (1 - robot.control.for_kind("point").baseline_spring * robot.dt)
    w = np.zeros(robot.wrench_size)
    contact = dict.fromkeys(robot.effectors, False)
    rotations = {n: np.eye(3) for n in robot.effectors}
    for _ in range(30):
        base.step(q, desired, w, w, contact, rotations)
    offset_now = base.offsets_p["left_hand"]                          # decayed by the spring meanwhile
    moved = poses(robot, base.q)["left_hand"].translation - desired["left_hand"].translation
    assert moved @ offset_now > 0.8 * (offset_now @ offset_now)       # most of the way along the offset
    np.testing.assert_allclose(moved, offset_now, atol=2e-3)          # m
    for foot in ("left_foot", "right_foot"):                          # the feet stay where they were
        np.testing.assert_allclose(poses(robot, base.q)[foot].translation, desired[foot].translation, atol=1e-3)
