"""Paper Fig. 5 (whole-body damping): after a short torso push, the pelvis sway decays faster with a
larger measured-wrench-rate gain Kd (eq. 10). One push, Kd ∈ {0, 0.05}."""

import numpy as np
import pytest

from bench.bench_damping import decrement
from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import load_scenario

pytestmark = pytest.mark.slow        # whole closed-loop runs of a shipped scenario


def sway(robot, kd: float):
    base = load_scenario("torso_pushes")
    scn = base.model_copy(update={"controller_gains": base.controller_gains.model_copy(update={"gain_d": kd})})
    gyro = []
    m = ScenarioRunner(scn, robot=robot).run(
        duration=6.5, on_tick=lambda r: gyro.append(float(r.plant.measurement.imu_angular_velocity[1])))
    return m, decrement(np.array(gyro), robot.dt, [3.0], 3)


def test_log_decrement_grows_with_kd_and_the_robot_stays_up(robot):
    m0, d0 = sway(robot, 0.0)
    m1, d1 = sway(robot, 0.05)
    assert not m0["fell"] and not m1["fell"]
    # the push excites a sway of a few hundredths of rad/s (paper: first peak ≈ 0.05 rad/s)
    assert 0.02 < d0["first_peak_rad_s"] < 0.3
    # half-period peaks ≈ 0.3–0.45 s apart: a ≈ 1.1–1.6 Hz sway (paper ≈ 1.2 Hz)
    assert 0.25 < d0["peak_spacing_s"] < 0.5
    assert d1["log_decrement"] > d0["log_decrement"] + 0.05
