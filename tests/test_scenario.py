"""Scenario format: every validation rule, each error naming its field (server/scenario.py)."""

from pathlib import Path

import pytest
import yaml

from seiko_teleop.server.scenario import (
    SCENARIOS_DIR,
    RobotInfo,
    Scenario,
    ScenarioError,
    check_scenario,
    list_scenarios,
    load_scenario,
    parse_scenario,
    parse_yaml,
)

SHIPPED = ("foot_lift", "hand_push", "left_hand_reach")


def base(**over) -> dict:
    """A minimal valid scenario dictionary, with keys replaced by ``over``."""
    data = {"name": "t", "duration": 10.0, "events": []}
    data.update(over)
    return data


def errors_of(data) -> dict[str, str]:
    """field → message of the ScenarioError raised for ``data`` (a dict or YAML text)."""
    with pytest.raises(ScenarioError) as info:
        parse_yaml(data) if isinstance(data, str) else parse_scenario(data)
    exc = info.value
    assert str(exc) == "\n".join(f"{f}: {m}" if f else m for f, m in exc.errors)
    return dict(exc.errors)


# --- valid files ----------------------------------------------------------------------------------
def test_minimal_scenario_gets_the_documented_defaults():
    scn = parse_scenario(base())
    assert (scn.robot, scn.controller, scn.world, scn.events) == ("talos", "kinematic", [], [])
    assert scn.initial.contacts == ["left_foot", "right_foot"] and scn.initial.normals == {}
    assert scn.duration == 10.0 and scn.model_error is None and scn.description == ""


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_by_name_and_by_path(name):
    by_name = load_scenario(name)
    by_path = load_scenario(SCENARIOS_DIR / f"{name}.yaml")
    assert by_name == by_path and by_name.name == name
    assert by_name.controller == "kinematic" and by_name.initial.contacts == ["left_foot", "right_foot"]
    assert Path(by_name.source) == SCENARIOS_DIR / f"{name}.yaml"


def test_list_scenarios_gives_names_and_descriptions():
    items = {s.name: s for s in list_scenarios()}
    assert set(SHIPPED) <= set(items)
    for name in SHIPPED:
        assert len(items[name].description) > 20 and "\n" not in items[name].description
        assert items[name].path == SCENARIOS_DIR / f"{name}.yaml"


def test_unknown_scenario_name_lists_the_shipped_ones():
    with pytest.raises(ScenarioError, match="no scenario file or shipped scenario 'nope'.*left_hand_reach"):
        load_scenario("nope")


def test_shipped_values_are_what_the_docs_say():
    reach = load_scenario("left_hand_reach")
    move = reach.events[0].move
    assert (reach.duration, move.effector, move.position, move.speed) == (12.0, "left_hand", (1.2, 0.3, 0.6), 0.1)
    push = load_scenario("hand_push")
    assert [e.push.normal_force for e in push.events if e.kind == "push"] == [40.0, 50.0, 75.0, 27.0]
    assert push.world[0].type == "wall" and push.world[0].position[0] == 0.6
    assert push.world[0].normal == (-1.0, 0.0, 0.0)
    lift = load_scenario("foot_lift")
    assert [e.kind for e in lift.events] == ["contact", "move", "move", "contact"]
    assert lift.events[1].move.delta == (0.0, 0.0, 0.10) and lift.events[2].move.delta == (0.0, 0.0, -0.10)


def test_every_event_kind_parses():
    scn = parse_scenario(base(events=[
        {"at": 0.5, "move": {"effector": "left_hand", "delta": [0.1, 0, 0], "orientation": [0, 0, 0, 1]}},
        {"at": 0.5, "velocity": {"effector": "right_hand", "linear": [0, 0, 0.05], "duration": 1.0}},
        {"at": 1.0, "contact": {"effector": "left_hand", "enabled": True, "normal": [-1, 0, 0]}},
        {"at": 2.0, "push": {"effector": "left_hand", "normal_force": 30}},
        {"at": 2.5, "push": {"effector": "left_hand", "normal_force": None}},
        {"at": 3.0, "override_force": {"left_foot": [0, 0, 460]}},
        {"at": 3.5, "override_force": {}},
        {"at": 4.0, "disturbance": {"body": "torso_2_link", "force": [50, 0, 0], "duration": 0.2}},
        {"at": 5.0, "controller": {"mode": "seiko"}},
    ], model_error={"mass_scale": 1.1, "payload": {"effector": "left_hand", "mass": 2.0}}))
    assert [e.kind for e in scn.events] == ["move", "velocity", "contact", "push", "push", "override_force",
                                            "override_force", "disturbance", "controller"]
    assert scn.events[3].push.normal_force == 30.0 and scn.events[4].push.normal_force is None
    assert scn.model_error.payload.mass == 2.0


