"""controller.pipeline alone, in a loop of the test's own (no simulator, no server): the sensors are
written by the test, so what the controller does with them is known exactly. Open loop passes the
retargeted joints through; the SEIKO Controller answers a measured load imbalance between the soles
with a command change its flexibility model predicts moves load back; a bad sensor frame holds the
command for that tick only. Units N, rad, s."""

from __future__ import annotations

import numpy as np
import pytest

from seiko_teleop.controller import ControlPipeline, load_robot
from seiko_teleop.controller.estimation import Measurements
from seiko_teleop.controller.robot import place_on_floor

FEET = ["left_foot", "right_foot"]


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def standing(robot, mode: str) -> ControlPipeline:
    p = ControlPipeline(robot, mode)
    p.reset(place_on_floor(robot.model, robot.q_default, [robot.frame_ids[f] for f in FEET]), FEET)
    return p


def sensors(p: ControlPipeline, t: float, surplus_left: float = 0.0) -> Measurements:
    """A rigid robot at the retargeted posture measuring the desired wrenches, the left sole
    ``surplus_left`` N heavier and the right one as much lighter (the weight unchanged)."""
    rt, robot = p.retargeter, p.robot
    sl = robot.wrench_slices()
    desired = rt.desired_wrenches()
    w = {n: desired[sl[n]].copy() for n in robot.effectors}
    w["left_foot"][2] += surplus_left
    w["right_foot"][2] -= surplus_left
    q = rt.state.q
    return Measurements(time=t, joint_positions=q[7:].copy(), joint_torques=rt.state.torques.copy(),
                        wrenches=w, imu_quaternion=q[3:7].copy())


def test_open_loop_commands_the_retargeted_joints(robot):
    p = standing(robot, "open_loop")
    for k in range(50):
        theta, report = p.tick(sensors(p, k * robot.dt))
        assert report.controller_ok and report.retargeting.ok
        np.testing.assert_array_equal(theta, p.retargeter.state.q[7:])


def test_seiko_moves_measured_load_back_toward_the_desired_split(robot):
    """A constant 50 N surplus measured under the left sole for 1 s: the command change is one the
    flexibility model predicts unloads the left sole and loads the right by as much (contacts
    fixed, the weight unchanged), by part of the 50 N (the feedback law's first second)."""
    p = standing(robot, "seiko")
    sl = robot.wrench_slices()
    theta0 = p.tick(sensors(p, 0.0))[0].copy()
    for k in range(1, 500):
        theta, report = p.tick(sensors(p, k * robot.dt, surplus_left=50.0))
        assert report.controller_ok, report.controller_error
    change = p.controller.predict_wrench_change(theta - theta0)
    left, right = change[sl["left_foot"]][2], change[sl["right_foot"]][2]
    assert -40.0 < left < -5.0, left                                  # N (measured: −12.7)
    assert right == pytest.approx(-left, abs=1e-6)                    # N: the weight is unchanged
    assert 1e-3 < np.abs(theta - theta0).max() < 0.05                 # rad: a real, small correction


def test_a_bad_sensor_frame_holds_the_command_for_one_tick(robot):
    p = standing(robot, "seiko")
    for k in range(20):
        theta, _ = p.tick(sensors(p, k * robot.dt))
    held = theta.copy()
    bad = sensors(p, 20 * robot.dt)
    bad.wrenches["left_foot"] = bad.wrenches["left_foot"].copy()
    bad.wrenches["left_foot"][2] = np.nan
    theta, report = p.tick(bad)
    assert not report.controller_ok and report.controller_status == "sensor_fault"
    assert "measurements.wrenches.left_foot" in report.controller_error
    np.testing.assert_array_equal(theta, held)
    assert p.sensor_faults == 1 and p.controller_faults == 1
    theta, report = p.tick(sensors(p, 21 * robot.dt))                 # the next good frame goes on
    assert report.controller_ok and np.isfinite(theta).all()
    assert np.isfinite(p.estimator.filtered).all()                    # the NaN entered no filter
