"""Controller mode switches are bumpless (controller.pipeline): on the MuJoCo robot, standing while a
force override makes the controllers offset the legs' commands, a switch must not step the joint
commands by that offset in one tick."""

import numpy as np
import pytest

from seiko_teleop.controller.pipeline import TRANSFER_TIME
from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import parse_scenario

SWITCH_AT = 5.0          # s
OVERRIDE = {"left_foot": [0, 0, 560.0], "right_foot": [0, 0, 325.0]}    # N: a 63/37 split to track


def run_switch(robot, start: str, to: str, after: float):
    scn = parse_scenario({"name": "switch", "duration": SWITCH_AT + after, "controller": start,
                          "initial": {"contacts": ["left_foot", "right_foot"]},
                          "events": [{"at": 2.5, "override_force": OVERRIDE},
                                     {"at": SWITCH_AT, "controller": {"mode": to}}]})
    runner = ScenarioRunner(scn, robot=robot)
    commands, desired = [], []
    metrics = runner.run(on_tick=lambda r: (commands.append(r.last_output.q_command.copy()),
                                            desired.append(r.retargeter.state.q[7:].copy())))
    commands, desired = np.array(commands), np.array(desired)
    k = round(SWITCH_AT / robot.dt)              # the first tick in the new mode
    steps = np.abs(np.diff(commands, axis=0)).max(axis=1)    # rad per tick, worst joint
    return runner, metrics, commands, desired, k, steps


def test_leaving_seiko_for_open_loop_blends_the_offset_away(robot):
    runner, metrics, commands, desired, k, steps = run_switch(robot, "seiko", "open_loop", TRANSFER_TIME + 0.5)
    offset = np.abs(commands[k - 1] - desired[k - 1]).max()
    assert offset > 0.01                                   # rad: what an unblended switch would step
    assert steps[k - 3:k + 3].max() < 1e-3                 # rad per tick around the switch
    assert steps[k:].max() < offset / 20
    # after TRANSFER_TIME the open loop commands the retargeted posture alone
    end = k + round(TRANSFER_TIME / robot.dt) + 5
    np.testing.assert_array_equal(commands[end:], desired[end:])
    assert metrics["controller_final"] == "open_loop" and not metrics["fell"]


def test_entering_seiko_starts_from_the_command_in_force(robot):
    runner, metrics, commands, desired, k, steps = run_switch(robot, "admittance", "seiko", 1.0)
    offset = np.abs(commands[k - 1] - desired[k - 1]).max()
    assert offset > 0.01                                   # rad: the baseline's IK offset at the switch
    assert steps[k - 3:k + 3].max() < 2e-3                 # rad per tick (was a 0.03 rad step)
    control = runner.pipeline.control
    assert control.controller_faults == 0 and metrics["controller_final"] == "seiko" and not metrics["fell"]


@pytest.mark.parametrize("to", ["admittance"])
def test_leaving_seiko_for_the_baseline_is_bumpless(robot, to):
    runner, metrics, commands, desired, k, steps = run_switch(robot, "seiko", to, 1.0)
    assert np.abs(commands[k - 1] - desired[k - 1]).max() > 0.01
    assert steps[k - 3:k + 3].max() < 2e-3
    assert not metrics["fell"]