@pytest.mark.parametrize("mode", ["kinematic", "open_loop", "admittance", "seiko"])
def test_every_controller_mode_is_valid_in_the_schema(mode):
    assert parse_scenario(base(controller=mode)).controller == mode


def test_timeline_orders_by_time_then_file_order():
    scn = parse_scenario(base(events=[
        {"at": 2.0, "move": {"effector": "left_hand", "delta": [0, 0, 0.1]}},
        {"at": 1.0, "move": {"effector": "left_hand", "delta": [0, 0, 0.2]}},
        {"at": 1.0, "move": {"effector": "left_hand", "delta": [0, 0, 0.3]}},
    ]))
    assert [i for i, _ in scn.timeline()] == [1, 2, 0]


@pytest.mark.parametrize("name", SHIPPED)
def test_resolved_yaml_loads_back_to_the_same_scenario(name):
    scn = load_scenario(name)
    again = parse_yaml(scn.to_yaml())
    assert again.model_dump() == scn.model_dump() and again.source is None


# --- rejected files: each error names the field ----------------------------------------------------
def test_bad_yaml_names_line_and_column():
    errs = errors_of("name: x\nduration: [1, 2\nevents: []\n")
    ((field, msg),) = errs.items()
    assert field.startswith("line 3, column") and "invalid YAML" in msg


def test_duplicate_key_is_rejected():
    errs = errors_of("name: x\nduration: 2\nduration: 3\n")
    assert errs == {"line 3, column 1": "invalid YAML: key 'duration' given twice"}


def test_top_level_must_be_a_mapping():
    assert "a scenario is a mapping" in errors_of("- 1\n- 2\n")[""]


@pytest.mark.parametrize("where, data, field", [
    ("top level", base(durations=3), "durations"),
    ("initial", base(initial={"contacts": ["left_foot"], "normal": {}}), "initial.normal"),
    ("event", base(events=[{"at": 1, "move": {"effector": "left_hand", "delta": [0, 0, 0]}, "foo": 1}]),
     "events[0].foo"),
    ("action", base(events=[{"at": 1, "push": {"effector": "left_foot", "normal_force": 150, "rate": 2}}]),
     "events[0].push.rate"),
    ("world", base(world=[{"type": "wall", "position": [1, 0, 1], "normal": [-1, 0, 0], "colour": 1}]),
     "world[0].colour"),
])
def test_unknown_key_is_rejected(where, data, field):
    assert errors_of(data) == {field: "unknown key"}


def test_missing_required_keys():
    errs = errors_of({"name": "x", "events": [{"at": 1, "contact": {"effector": "left_hand"}}]})
    assert errs == {"duration": "required key missing", "events[0].contact.enabled": "required key missing"}


@pytest.mark.parametrize("data, field", [
    (base(duration=float("nan")), "duration"),
    (base(duration=float("inf")), "duration"),
    (base(events=[{"at": float("nan"), "move": {"effector": "left_hand", "delta": [0, 0, 0.1]}}]), "events[0].at"),
    (base(events=[{"at": 1, "move": {"effector": "left_hand", "position": [0.5, float("nan"), 1.0]}}]),
     "events[0].move.position[1]"),
    (base(events=[{"at": 1, "override_force": {"left_foot": [0, 0, float("inf")]}}]),
     "events[0].override_force.left_foot[2]"),
    (base(initial={"contacts": ["left_foot", "right_foot", "left_hand"],
                   "normals": {"left_hand": [float("nan"), 0, 0]}}), "initial.normals.left_hand[0]"),
])
def test_nan_and_inf_are_rejected(data, field):
    errs = errors_of(data)
    assert list(errs) == [field] and "finite" in errs[field]


def test_nan_from_yaml_text_is_rejected():
    errs = errors_of("name: x\nduration: 5\nevents: [{at: 1, push: {effector: left_foot, normal_force: .nan}}]\n")
    assert list(errs) == ["events[0].push.normal_force"] and "finite" in errs["events[0].push.normal_force"]


