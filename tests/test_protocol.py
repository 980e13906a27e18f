"""The bus protocol without processes: frame layout and packing, JSON helpers, teleop command rules."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from seiko_teleop.server.nodes.commands import CommandRejected, as_event, check_rules, parse_command
from seiko_teleop.server.protocol import (
    COMMAND_MAGIC,
    HEADER,
    SENSOR_MAGIC,
    FrameError,
    FrameWriter,
    Keys,
    SensorLayout,
    check_protocol,
    dumps,
    error_reply,
    floats,
    read_frame,
)
from seiko_teleop.server.scenario import RobotInfo

INFO = RobotInfo.from_config("talos")
FEET = {"left_foot", "right_foot"}


def test_sensor_layout_of_talos(robot):
    layout = SensorLayout.from_robot(robot)
    assert HEADER.size == 24
    assert layout.values == 3 * 32 + 6 + 6 + 3 + 3 + 4 + 3 == 121
    assert layout.sensor_bytes == 24 + 8 * 121 == 992 and layout.command_bytes == 24 + 8 * 32 == 280
    fields = {x["name"]: x for x in layout.describe()["fields"]}
    assert fields["joint_positions"] == {"name": "joint_positions", "offset": 24, "size": 32}
    assert fields["wrench.left_foot"] == {"name": "wrench.left_foot", "offset": 24 + 8 * 96, "size": 6}
    assert fields["wrench.right_hand"]["size"] == 3
    assert fields["imu_angular_velocity"]["offset"] + 8 * 3 == layout.sensor_bytes
    info = {"joint_names": robot.joint_names, "effectors": [{"name": n, "size": e.size}
                                                            for n, e in robot.effectors.items()]}
    assert SensorLayout.from_info(info).describe() == layout.describe()


def test_frames_round_trip_and_refuse_the_wrong_kind():
    layout = SensorLayout(2, [("foot", 6), ("hand", 3)])
    w = FrameWriter(SENSOR_MAGIC, layout.values)
    w.values[:] = np.arange(layout.values)
    payload = w.pack(seq=7, epoch=42, flags=3, time=1.25)
    assert len(payload) == layout.sensor_bytes
    frame = read_frame(payload, SENSOR_MAGIC, layout.values)
    assert (frame.seq, frame.epoch, frame.flags, frame.time) == (7, 42, 3, 1.25)
    assert np.array_equal(frame.values[layout.slices["wrench.hand"]], [12, 13, 14])   # after 3 × 2 + 6
    w.values[0] = -1.0                        # the packed bytes are a copy
    assert frame.values[0] == 0.0
    with pytest.raises(FrameError, match="magic"):
        read_frame(payload, COMMAND_MAGIC, layout.values)
    with pytest.raises(FrameError, match="bytes"):
        read_frame(payload[:-8], SENSOR_MAGIC, layout.values)
    assert FrameWriter(COMMAND_MAGIC, 2).pack(2**32 + 5, 1, 0, 0.0)[4:8] == (5).to_bytes(4, "little")


def test_keys_and_json_helpers():
    k = Keys("lab/seiko")
    assert k.robot_sensors == "lab/seiko/robot/sensors" and k.alive("robot") == "lab/seiko/alive/robot"
    assert k.node_of("lab/seiko/alive/control") == "control"
    for bad in ("", "a/*", "x$y"):
        with pytest.raises(ValueError, match="prefix"):
            Keys(bad)
    assert floats([1.0, math.nan, math.inf]) == [1.0, None, None]
    assert json.loads(dumps({"x": math.nan, "y": [1.0, {"z": math.inf}]})) == {"x": None, "y": [1.0, {"z": None}]}
    assert json.loads(dumps({"x": [1.5]})) == {"x": [1.5]}
    assert check_protocol({"protocol": 2, "type": "move"})["error"]["field"] == "protocol"
    assert check_protocol({"protocol": 1}) is None
    with pytest.raises(ValueError, match="kind"):
        error_reply("x", "y", kind="bad")


@pytest.mark.parametrize("obj, field, kind, text", [
    ({"type": "push", "effector": "left_hand", "normal_force": 30}, "push.effector", "refused", "not an enabled"),
    ({"type": "push", "effector": "left_foot", "normal_force": 3000}, "push.normal_force", "invalid", "bounds"),
    ({"type": "push", "effector": "left_foot", "normal_force": -1}, "push.normal_force", "invalid", "greater"),
    ({"type": "move", "effector": "left_foot", "delta": [0, 0, 0.1]}, "move.effector", "refused", "in contact"),
    ({"type": "move", "effector": "left_hand", "delta": [0, 0, 0.1], "speed": 5}, "move.speed", "invalid", "limit"),
    ({"type": "move", "effector": "left_hand", "delta": [0, 0, math.nan]}, "move.delta[2]", "invalid", "finite"),
    ({"type": "move", "effector": "left_hand", "delta": [0, 0, "a"]}, "move.delta[2]", "invalid", "number"),
    ({"type": "move", "effector": "left_hand", "delta": [0, 0]}, "move.delta[2]", "invalid", "missing"),
    ({"type": "move", "effector": "left_hand"}, "move", "invalid", "give one of"),
    ({"type": "move", "effector": "left_hand", "delta": [0, 0, 0.1], "foo": 1}, "move.foo", "invalid", "unknown key"),
    ({"type": "move", "effector": "nose", "delta": [0, 0, 0.1]}, "move.effector", "invalid", "unknown effector"),
    ({"type": "velocity", "effector": "left_hand", "linear": [1, 0, 0]}, "velocity.linear", "invalid", "limit"),
    ({"type": "velocity", "effector": "left_hand", "linear": [0, 0, 0.01], "duration": 1e9}, "velocity.duration",
     "invalid", "at most 1.0 s"),
    ({"type": "velocity", "effector": "left_hand", "linear": [0, 0, 0.01], "duration": 1.001}, "velocity.duration",
     "invalid", "at most 1.0 s"),
    ({"type": "contact", "effector": "left_foot", "enabled": 1}, "contact.enabled", "invalid", "boolean"),
    ({"type": "contact", "effector": "left_foot", "enabled": True, "normal": [0, 0, 1]}, "contact.normal",
     "invalid", "plane contact"),
    ({"type": "controller", "mode": "kinematic"}, "controller.mode", "invalid", "robot-less"),
    ({"type": "controller", "mode": "fast"}, "controller.mode", "invalid", "seiko"),
    ({"type": "override_force", "forces": {"left_hand": [0, 0, 20]}}, "override_force.left_hand", "refused",
     "not in contact"),
    ({"type": "disturbance", "body": "torso", "force": [1, 0, 0], "duration": True}, "disturbance.duration",
     "invalid", "number"),
    ({"type": "disturbance", "body": "torso", "duration": 0}, "disturbance.duration", "invalid", "greater"),
    ({"type": "recording", "action": "start", "name": "../x"}, "recording.name", "invalid", "pattern"),
    ({"type": "recording", "action": "pause"}, "recording.action", "invalid", "start"),
    ({"type": "fly"}, "type", "invalid", "unknown command type 'fly'"),
    ({"effector": "left_hand"}, "type", "invalid", "missing key 'type'"),
    ({"type": "move", "protocol": 2}, "protocol", "invalid", "protocol 1"),
    ([1, 2], "", "invalid", "JSON object"),
])
def test_command_rules_name_the_field(obj, field, kind, text):
    with pytest.raises(CommandRejected) as exc:
        check_rules(parse_command(obj), INFO, FEET)
    assert (exc.value.field, exc.value.kind) == (field, kind), exc.value
    assert text in exc.value.message


def test_valid_commands_become_scenario_events():
    cmd = parse_command({"type": "velocity", "effector": "left_hand", "linear": [0, 0, 0.01], "protocol": 1})
    check_rules(cmd, INFO, FEET)
    assert cmd.duration == 0.2 and as_event(cmd).kind == "velocity"
    longest = parse_command({"type": "velocity", "effector": "left_hand", "linear": [0, 0, 0.01], "duration": 1.0})
    assert longest.duration == 1.0                          # the cap itself is allowed
    push = parse_command({"type": "push", "effector": "left_hand", "normal_force": 30})
    check_rules(push, INFO, FEET | {"left_hand"})            # enabled: accepted
    forces = parse_command({"type": "override_force", "forces": {}})
    assert as_event(forces).kind == "override_force"
    assert parse_command({"type": "reset"}).scenario is None
    assert parse_command({"type": "recording", "action": "stop"}).name is None
