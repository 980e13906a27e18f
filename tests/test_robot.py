"""The Talos description (controller/robot.py + controller/robots/talos.toml).

Every number is checked against an independent source: the URDF file itself (parsed here with
ElementTree, not through Pinocchio), the SEIKO reference values (seiko-papers.md §1.4,
seiko-reference-implementation.md §6.4) or an explicit forward-kinematics computation.
"""

from __future__ import annotations

import copy
import fnmatch
import math
import tomllib
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop import controller
from seiko_teleop.controller.robot import ROBOTS_DIR, RobotConfigError, robot_from_config

DEG15 = math.radians(15.0)  # rad, SEIKO joint-position margin (seiko-reference-implementation.md §6.3)


@pytest.fixture(scope="module")
def urdf_joints(robot):
    """{joint name: (type, lower, upper, velocity, effort)} read from the URDF XML directly."""
    root = ET.parse(robot.urdf_path).getroot()
    out = {}
    for j in root.findall("joint"):
        lim = j.find("limit")
        vals = tuple(float(lim.get(k)) for k in ("lower", "upper", "velocity", "effort")) if lim is not None else None
        out[j.get("name")] = (j.get("type"), vals)
    return out


@pytest.fixture(scope="module")
def shipped_cfg():
    with open(ROBOTS_DIR / "talos.toml", "rb") as f:
        return tomllib.load(f)


def frame_pose(robot, q, frame):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return data.oMf[robot.model.getFrameId(frame)]


# --- dimensions -------------------------------------------------------------------------------

def test_dimensions_match_the_urdf(robot, urdf_joints):
    actuated = [n for n, (kind, _) in urdf_joints.items() if kind != "fixed"]
    assert len(actuated) == 32
    assert robot.n == 32
    assert robot.nq == 7 + 32 == 39          # free flyer: 3 position + 4 quaternion
    assert robot.nv == 6 + 32 == 38
    assert sorted(robot.joint_names) == sorted(actuated)
    # Pinocchio joint order: joint i sits at q[7 + i], v[6 + i]
    for i, name in enumerate(robot.joint_names):
        jm = robot.model.joints[robot.model.getJointId(name)]
        assert (jm.idx_q, jm.idx_v) == (7 + i, 6 + i)


def test_total_mass_is_the_sum_of_urdf_link_masses(robot):
    root = ET.parse(robot.urdf_path).getroot()
    mass = sum(float(link.find("inertial/mass").get("value"))
               for link in root.findall("link") if link.find("inertial") is not None)
    assert robot.total_mass == pytest.approx(mass, abs=1e-9)   # kg
    assert 80.0 < robot.total_mass < 100.0                      # Talos ≈ 90 kg


# --- effectors --------------------------------------------------------------------------------

def test_effectors_kinds_frames_and_wrench_layout(robot):
    expected = [("left_foot", "plane", "left_sole_link", True), ("right_foot", "plane", "right_sole_link", True),
                ("left_hand", "point", "left_hand_contact", False),
                ("right_hand", "point", "right_hand_contact", False)]
    assert robot.effector_names == [e[0] for e in expected]     # config order = stacked-wrench order
    for name, kind, frame, support in expected:
        e = robot.effector(name)
        assert (e.kind, e.frame, e.support) == (kind, frame, support)
        assert robot.model.frames[robot.frame_ids[name]].name == frame
        assert e.size == (6 if kind == "plane" else 3)
    assert robot.wrench_slices() == {"left_foot": slice(0, 6), "right_foot": slice(6, 12),
                                     "left_hand": slice(12, 15), "right_hand": slice(15, 18)}
    assert robot.wrench_size == 18
    with pytest.raises(KeyError, match="left_knee"):
        robot.effector("left_knee")


def test_effector_contact_parameters_follow_seiko(robot):
    """Paper §1.4 [code] values: μ 0.6, CoP box ±4 cm × ±3 cm, feet 100–1000 N at 60 N/s, hands 10–150 N at 10 N/s."""
    for foot in ("left_foot", "right_foot"):
        e = robot.effector(foot)
        assert e.friction == 0.6
        assert e.cop_half_size == (0.04, 0.03)              # m
        assert (e.normal_force_min, e.normal_force_max) == (100.0, 1000.0)   # N
        np.testing.assert_array_equal(e.rate_limits, [60.0, 60.0, 60.0, 2.4, 2.4, 2.4])  # N/s, N·m/s
        # the CoP box is inside the sole rectangle
        assert all(c < s for c, s in zip(e.cop_half_size, e.sole_half_size))
    for hand in ("left_hand", "right_hand"):
        e = robot.effector(hand)
        assert e.friction == 0.6
        assert (e.normal_force_min, e.normal_force_max) == (10.0, 150.0)
        np.testing.assert_array_equal(e.rate_limits, [10.0, 10.0, 10.0])