@pytest.mark.parametrize("data, field", [
    (base(events=[{"at": 1, "move": {"effector": "left_hnd", "delta": [0, 0, 0.1]}}]), "events[0].move.effector"),
    (base(events=[{"at": 1, "contact": {"effector": "head", "enabled": True}}]), "events[0].contact.effector"),
    (base(events=[{"at": 1, "push": {"effector": "nose", "normal_force": 20}}]), "events[0].push.effector"),
    (base(events=[{"at": 1, "velocity": {"effector": "tail", "linear": [0, 0, 0], "duration": 1}}]),
     "events[0].velocity.effector"),
    (base(events=[{"at": 1, "override_force": {"left_foot": [0, 0, 400], "foot": [0, 0, 1]}}]),
     "events[0].override_force.foot"),
    (base(initial={"contacts": ["left_foot", "rightfoot"]}), "initial.contacts[1]"),
    (base(initial={"contacts": ["left_foot"], "normals": {"lefthand": [1, 0, 0]}}), "initial.normals.lefthand"),
    (base(model_error={"payload": {"effector": "hand", "mass": 1.0}}), "model_error.payload.effector"),
])
def test_unknown_effector_is_rejected(data, field):
    errs = errors_of(data)
    assert list(errs) == [field]
    assert errs[field].startswith("unknown effector") and "left_foot, right_foot, left_hand, right_hand" in errs[field]


def test_push_on_a_free_effector_is_rejected():
    errs = errors_of(base(events=[{"at": 2, "push": {"effector": "left_hand", "normal_force": 40}}]))
    assert errs == {"events[0].push.effector": "left_hand is not an enabled contact at t = 2.0 s (enable it first)"}


def test_push_follows_the_contact_states_in_time_order():
    enable = {"at": 3, "contact": {"effector": "left_hand", "enabled": True, "normal": [-1, 0, 0]}}
    disable = {"at": 5, "contact": {"effector": "left_hand", "enabled": False}}
    push = lambda t: {"at": t, "push": {"effector": "left_hand", "normal_force": 40}}  # noqa: E731
    parse_scenario(base(events=[push(4), disable, enable]))            # listed out of order, valid in time
    errs = errors_of(base(events=[enable, disable, push(6), push(2), push(4)]))
    assert set(errs) == {"events[2].push.effector", "events[3].push.effector"}
    assert errs["events[2].push.effector"] == "left_hand is not an enabled contact at t = 6.0 s (enable it first)"
    # a foot disabled by the scenario is no longer enabled either
    errs = errors_of(base(events=[{"at": 1, "contact": {"effector": "right_foot", "enabled": False}},
                                  {"at": 9, "push": {"effector": "right_foot", "normal_force": 300}}]))
    assert list(errs) == ["events[1].push.effector"]


def test_negative_push_force_is_rejected():
    errs = errors_of(base(events=[{"at": 1, "push": {"effector": "left_foot", "normal_force": -5}}]))
    assert errs == {"events[0].push.normal_force": "Input should be greater than or equal to 0, got -5"}


def test_push_force_outside_the_effector_bounds_is_rejected():
    errs = errors_of(base(events=[{"at": 1, "contact": {"effector": "left_hand", "enabled": True}},
                                  {"at": 2, "push": {"effector": "left_hand", "normal_force": 200}}]))
    assert errs == {"events[1].push.normal_force": "200.0 N is outside left_hand's bounds [10.0, 150.0] N"}


def test_event_after_the_end_is_rejected():
    errs = errors_of(base(duration=5.0, events=[{"at": 5.0, "move": {"effector": "left_hand", "delta": [0, 0, .1]}},
                                                {"at": 5.5, "move": {"effector": "left_hand", "delta": [0, 0, .1]}}]))
    assert errs == {"events[1].at": "5.5 s is after the end of the scenario (duration 5.0 s)"}


def test_negative_event_time_and_duration_are_rejected():
    errs = errors_of(base(duration=-1.0, events=[{"at": -0.1, "move": {"effector": "left_hand",
                                                                        "delta": [0, 0, 0.1]}}]))
    assert set(errs) == {"duration", "events[0].at"}
    assert errs["duration"].startswith("Input should be greater than 0")


