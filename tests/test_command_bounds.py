"""Issue 15, items 3 and 4: finite but absurd command values (bounds × 10, 1e308) are refused with
the field named — on the live command path (``P/control/command``, which the HTTP API and the web
UI use), in scenario files and at the robot node's door — and the robot stands.

Before (main at baff095): every command below was accepted. Over HTTP ``disturbance`` force
``[0, 0, 1e308]`` or ``[1e5, 0, 0]`` threw the robot (the simulation blew up), ``override_force``
``[0, 0, 5000]`` made it fall, and in lockstep here an override ``[0, 0, 1e308]`` made the controller
QP run 402 000 iterations per tick; a goal ``[1e308, 0, 0]`` turned the command filter's reference
to NaN (``clamp_norm`` overflowed) and the hand ignored every later move.

Bounds from the robot's numbers (:mod:`server.command_bounds`): Talos weighs 885.6 N, its base is
1.050 m high, the hands' workspace radius is 2.355 m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from seiko_teleop.controller import Retargeter
from seiko_teleop.controller.geometry import clamp_norm
from seiko_teleop.server.command_bounds import CommandBounds
from seiko_teleop.server.nodes.commands import CommandRejected, parse_command
from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import ScenarioError, parse_scenario

BIG = 1e308


@pytest.fixture(scope="module")
def bounds(robot) -> CommandBounds:
    return CommandBounds.from_robot(robot)


def test_bounds_come_from_the_robot(robot, bounds):
    assert bounds.weight == pytest.approx(robot.total_mass * 9.81, rel=1e-12)
    assert 880.0 < bounds.weight < 890.0                       # Talos: 90.27 kg
    assert bounds.base_height == pytest.approx(1.0503, abs=1e-3)
    # the shipped far reach [1.2, 0.3, 0.6] (1.32 m from the base) is inside, 10 radii are not
    assert 1.32 < bounds.workspace["left_hand"] == pytest.approx(2.355, abs=1e-3)


def absurd_commands(b: CommandBounds) -> list[tuple[dict, str]]:
    """(command, field it must be refused on): each bound × 10 and 1e308, per command type."""
    W, R, M = b.weight, b.workspace["left_hand"], b.weight * b.base_height
    hand = {"type": "move", "effector": "left_hand"}
    push = {"type": "disturbance", "body": "torso", "duration": 0.1}
    return [
        ({**hand, "position": [BIG, 0, 0]}, "move.position"),
        ({**hand, "position": [10 * R, 0, 1.0]}, "move.position"),
        ({**hand, "position": [BIG, BIG, BIG]}, "move.position"),
        ({**hand, "delta": [0, 0, BIG]}, "move.delta"),
        ({**hand, "delta": [0, 0, 20 * R]}, "move.delta"),
        ({**hand, "orientation": [BIG, BIG, 0, 0]}, "move.orientation"),
        ({**hand, "orientation": [0, 0, 0, 10]}, "move.orientation"),
        ({"type": "contact", "effector": "left_hand", "enabled": True, "normal": [BIG, BIG, 0]}, "contact.normal"),
        ({"type": "contact", "effector": "left_hand", "enabled": True, "normal": [0, 0, 10]}, "contact.normal"),
        ({"type": "override_force", "forces": {"left_foot": [0, 0, BIG]}}, "override_force.left_foot"),
        ({"type": "override_force", "forces": {"left_foot": [0, 0, 5000]}}, "override_force.left_foot"),
        ({"type": "override_force", "forces": {"left_foot": [BIG, 0, 400]}}, "override_force.left_foot"),
        ({"type": "override_force", "forces": {"left_foot": [0, 0, 0.8 * W], "right_foot": [0, 0, 0.8 * W]}},
         "override_force"),
        ({**push, "force": [0, 0, BIG]}, "disturbance.force"),
        ({**push, "force": [1e5, 0, 0]}, "disturbance.force"),
        ({**push, "force": [10 * W, 0, 0]}, "disturbance.force"),
        ({**push, "torque": [BIG, 0, 0]}, "disturbance.torque"),
        ({**push, "torque": [10 * M, 0, 0]}, "disturbance.torque"),
        ({**push, "force": [10, 0, 0], "duration": BIG}, "disturbance.duration"),
        ({**push, "force": [10, 0, 0], "duration": 600}, "disturbance.duration"),
        ({"type": "velocity", "effector": "left_hand", "linear": [BIG, 0, 0], "duration": 0.2}, "velocity.linear"),
        ({"type": "push", "effector": "left_foot", "normal_force": BIG}, "push.normal_force"),
    ]


def test_absurd_commands_are_refused_naming_the_field_and_the_robot_stands(robot, bounds):
    runner = ScenarioRunner(parse_scenario({"name": "standing", "duration": 1.0, "controller": "seiko"}),
                            robot=robot)
    session, commands = runner.session, absurd_commands(bounds)
    refused = {}

    def on_tick(run):
        if run.tick == 100:              # 0.2 s in, every absurd command of every type
            for obj, _ in commands:
                try:
                    session.command(parse_command(obj), run.time)
                    refused[str(obj)] = None
                except CommandRejected as exc:
                    refused[str(obj)] = (exc.field, exc.kind, exc.message)
            # within the bounds, accepted: the robot's own 60 N paper push and a loaded-foot override
            session.command(parse_command({"type": "disturbance", "body": "torso", "force": [60, 0, 0],
                                           "duration": 0.15}), run.time)
            session.command(parse_command({"type": "override_force", "forces": {"left_foot": [0, 0, 440]}}),
                            run.time)
        if run.tick == 300:
            session.command(parse_command({"type": "override_force", "forces": {}}), run.time)

    m = runner.run(on_tick=on_tick)
    for obj, field in commands:
        got = refused[str(obj)]
        assert got is not None, f"accepted: {obj}"
        assert got[:2] == (field, "invalid"), (obj, got)
    assert not m["fell"]
    assert m["solver_failures"] == 0 and m["controller_faults"] == 0
    assert m["min_base_height_m"] > 1.0                         # standing: 1.050 m at rest
    assert np.isfinite(runner.retargeter.state.q).all() and np.isfinite(runner.last_output.q_command).all()
    assert m["qp_iterations"]["max"] < 100                      # no solver stall (retargeting, per tick)


@pytest.mark.parametrize("index", range(22))
def test_a_scenario_file_refuses_the_same_values(robot, bounds, index):
    obj, field = absurd_commands(bounds)[index]
    kind = obj["type"]
    action = {k: v for k, v in obj.items() if k != "type"}
    action = action["forces"] if kind == "override_force" else action
    initial = {"contacts": ["left_foot", "right_foot"]}
    with pytest.raises(ScenarioError) as err:
        parse_scenario({"name": "x", "duration": 1.0, "initial": initial, "events": [{"at": 0.5, kind: action}]})
    fields = [f for f, _ in err.value.errors]
    assert f"events[0].{field}" in fields, err.value.errors


def test_the_robot_node_refuses_an_absurd_disturbance(robot, bounds):
    from seiko_teleop.server.command_bounds import check_bounds
    from seiko_teleop.sim.spec import Disturbance
    d = Disturbance(body="torso", force=(0.0, 0.0, BIG), duration=0.1)
    assert [f for f, _, _ in check_bounds("disturbance", d, bounds, {})] == ["disturbance.force"]


def test_clamp_norm_keeps_an_overflowing_vector_finite():
    for v in ([BIG, 0.0, 0.0], [BIG, BIG, -BIG], [math.inf, 0.0, -math.inf], [3e200, 4e200, 0.0]):
        out = clamp_norm(np.array(v), 0.03)
        assert np.isfinite(out).all() and math.hypot(*out) == pytest.approx(0.03, rel=1e-12), (v, out)
    v = np.array([3e200, 4e200, 0.0])         # the direction of the NumPy expression on a scaled copy
    np.testing.assert_allclose(clamp_norm(v, 1.0), (v / 1e200) / np.linalg.norm(v / 1e200), rtol=1e-12)


def test_a_goal_at_1e308_does_not_poison_the_hand(robot):
    """The library path (no server check): the Retargeter's reference stays finite, and the next
    move is followed."""
    rt = Retargeter(robot)
    start = rt.target_pose("left_hand").translation.copy()
    rt.move("left_hand", position=[BIG, 0.0, 0.0], speed=0.1)
    for _ in range(50):
        rt.step()
    assert np.isfinite(rt.target_pose("left_hand").translation).all()
    goal = start + [0.0, 0.0, 0.02]
    rt.move("left_hand", position=goal, speed=0.1)
    for _ in range(1500):
        rt.step()
    assert np.linalg.norm(rt.effector_pose("left_hand").translation - goal) < 2e-3   # m, back on a 2 cm goal
