"""Faults in the closed loop: an injected QP failure holds the last safe command, is recorded,
and the loop goes on with the robot standing."""

import numpy as np
import pytest

from seiko_teleop.controller.errors import SolverError
from seiko_teleop.server.recording import RecordingReader
from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import parse_scenario

FAIL_FROM, FAIL_TO = 500, 520     # ticks (1.0 s to 1.04 s)


def standing(mode="seiko", duration=2.0):
    return parse_scenario({"name": "standing", "duration": duration, "controller": mode,
                           "initial": {"contacts": ["left_foot", "right_foot"]}})


def inject(obj, method: str, ticks: range, counter: dict):
    original = getattr(obj, method)

    def failing(*args, **kwargs):
        counter["calls"] += 1
        if counter["calls"] - 1 in ticks:
            raise SolverError("injected failure")
        return original(*args, **kwargs)

    setattr(obj, method, failing)


def test_controller_failure_holds_the_last_command_and_the_loop_goes_on(robot, tmp_path):
    runner = ScenarioRunner(standing(), robot=robot, record_path=tmp_path / "faults.rrd")
    inject(runner.pipeline.control.controller, "step", range(FAIL_FROM, FAIL_TO), {"calls": 0})
    commands = []
    metrics = runner.run(on_tick=lambda r: commands.append(r.last_output.q_command.copy()))
    commands = np.array(commands)
    held = commands[FAIL_FROM:FAIL_TO]
    np.testing.assert_array_equal(held, np.broadcast_to(commands[FAIL_FROM - 1], held.shape))
    assert not np.array_equal(commands[FAIL_TO + 5], commands[FAIL_FROM - 1])   # it resumes
    assert metrics["controller_faults"] == FAIL_TO - FAIL_FROM
    assert not metrics["fell"] and runner.tick == 1000
    fz = sum(metrics["contacts"][f]["final_measured_force"][2] for f in ("left_foot", "right_foot"))
    assert fz == pytest.approx(854.1, rel=0.02)
    with RecordingReader(tmp_path / "faults.rrd") as rec:
        assert "/events" in rec.entities()


def test_retargeting_failure_holds_the_desired_state_and_the_loop_goes_on(robot):
    runner = ScenarioRunner(standing(), robot=robot)
    inject(runner.retargeter.qp, "solve", range(FAIL_FROM, FAIL_TO), {"calls": 0})
    qs = []
    metrics = runner.run(on_tick=lambda r: qs.append(r.retargeter.state.q.copy()))
    qs = np.array(qs)
    held = qs[FAIL_FROM:FAIL_TO]
    np.testing.assert_array_equal(held, np.broadcast_to(qs[FAIL_FROM - 1], held.shape))
    assert metrics["solver_failures"] == FAIL_TO - FAIL_FROM and len(metrics["solver_failure_list"]) > 0
    assert not metrics["fell"] and metrics["controller_faults"] == 0


@pytest.mark.parametrize("field, corrupt", [
    ("measurements.wrenches.left_foot", lambda m: m.wrenches["left_foot"].__setitem__(2, np.nan)),
    ("measurements.joint_torques", lambda m: m.joint_torques.__setitem__(3, np.inf)),
    ("measurements.imu_quaternion", lambda m: m.imu_quaternion.__setitem__(slice(None), 0.0)),
])
def test_a_corrupt_sensor_frame_is_rejected_and_the_loop_goes_on(robot, field, corrupt):
    """One non-finite or impossible sensor frame (MuJoCo's, corrupted after reading) is rejected
    whole: the command is held for that tick with the field named, no filter takes it in, and the
    following ticks track as before — the robot stands and carries its weight."""
    runner = ScenarioRunner(standing(), robot=robot)
    plant = runner.plant
    original = plant.step

    def step(output):
        original(output)
        if runner.tick == FAIL_FROM - 1:         # the frame the controller reads at tick FAIL_FROM
            corrupt(plant.measurement)

    plant.step = step
    commands, outputs = [], []

    def on_tick(r):
        commands.append(r.last_output.q_command.copy())
        outputs.append((r.last_output.controller_ok, r.last_output.controller_status, r.last_output.controller_error))

    metrics = runner.run(on_tick=on_tick)
    ok, status, error = outputs[FAIL_FROM]
    assert not ok and status == "sensor_fault" and error.startswith(field)
    np.testing.assert_array_equal(commands[FAIL_FROM], commands[FAIL_FROM - 1])       # held
    assert all(o[0] and o[1] == "solved" for o in outputs[FAIL_FROM + 1:])
    control = runner.pipeline.control
    assert control.sensor_faults == 1 and metrics["controller_faults"] == 1
    est = control.estimator
    assert np.isfinite(est.filtered).all() and np.isfinite(est.rate).all()
    assert not metrics["fell"]
    fz = sum(metrics["contacts"][f]["final_measured_force"][2] for f in ("left_foot", "right_foot"))
    assert fz == pytest.approx(854.1, rel=0.02)                          # N, as without the fault
    # the metrics never saw the frame either (its window, the last 2 s, contains it)
    for c in metrics["contacts"].values():
        assert np.isfinite(c["force_error_rms"]).all()