@pytest.mark.parametrize("entry, field, text", [
    ({"type": "wall", "position": [0.6, 0, 1], "normal": [0, 0, 0]}, "world[0].normal", "normal must not be zero"),
    ({"type": "wall", "position": [0.6, 0], "normal": [-1, 0, 0]}, "world[0].position[2]", "too few values"),
    ({"type": "wall", "position": [0.6, 0, 1, 2], "normal": [-1, 0, 0]}, "world[0].position", "at most 3 items"),
    ({"type": "box", "size": [1, -1, 1], "position": [0, 0, 0]}, "world[0].size[1]", "greater than 0"),
    ({"type": "box", "size": [1, 1, 1], "position": [0, 0, 0], "friction": 0}, "world[0].friction", "greater than 0"),
    ({"type": "table", "position": [0, 0, 0]}, "world[0]", "does not match any of the expected tags"),
    ({"position": [0, 0, 0]}, "world[0]", "missing key 'type'"),
])
def test_bad_world_entry_is_rejected(entry, field, text):
    errs = errors_of(base(world=[{"type": "wall", "position": [0.6, 0, 1], "normal": [-1, 0, 0]}, entry]))
    field = field.replace("[0]", "[1]")
    assert list(errs) == [field] and text in errs[field]


def test_bad_controller_mode_is_rejected():
    errs = errors_of(base(controller="mpc", events=[{"at": 1, "controller": {"mode": "fast"}}]))
    assert set(errs) == {"controller", "events[0].controller.mode"}
    assert "'kinematic', 'open_loop', 'admittance' or 'seiko'" in errs["controller"]


def test_an_event_needs_exactly_one_action():
    errs = errors_of(base(events=[{"at": 1},
                                  {"at": 1, "push": {"effector": "left_foot", "normal_force": 100},
                                   "contact": {"effector": "left_foot", "enabled": False}}]))
    assert errs["events[0]"].endswith("got none")
    assert errs["events[1]"].endswith("got contact, push")


def test_move_needs_one_target():
    errs = errors_of(base(events=[{"at": 1, "move": {"effector": "left_hand"}},
                                  {"at": 1, "move": {"effector": "left_hand", "position": [1, 0, 1],
                                                     "delta": [0, 0, 1]}},
                                  {"at": 1, "move": {"effector": "left_hand", "orientation": [0, 0, 0, 0]}},
                                  {"at": 1, "move": {"effector": "left_hand", "delta": [0, 0, 1], "speed": 0}}]))
    assert errs["events[0].move"] == "give one of position, delta or orientation"
    assert errs["events[1].move"] == "give position or delta, not both"
    assert errs["events[2].move"] == "orientation: a quaternion of zero norm"
    assert errs["events[3].move.speed"].startswith("Input should be greater than 0")


def test_move_speed_above_the_robot_limit_is_rejected():
    errs = errors_of(base(events=[{"at": 1, "move": {"effector": "left_hand", "delta": [0, 0, 1], "speed": 0.5}}]))
    assert errs == {"events[0].move.speed": "0.5 m/s is above the limit 0.2 m/s"}


def test_moving_an_enabled_contact_is_rejected():
    errs = errors_of(base(events=[{"at": 1, "move": {"effector": "left_foot", "delta": [0, 0, 0.1]}}]))
    assert errs == {"events[0].move.effector": "left_foot is in contact at t = 1.0 s; disable it before moving it"}


def test_contact_values():
    errs = errors_of(base(events=[{"at": 1, "contact": {"effector": "left_hand", "enabled": "yes"}},
                                  {"at": 1, "contact": {"effector": "left_hand", "enabled": True,
                                                        "normal": [0, 0, 0]}}]))
    assert errs["events[0].contact.enabled"].startswith("Input should be a valid boolean")
    assert errs["events[1].contact.normal"] == "a normal of zero length"
    errs = errors_of(base(events=[{"at": 1, "contact": {"effector": "left_foot", "enabled": True,
                                                        "normal": [0, 0, 1]}}]))
    assert errs == {"events[0].contact.normal": "left_foot is a plane contact: its normal is its frame z"}


def test_initial_contacts_need_a_support_and_normals_only_for_their_point_contacts():
    errs = errors_of(base(initial={"contacts": ["left_hand"]}))
    assert errs == {"initial.contacts": "no support contact enabled (one of left_foot, right_foot): "
                                        "the robot cannot stand"}
    errs = errors_of(base(initial={"contacts": ["left_foot"], "normals": {"left_hand": [1, 0, 0],
                                                                          "left_foot": [0, 0, 1]}}))
    assert errs == {"initial.normals.left_hand": "left_hand is not in initial.contacts",
                    "initial.normals.left_foot": "left_foot is a plane contact: its normal is its frame z"}


