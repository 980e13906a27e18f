"""The point hand's force estimated from joint torques (controller/torque_force.py; reference §5.3
step 3) against MuJoCo's contact force on a static push, its selection per effector in the robot
config, and the ``--plant`` choice on the CLI. Real MuJoCo; units N, N·m, m."""

from __future__ import annotations

import copy
import json

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop.controller.estimation import Measurements, WrenchEstimator
from seiko_teleop.controller.robot import RobotConfigError, load_robot, robot_from_config
from seiko_teleop.controller.torque_force import JointTorqueForce, torque_force_estimators
from seiko_teleop.server.cli import main
from seiko_teleop.sim import Simulation, Wall
from tests.mujoco_contacts import contact_force_on_hand

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
ARM4 = [f"arm_right_{i}_joint" for i in range(1, 5)]      # the reference's 4 joints (ball hand)
ARM7 = [f"arm_right_{i}_joint" for i in range(1, 8)]


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def pushed_hand(robot, model_error=None, hand="right_hand", depth=0.01):
    """The hand commanded ``depth`` m into a wall in front of it (normal −x), held 2 s."""
    model, data = robot.model, robot.model.createData()
    q0 = robot.q_default
    fid = robot.frame_ids[hand]
    pin.framesForwardKinematics(model, data, q0)
    p = data.oMf[fid].translation
    radius = robot.effectors[hand].contact_radius
    wall = Wall(type="wall", position=(p[0] + radius, p[1], p[2]), normal=(-1.0, 0.0, 0.0), size=(0.5, 0.5))
    sim = Simulation(robot, world=[wall], model_error=model_error)
    arm = [model.joints[j].idx_v for j in model.supports[model.frames[fid].parentJoint]
           if model.names[j].startswith("arm")]
    J = pin.computeFrameJacobian(model, data, q0, fid, LWA)[:3, arm]
    dtheta = np.zeros(robot.n)
    dtheta[np.array(arm) - 6] = np.linalg.pinv(J) @ np.array([depth, 0.0, 0.0])
    sim.step(0.5)
    for k in range(1, 501):
        sim.set_joint_commands(q0[7:] + dtheta * k / 500)
        sim.step()
    sim.step(2.0)
    return sim


def hand_rotation(robot, q, hand):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return data.oMf[robot.frame_ids[hand]].rotation


def test_hand_force_from_arm_torques_matches_mujocos_contact_force(robot):
    """Ideal plant, right hand pushed 1 cm into a wall (≈ 34 N): the least-squares force from the
    4 (reference) or 7 arm joint torques is within 1 N of MuJoCo's contact force (measured 0.6 N:
    the contact acts on the sphere's surface, 3 cm from the frame the estimate assumes)."""
    sim = pushed_hand(robot)
    r = sim.read_sensors()
    q = sim.q_pinocchio()
    R = hand_rotation(robot, q, "right_hand")
    truth = contact_force_on_hand(sim, "right_hand")
    assert -truth[0] > 25.0                                          # N, the wall pushes back
    for joints in (ARM4, ARM7):
        f = JointTorqueForce(robot, "right_hand", joints).estimate(q, r.joint_torques)
        assert np.linalg.norm(R @ f - truth) < 1.0, (joints, R @ f, truth)   # N
    # from what the robot measures (IMU orientation, joint encoders) instead of the true q
    qm = robot.q_default.copy()
    qm[3:7], qm[7:] = r.imu_quaternion, r.joint_positions
    f = JointTorqueForce(robot, "right_hand", ARM4).estimate(qm, r.joint_torques)
    assert np.linalg.norm(R @ f - truth) < 1.0


def test_hand_force_from_noisy_torques_on_the_realistic_plant(robot):
    """Realistic plant (+6.75 % mass the model does not know, 0.3 N·m torque noise): the estimate,
    averaged over 0.5 s, stays within 3 N of the contact force (measured ≈ 1.5 N, mostly the
    arm's unmodelled weight)."""
    sim = pushed_hand(robot, {"preset": "realistic"})
    est = JointTorqueForce(robot, "right_hand", ARM4)
    f, truth = [], []
    for _ in range(250):
        sim.step()
        r = sim.read_sensors()
        q = robot.q_default.copy()
        q[3:7], q[7:] = r.imu_quaternion, r.joint_positions
        f.append(hand_rotation(robot, sim.q_pinocchio(), "right_hand") @ est.estimate(q, r.joint_torques))
        truth.append(contact_force_on_hand(sim, "right_hand"))
    err = np.linalg.norm(np.mean(f, axis=0) - np.mean(truth, axis=0))
    assert err < 3.0, (np.mean(f, axis=0), np.mean(truth, axis=0))


def torque_config(robot, **keys):
    cfg = copy.deepcopy(robot.raw)
    for e in cfg["effectors"]:
        if e["name"] == "right_hand":
            e.update(keys)
    return cfg


def test_the_effector_key_makes_the_controller_read_the_torque_estimate(robot):
    """``force_source = "joint_torques"`` on the right hand: the controller's measured force
    (WrenchEstimator.read, contact frame) is the torque estimate, not the hand sensor's value."""
    tr = robot_from_config(torque_config(robot, force_source="joint_torques", force_joints=ARM4))
    assert list(torque_force_estimators(tr)) == ["right_hand"] and torque_force_estimators(robot) == {}
    sim = pushed_hand(robot)
    r = sim.read_sensors()
    r.wrenches["right_hand"] = np.array([100.0, 100.0, 100.0])       # a wrong sensor: ignored
    m = Measurements(r.time, r.joint_positions, r.joint_torques, r.wrenches, r.imu_quaternion, r.imu_angular_velocity)
    rotations = {name: np.eye(3) for name in tr.effectors}
    est = WrenchEstimator(tr)
    read = est.update_read(m, rotations)[tr.wrench_slices()["right_hand"]]
    truth = contact_force_on_hand(sim, "right_hand")
    assert np.linalg.norm(read - truth) < 1.0                         # N (contact frame = world here)
    plain = WrenchEstimator(robot).update_read(m, rotations)[robot.wrench_slices()["right_hand"]]
    assert np.linalg.norm(plain - truth) > 50.0                       # the F/T path reads the sensor


@pytest.mark.parametrize("keys, field", [
    ({"force_source": "strain"}, "force_source"),
    ({"force_source": "joint_torques"}, "force_joints"),
    ({"force_source": "joint_torques", "force_joints": ARM4[:2]}, "force_joints"),
    ({"force_source": "joint_torques", "force_joints": ["arm_right_1_joint", "arm_right_9_joint", "x"]},
     "force_joints"),
    ({"force_source": "joint_torques", "force_joints": ["leg_left_1_joint", "leg_left_2_joint", "leg_left_3_joint"]},
     "force_joints"),
    ({"force_joints": ARM4}, "force_joints"),
])
def test_bad_force_source_keys_are_rejected_naming_the_field(robot, keys, field):
    with pytest.raises(RobotConfigError, match=rf"effectors\[right_hand\]\.{field}"):
        torque_force_estimators(robot_from_config(torque_config(robot, **keys)))


def test_cli_plant_flag(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["scenario", "run", "foot_lift", "--controller", "open_loop", "--plant", "realistic",
                 "--duration", "0.2", "--metrics", str(out)]) == 0
    assert json.loads(out.read_text())["sim_time_s"] == pytest.approx(0.2, abs=0.003)
    assert main(["scenario", "run", "foot_lift", "--plant", "wet", "--duration", "0.2"]) == 2
    assert "--plant: unknown preset 'wet'" in capsys.readouterr().err