@pytest.mark.parametrize("side", ["left", "right"])
def test_hand_contact_frames_are_13cm_below_the_gripper_base(robot, side):
    """The added frame is the gripper base frame translated by [0, 0, −0.13] m in that frame."""
    name = f"{side}_hand_contact"
    frame = robot.model.frames[robot.model.getFrameId(name)]
    parent = robot.model.frames[robot.model.getFrameId(f"gripper_{side}_base_link")]
    assert frame.type == pin.FrameType.OP_FRAME
    assert frame.parentJoint == parent.parentJoint
    rng = np.random.default_rng(1)
    for q in (robot.q_default, pin.integrate(robot.model, robot.q_default, 0.3 * rng.normal(size=robot.nv))):
        hand = frame_pose(robot, q, name)
        gripper = frame_pose(robot, q, f"gripper_{side}_base_link")
        expected = gripper.translation + gripper.rotation @ np.array([0.0, 0.0, -0.13])
        np.testing.assert_allclose(hand.translation, expected, atol=1e-12)   # m
        np.testing.assert_allclose(hand.rotation, gripper.rotation, atol=1e-12)


# --- joint parameters -------------------------------------------------------------------------

def test_stiffness_per_seiko(robot):
    """N·m/rad, SEIKO TalosDOFs.h StiffnessJoint (seiko-reference-implementation.md §6.4)."""
    expected = {"leg_*": 5000.0, "torso_*": 10000.0, "arm_*_1_joint": 10000.0, "arm_*_2_joint": 10000.0,
                "arm_*_4_joint": 10000.0, "arm_*_3_joint": 5000.0, "arm_*_5_joint": 3000.0,
                "arm_*_6_joint": 3000.0, "arm_*_7_joint": 3000.0, "head_*": 300.0, "gripper_*": 1000.0}
    for name, k in zip(robot.joint_names, robot.stiffness):
        matches = [v for pat, v in expected.items() if fnmatch.fnmatchcase(name, pat)]
        assert len(matches) == 1, name
        assert k == matches[0], name
    legs = [i for i, n in enumerate(robot.joint_names) if n.startswith("leg_")]
    assert len(legs) == 12 and np.all(robot.stiffness[legs] == 5000.0)


def test_limits_have_margins_inside_the_urdf_range(robot, urdf_joints):
    for i, name in enumerate(robot.joint_names):
        _, (lo, hi, vel, eff) = urdf_joints[name]
        if name == "torso_2_joint":
            margin = 0.7 * DEG15           # SEIKO: torso_2 margin × 0.7
        elif name.startswith("head_"):
            margin = 0.05
        elif name.startswith("gripper_"):
            margin = 0.02
        else:
            margin = DEG15
        assert robot.position_lower[i] == pytest.approx(lo + margin, abs=1e-4), name   # rad
        assert robot.position_upper[i] == pytest.approx(hi - margin, abs=1e-4), name
        assert lo < robot.position_lower[i] < robot.position_upper[i] < hi, name
        assert robot.velocity_limit[i] == pytest.approx(0.2 * vel, rel=1e-12), name   # rad/s, 0.2 × URDF
        assert robot.effort_limit[i] == pytest.approx(eff, rel=1e-12), name           # N·m
        assert robot.torque_limit[i] == pytest.approx(0.65 * eff, rel=1e-12), name    # N·m, 0.65 × URDF
    assert robot.controller_torque_ratio == 0.75


# --- default posture --------------------------------------------------------------------------

def test_default_posture_within_limits_soles_on_floor_centred(robot):
    q = robot.q_default
    assert q.shape == (39,)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(q[3:7], [0, 0, 0, 1], atol=1e-12)         # base upright, facing +x
    qj = robot.joints_q(q)
    assert np.all(qj >= robot.position_lower) and np.all(qj <= robot.position_upper)
    left, right = frame_pose(robot, q, "left_sole_link"), frame_pose(robot, q, "right_sole_link")
    for sole in (left, right):
        assert abs(sole.translation[2]) < 1e-9                             # m, on z = 0
        assert np.linalg.norm(pin.log3(sole.rotation)) < 1e-3              # rad, flat and facing +x
    np.testing.assert_allclose((left.translation + right.translation)[:2] / 2, [0, 0], atol=1e-9)  # centred
    assert left.translation[1] > 0.05 and right.translation[1] < -0.05    # left foot on +y
    # the hands are above the floor, in front of the base
    for hand in ("left_hand_contact", "right_hand_contact"):
        assert frame_pose(robot, q, hand).translation[2] > 0.5