def test_override_force_needs_contacts_in_the_problem():
    errs = errors_of(base(events=[{"at": 1, "override_force": {"left_hand": [0, 0, 10]}}]))
    assert errs == {"events[0].override_force.left_hand": "left_hand is not in contact at t = 1.0 s"}


def test_unknown_robot_is_rejected():
    errs = errors_of(base(robot="atlas"))
    assert errs == {"robot": "unknown robot 'atlas' (shipped: g1, talos)"}


def test_numbers_given_as_strings_are_rejected():
    errs = errors_of(base(duration="10"))
    assert list(errs) == ["duration"] and errs["duration"].startswith("Input should be a valid number")


def test_robot_info_from_config_matches_the_loaded_robot(robot):
    assert RobotInfo.from_config("talos") == RobotInfo.from_robot(robot)


def test_error_source_is_the_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(base(duration=0)))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.source == str(path) and list(dict(info.value.errors)) == ["duration"]


def test_scenario_is_immutable():
    scn = parse_scenario(base())
    with pytest.raises(Exception, match="frozen"):
        scn.duration = 3.0
    assert isinstance(scn, Scenario)


# --- initial values, angular speeds, controller override -------------------------------------------
def test_zero_initial_normal_is_rejected():
    errs = errors_of(base(initial={"contacts": ["left_foot", "right_foot", "left_hand"],
                                   "normals": {"left_hand": [0, 0, 0]}}))
    assert errs == {"initial.normals.left_hand": "a normal of zero length"}
    errs = errors_of(base(initial={"contacts": ["left_foot", "right_foot", "left_hand"],
                                   "normals": {"left_hand": [1e-9, 0, 0]}}))
    assert errs == {"initial.normals.left_hand": "a normal of zero length"}
    errs = errors_of(base(initial={"contacts": ["left_foot", "right_foot", "left_hand"],
                                   "normals": {"left_hand": [0, 0, 0.5]}}))      # a unit vector (issue 15)
    assert errs == {"initial.normals.left_hand": "a contact normal must be a unit vector (norm 1 ± 0.001), "
                                                 "got norm 0.5"}
    scn = parse_scenario(base(initial={"contacts": ["left_foot", "right_foot", "left_hand"],
                                       "normals": {"left_hand": [0, 0, 1.0005]}}))   # within 0.001 of unit
    assert scn.initial.normals == {"left_hand": (0.0, 0.0, 1.0005)}


@pytest.mark.parametrize("value, text", [
    ("0.5", "Input should be a valid number, got '0.5'"),
    (True, "Input should be a valid number, got True"),
    (float("nan"), "must be a finite number (NaN or inf given): nan"),
    (float("-inf"), "must be a finite number (NaN or inf given): -inf"),
])
def test_initial_joint_angles_must_be_finite_numbers(value, text):
    errs = errors_of(base(initial={"joints": {"torso_1_joint": 0.1, "arm_right_4_joint": value}}))
    assert errs == {"initial.joints.arm_right_4_joint": text}


def test_initial_joint_angle_from_yaml_text_must_be_a_number():
    errs = errors_of("name: x\nduration: 5\ninitial: {joints: {arm_right_4_joint: '-0.5', torso_1_joint: yes}}\n")
    assert errs == {"initial.joints.arm_right_4_joint": "Input should be a valid number, got '-0.5'",
                    "initial.joints.torso_1_joint": "Input should be a valid number, got True"}


def test_unknown_initial_joint_and_angle_outside_its_limits_are_rejected(robot):
    i = robot.joint_names.index("arm_right_4_joint")
    lo, hi = robot.position_lower[i], robot.position_upper[i]     # rad, URDF limits less the margins
    assert -2.1 < lo < hi < 0.0
    errs = errors_of(base(initial={"joints": {"arm_right_4": -0.5, "arm_right_4_joint": hi + 0.01,
                                              "leg_left_2_joint": 0.1, "nose_joint": 0.0}}))
    assert errs == {
        "initial.joints.arm_right_4": "unknown joint 'arm_right_4'; did you mean 'arm_right_4_joint'?",
        "initial.joints.arm_right_4_joint": f"{hi + 0.01} rad is outside arm_right_4_joint's limits "
                                            f"[{lo:.3f}, {hi:.3f}] rad",
        "initial.joints.nose_joint": "unknown joint 'nose_joint' (32 joints, e.g. 'leg_left_1_joint')",
    }
    errs = errors_of(base(initial={"joints": {"arm_right_4_joint": lo - 1e-3}}))
    assert list(errs) == ["initial.joints.arm_right_4_joint"]
    scn = parse_scenario(base(initial={"joints": {"arm_right_4_joint": lo, "torso_1_joint": 0}}))  # bounds included
    assert scn.initial.joints == {"arm_right_4_joint": lo, "torso_1_joint": 0.0}


