"""controller.estimation alone (no simulator): the sensor frame check names the bad field, the
low-pass has its stated cut-off, a hand's force is expressed in its contact frame through the
measured kinematics (against Pinocchio's forward kinematics), and the complementary filter (13)
follows its recurrence exactly. Units N, rad, s."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop.controller.errors import SensorError
from seiko_teleop.controller.estimation import (
    LowPass,
    Measurements,
    WrenchEstimator,
    check_measurements,
    lowpass_alpha,
)
from seiko_teleop.controller.robot import load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def frame(robot, **change) -> Measurements:
    """A well-formed frame at the default posture (feet loaded, hands free), with ``change`` applied."""
    w = {}
    for e in robot.effectors.values():
        w[e.name] = np.zeros(e.size)
    w["left_foot"][2] = w["right_foot"][2] = 440.0                   # N
    m = Measurements(time=1.0, joint_positions=robot.q_default[7:].copy(), joint_torques=np.zeros(robot.n),
                     wrenches=w, imu_quaternion=np.array([0.0, 0.0, 0.0, 1.0]))
    for k, v in change.items():
        setattr(m, k, v)
    return m


def test_a_good_frame_passes(robot):
    check_measurements(frame(robot), robot)
    check_measurements(frame(robot, imu_quaternion=np.array([0, 0, 0, 1.009])), robot)   # within 1 %


@pytest.mark.parametrize("change, field", [
    ({"joint_positions": "nan0"}, "measurements.joint_positions"),
    ({"joint_torques": "inf3"}, "measurements.joint_torques"),
    ({"joint_positions": "short"}, "measurements.joint_positions"),
    ({"imu_quaternion": np.array([0.0, 0.0, 0.0, 1.05])}, "measurements.imu_quaternion"),
    ({"imu_quaternion": np.zeros(4)}, "measurements.imu_quaternion"),
    ({"imu_angular_velocity": np.array([0.0, np.nan, 0.0])}, "measurements.imu_angular_velocity"),
    ({"time": math.inf}, "measurements.time"),
    ({"wrench": ("left_hand", "nan")}, "measurements.wrenches.left_hand"),
    ({"wrench": ("right_foot", "size")}, "measurements.wrenches.right_foot"),
    ({"wrench": ("left_foot", "missing")}, "measurements.wrenches.left_foot"),
])
def test_a_bad_frame_is_refused_naming_the_field(robot, change, field):
    m = frame(robot)
    for k, v in change.items():
        if k == "wrench":
            name, how = v
            if how == "missing":
                del m.wrenches[name]
            elif how == "size":
                m.wrenches[name] = np.zeros(3)
            else:
                m.wrenches[name] = m.wrenches[name].copy()
                m.wrenches[name][0] = np.nan
        elif isinstance(v, str) and v == "nan0":
            getattr(m, k)[0] = np.nan
        elif isinstance(v, str) and v == "inf3":
            getattr(m, k)[3] = -np.inf
        elif isinstance(v, str) and v == "short":
            setattr(m, k, getattr(m, k)[:-1])
        else:
            setattr(m, k, v)
    with pytest.raises(SensorError) as info:
        check_measurements(m, robot)
    assert info.value.field == field, str(info.value)


def test_lowpass_step_response_has_its_cut_off():
    """y_k = 1 − α^k for a unit step from 0 (α = e^{−2π f_c dt}); after τ = 1/(2π f_c) s the
    response is 1 − 1/e within the sampling's O(dt) error."""
    fc, dt = 5.0, 0.002                                              # Hz, s
    lp = LowPass(fc, dt)
    lp.update(np.zeros(1))
    ys = [float(lp.update(np.ones(1))[0]) for _ in range(400)]
    a = lowpass_alpha(fc, dt)
    np.testing.assert_allclose(ys, 1 - a ** np.arange(1, 401), rtol=1e-12)
    k_tau = round(1 / (2 * math.pi * fc) / dt)
    assert ys[k_tau - 1] == pytest.approx(1 - 1 / math.e, abs=0.01)


def test_a_hand_force_is_read_in_its_contact_frame(robot):
    """read = Cᵀ (R_hand f): the sensor's force (hand frame) turned into the world by the measured
    kinematics (IMU base orientation, joint positions), then into the contact frame C."""
    est = WrenchEstimator(robot)
    rng = np.random.default_rng(3)
    q = robot.q_default.copy()
    q[7:] += rng.uniform(-0.1, 0.1, robot.n)
    rpy = np.array([0.05, -0.08, 0.6])                               # rad, base roll, pitch, yaw
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(*rpy))
    q[3:7] = quat.coeffs()                                            # xyzw
    f_hand = np.array([-20.0, 4.0, 7.0])                              # N, hand frame
    m = frame(robot, joint_positions=q[7:].copy(), imu_quaternion=q[3:7].copy())
    m.wrenches["left_hand"] = f_hand
    C = pin.rpy.rpyToMatrix(0.3, 1.2, -0.4)
    rotations = {n: C for n in robot.effectors}
    read = est.update_read(m, rotations)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    R_hand = data.oMf[robot.frame_ids["left_hand"]].rotation
    sl = robot.wrench_slices()
    np.testing.assert_allclose(read[sl["left_hand"]], C.T @ R_hand @ f_hand, atol=1e-10)         # N
    np.testing.assert_array_equal(read[sl["left_foot"]], m.wrenches["left_foot"])               # sole frame as is


def test_the_complementary_filter_follows_eq_13(robot):
    """In contact with the filter running: λ̃ ← α (λ̃ + Δλ_flex) + (1 − α) λ_read; on the first tick of
    a contact, and without blending, λ̃ = λ_read. The rate is the low-passed finite difference."""
    est = WrenchEstimator(robot)
    sl = robot.wrench_slices()
    rotations = {n: np.eye(3) for n in robot.effectors}
    contact = np.array([name in ("left_foot", "right_foot") for name in robot.effectors])
    a = est.alpha
    predicted = np.zeros(robot.wrench_size)
    predicted[sl["left_foot"]][2] = 1.5                               # N per tick, the flexibility model's
    reads = [440.0, 450.0, 455.0, 430.0]                              # N, left sole f_z each tick
    expect = None
    for k, fz in enumerate(reads):
        m = frame(robot)
        m.wrenches["left_foot"][2] = fz
        est.update(m, rotations, predicted, contact, blend=True)
        expect = fz if k == 0 else a * (expect + 1.5) + (1 - a) * fz
        assert est.filtered[sl["left_foot"]][2] == pytest.approx(expect, rel=1e-14)
        assert est.filtered[sl["left_hand"]][0] == 0.0                # free: passed through
    rate_lp = LowPass(robot.control.derivative_cutoff_hz, robot.dt)
    rates = [rate_lp.update(np.array([(b - a_) / robot.dt]))[0] for a_, b in zip([reads[0]] + reads, reads)]
    assert est.rate[sl["left_foot"]][2] == pytest.approx(rates[-1], rel=1e-12)                  # N/s
    m = frame(robot)
    m.wrenches["left_foot"][2] = 400.0
    est.update(m, rotations, predicted, contact, blend=False)         # no integrating controller
    assert est.filtered[sl["left_foot"]][2] == 400.0