def test_timing_and_command_settings(robot):
    assert robot.dt == 0.002                         # s, 500 Hz
    assert robot.startup_ramp == 2.0                 # s
    c = robot.commands
    assert c.clamp_radius == (0.03, 0.2)             # m, rad
    assert c.max_velocity == (0.2, 1.0) and c.max_acceleration == (2.0, 3.0)
    assert c.cutoff_hz == 2.0 and c.push_force_rate == 10.0 and c.push_force_clamp == 5.0


def test_shipped_config_rebuilds_the_same_robot(robot, shipped_cfg):
    r2 = robot_from_config(copy.deepcopy(shipped_cfg))
    np.testing.assert_array_equal(r2.q_default, robot.q_default)
    np.testing.assert_array_equal(r2.stiffness, robot.stiffness)
    assert r2.effectors == robot.effectors


# --- malformed configs ------------------------------------------------------------------------

def _effector(cfg, name):
    return next(e for e in cfg["effectors"] if e["name"] == name)


MALFORMED = {
    # (edit, text that the message must contain)
    "bad kind": (lambda c: _effector(c, "left_hand").update(kind="sphere"), "effectors[left_hand].kind"),
    "unknown frame": (lambda c: _effector(c, "right_foot").update(frame="right_sole_lnk"),
                      "effectors[right_foot].frame"),
    "unknown extra-frame parent": (lambda c: c["model"]["extra_frames"][0].update(parent_frame="no_such_link"),
                                   "model.extra_frames.parent_frame"),
    "missing friction": (lambda c: _effector(c, "left_foot").pop("friction"), "effectors[left_foot].friction"),
    "wrong wrench_weight_shape length": (lambda c: _effector(c, "left_hand").update(wrench_weight_shape=[1, 1]),
                                         "effectors[left_hand].wrench_weight_shape"),
    "no stiffness pattern for a joint": (lambda c: c["joints"]["stiffness"].pop("head_*"), "joints.stiffness"),
    "default outside limits": (lambda c: c["joints"]["default_position"].update({"leg_*_4_joint": 3.0}),
                               "joints.default_position"),
    "margin empties a range": (lambda c: c["joints"]["position_margin"].update({"torso_2_joint": 1.0}),
                               "joints.position_margin"),
    "missing effectors": (lambda c: c.pop("effectors"), "effectors"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_config_names_the_key(shipped_cfg, case):
    edit, key = MALFORMED[case]
    cfg = copy.deepcopy(shipped_cfg)
    edit(cfg)
    with pytest.raises(RobotConfigError) as info:
        robot_from_config(cfg)
    assert key in str(info.value)


# Malformations the loader reads with plain indexing / unpacking: the contract ("the message names
# the key", RobotConfigError) must hold for them too.
MALFORMED_UNCHECKED = {
    "missing joints.stiffness table": (lambda c: c["joints"].pop("stiffness"), "joints.stiffness"),
    "missing limits.velocity_ratio": (lambda c: c["limits"].pop("velocity_ratio"), "limits.velocity_ratio"),
    "missing commands.clamp_radius": (lambda c: c["commands"].pop("clamp_radius"), "commands.clamp_radius"),
    "normal_force with one value": (lambda c: _effector(c, "left_foot").update(normal_force=[100.0]),
                                    "effectors[left_foot].normal_force"),
}


@pytest.mark.parametrize("case", list(MALFORMED_UNCHECKED))
def test_malformed_config_unchecked_keys_raise_robot_config_error(shipped_cfg, case):
    edit, key = MALFORMED_UNCHECKED[case]
    cfg = copy.deepcopy(shipped_cfg)
    edit(cfg)
    with pytest.raises(RobotConfigError) as info:
        robot_from_config(cfg)
    assert key in str(info.value)


def test_unknown_robot_name_lists_the_shipped_ones():
    with pytest.raises(FileNotFoundError, match="talos"):
        controller.load_robot("no_such_robot")