def test_joint_limits_are_checked_with_a_loaded_robots_info_too(robot):
    scn = Scenario.model_validate(base(initial={"joints": {"torso_1_joint": 2.0}}))
    assert check_scenario(scn, RobotInfo.from_robot(robot))[0][0] == "initial.joints.torso_1_joint"


def test_angular_speed_above_the_robot_limit_is_rejected(robot):
    assert robot.commands.max_velocity[1] == 1.0                  # rad/s
    errs = errors_of(base(events=[
        {"at": 1, "move": {"effector": "left_hand", "orientation": [0, 0, 0, 1], "angular_speed": 50}},
        {"at": 1, "velocity": {"effector": "right_hand", "linear": [0, 0, 0], "angular": [0, 3, 4], "duration": 1}},
        {"at": 2, "velocity": {"effector": "left_hand", "linear": [0, 0.3, 0], "angular": [0, 0, 1.2],
                               "duration": 1}},
    ]))
    assert errs == {"events[0].move.angular_speed": "50.0 rad/s is above the limit 1.0 rad/s",
                    "events[1].velocity.angular": "5.0 rad/s is above the limit 1.0 rad/s",
                    "events[2].velocity.linear": "0.3 m/s is above the limit 0.2 m/s",
                    "events[2].velocity.angular": "1.2 rad/s is above the limit 1.0 rad/s"}
    parse_scenario(base(events=[                                   # at the limits: valid
        {"at": 1, "move": {"effector": "left_hand", "orientation": [0, 0, 0, 1], "angular_speed": 1.0}},
        {"at": 1, "velocity": {"effector": "right_hand", "linear": [0, 0, 0.2], "angular": [0, 0.6, 0.8],
                               "duration": 1}},
    ]))


def test_robot_info_has_both_speed_limits_and_the_joint_limits(robot):
    info = RobotInfo.from_config("talos")
    assert (info.max_speed, info.max_angular_speed) == robot.commands.max_velocity == (0.2, 1.0)
    limits = info.joint_limits
    assert list(limits) == robot.joint_names and limits == RobotInfo.from_robot(robot).joint_limits
    i = robot.joint_names.index("leg_left_4_joint")
    assert limits["leg_left_4_joint"] == (robot.position_lower[i], robot.position_upper[i])


def test_controller_gains_torque_limits_must_be_a_boolean():
    errs = errors_of(base(controller_gains={"torque_limits": "yes", "gain_d": -1}))
    assert set(errs) == {"controller_gains.torque_limits", "controller_gains.gain_d"}
    assert errs["controller_gains.torque_limits"].startswith("Input should be a valid boolean")


def test_with_controller_keeps_a_physics_start_and_replaces_the_switches():
    scn = load_scenario("inconsistent_reference")
    assert scn.controller == "open_loop" and [e.action.mode for e in scn.events if e.kind == "controller"] == ["seiko"]
    adm = scn.with_controller("admittance")
    assert adm.controller == "open_loop"
    assert [(e.at, e.action.mode) for e in adm.events if e.kind == "controller"] == [(6.0, "admittance")]
    assert [e for e in adm.events if e.kind != "controller"] == [e for e in scn.events if e.kind != "controller"]
    assert load_scenario("wall_push").with_controller("open_loop").controller == "open_loop"   # no switches


def test_with_controller_kinematic_makes_the_whole_run_kinematic():
    kin = load_scenario("inconsistent_reference").with_controller("kinematic")
    assert kin.controller == "kinematic"
    assert [e.action.mode for e in kin.events if e.kind == "controller"] == ["kinematic"]
    scn = parse_scenario(base(events=[{"at": 1, "controller": {"mode": "open_loop"}}]))   # a kinematic start
    assert scn.with_controller("seiko").controller == "seiko"
