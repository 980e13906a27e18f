"""examples/own_loop.py: the controller library driving the MuJoCo robot in the user's own loop,
without the bus or the server — run as a user runs it (a subprocess), and its ``run`` checked."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import SUBPROCESS_HANG_S, WEIGHT_ABOVE_SENSORS

ROOT = Path(__file__).resolve().parents[1]


def test_own_loop_example_reaches_the_hand_goal_standing():
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import own_loop
    finally:
        sys.path.remove(str(ROOT / "examples"))
    out = own_loop.run(seconds=3.0, dx=0.05, dz=0.05)
    assert not out["fell"] and out["controller_faults"] == 0
    # measured: the retargeted hand 1.4 mm from the goal after 1.2 s at rest, the simulated hand 0.1 mm from it
    assert np.linalg.norm(out["desired"] - out["goal"]) < 0.003, out
    assert np.linalg.norm(out["measured"] - out["desired"]) < 0.0005, out
    # the feet carry the robot: MuJoCo's measured normal forces sum to its weight above the sensors (measured 854.1 N)
    assert sum(out["feet_fz"].values()) == pytest.approx(WEIGHT_ABOVE_SENSORS, rel=0.01), out["feet_fz"]


def test_own_loop_script_runs_from_the_command_line():
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "own_loop.py"), "--seconds", "1.0"],
                       capture_output=True, text=True, timeout=SUBPROCESS_HANG_S, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "fell      False" in r.stdout and "controller faults 0" in r.stdout, r.stdout


def test_set_target_puts_the_target_now_and_refuses_bad_poses(robot):
    from seiko_teleop.controller import CommandError, Retargeter, place_on_floor

    rt = Retargeter(robot)
    feet = ["left_foot", "right_foot"]
    rt.reset(place_on_floor(robot.model, robot.q_default, [robot.frame_ids[f] for f in feet]), feet)
    hand = rt.effector_pose("left_hand")
    goal = pin.SE3(hand.rotation, hand.translation + np.array([0.01, 0.0, 0.0]))
    rt.set_target("left_hand", goal)
    assert np.allclose(rt.target_pose("left_hand").translation, goal.translation, atol=1e-12)
    for _ in range(500):                                  # 1 s
        rt.step()
    # within the anti-windup radius (3 cm) the target is kept, and the retargeted hand reaches it up
    # to the posture regularisation's pull (measured 0.36 mm after 1 s, 0.30 mm at rest)
    assert np.allclose(rt.target_pose("left_hand").translation, goal.translation, atol=1e-9)
    assert np.linalg.norm(rt.effector_pose("left_hand").translation - goal.translation) < 0.45e-3
    with pytest.raises(CommandError) as exc:
        rt.set_target("left_foot", goal)
    assert exc.value.field == "set_target.effector"
    with pytest.raises(CommandError) as exc:
        rt.set_target("nose", goal)
    assert exc.value.field == "set_target.effector"
    bad = pin.SE3(goal)
    bad.translation = np.array([np.nan, 0.0, 1.0])
    with pytest.raises(CommandError) as exc:
        rt.set_target("left_hand", bad)
    assert exc.value.field == "set_target.pose.translation"
