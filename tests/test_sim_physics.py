"""Physics of the simulated robot checked against independent computations (Pinocchio, hand-worked
statics): standing, one foot, hand on a wall, pushes, payloads, model errors, signs, IMU, falls and
determinism (issue 3). Units: N, N·m, m, kg, s."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop.controller.geometry import frame_from_normal
from seiko_teleop.controller.robot import load_robot
from seiko_teleop.sim import Disturbance, ModelError, Payload, Simulation, Wall
from seiko_teleop.sim.postures import hold_commands, one_foot_posture
from tests import paper_runs
from tests.mujoco_contacts import contact_force_on_hand

G = 9.81
FEET = ("left_foot", "right_foot")
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def below_sensor_mass(robot, effector: str) -> float:
    """kg of the links at/below an effector's F/T sensor (Pinocchio inertias of its joint subtree)."""
    m = robot.model
    j = m.frames[m.getFrameId(robot.effectors[effector].ft_sensor_frame)].parentJoint
    return float(sum(m.inertias[k].mass for k in m.subtrees[j]))


def weight_above_sensors(robot, mass_scale: float = 1.0) -> float:
    """N: total weight minus the weight below the foot sensors (computed from Pinocchio)."""
    below = sum(below_sensor_mass(robot, e) for e in FEET)
    return (robot.total_mass - below) * mass_scale * G


def run_mean(sim, seconds: float, fn) -> np.ndarray:
    """Mean of ``fn(readings)`` over ``seconds`` of control periods."""
    out = []
    for _ in range(int(round(seconds / sim.control_dt))):
        sim.step()
        out.append(fn(sim.read_sensors()))
    return np.mean(out, axis=0)


def sum_fz(r) -> float:
    return r.wrenches["left_foot"][2] + r.wrenches["right_foot"][2]


def feet_stack(r) -> np.ndarray:
    return np.concatenate([r.wrenches[e] for e in FEET])


def ramp_commands(sim, a, b, seconds):
    n = int(round(seconds / sim.control_dt))
    for k in range(1, n + 1):
        sim.set_joint_commands(a + (b - a) * k / n)
        sim.step()


def sole_positions(robot, sim) -> np.ndarray:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, sim.q_pinocchio())
    return np.array([data.oMf[robot.frame_ids[e]].translation for e in FEET])


#: s of standing per robot (G1's run is kept short: the suite's time)
STANDING_SECONDS = {"talos": 20.0, "g1": 8.0}


@pytest.mark.parametrize("name", list(STANDING_SECONDS))
def test_standing_stays_up_and_soles_carry_the_weight(name):
    """Held at θ = q + K⁻¹τ (sim/postures.py; G1's soft joints sag and tip it over from θ = q)."""
    robot = paper_runs.robot(name)
    sim = Simulation(robot)
    sim.set_joint_commands(hold_commands(robot, robot.q_default, list(FEET)))
    p0 = sim.ground_truth().base_position
    soles0 = sole_positions(robot, sim)
    drift = 0.0
    seconds = STANDING_SECONDS[name]
    for _ in range(round(seconds) - 1):
        sim.step(1.0)
        drift = max(drift, np.linalg.norm(sim.ground_truth().base_position - p0))
    fz = run_mean(sim, 1.0, sum_fz)
    gt = sim.ground_truth()
    assert sim.time == pytest.approx(seconds)
    assert not gt.fell and gt.min_base_height > 0.99 * robot.q_default[2]
    assert drift < 0.01                                        # m
    soles = sole_positions(robot, sim)
    assert np.max(np.abs(soles[:, :2] - soles0[:, :2])) < 1e-4  # m: no slip
    assert np.all(soles[:, 2] > -2e-4)                         # m: sinks < 0.2 mm into the floor
    expected = weight_above_sensors(robot)                    # Talos ≈ 854.1 N of 885.6 N; G1 ≈ 315 N of 327 N
    assert abs(fz - expected) / expected < 1e-3               # 0.1 %
    assert abs(fz - expected) < 0.3                           # N (measured ≈ 0.001 N)
    r = sim.read_sensors()
    for e in FEET:
        w = r.wrenches[e]
        assert w[2] > 0.4 * expected                          # supporting: fz > 0 on each foot
        cop = np.array([-w[4], w[3]]) / w[2]
        assert np.all(np.abs(cop) < 0.02)                     # m, under the ankle
    assert np.all(np.abs(r.joint_velocities) < 1e-3)          # rad/s: at rest


def test_one_foot_stance_reads_the_weight_above_the_sensor_under_the_ankle(robot):
    """Pinocchio IK: CoM over the left sole, then the right foot lifted 5 cm; commands hold the
    postures on the flexible joints (θ = q + τ/K). Signs worked by hand: the loaded sole has
    fz ≈ weight above its sensor > 0; the lifted foot's sensor reads minus its own foot's weight;
    the CoP ``[−τy/fz, τx/fz]`` is the projection of the CoM of the links above the sensor."""
    q_shift = one_foot_posture(robot, "left_foot", 0.05, shift_only=True)
    q_lift = one_foot_posture(robot, "left_foot", 0.05, q0=q_shift)
    th_shift = hold_commands(robot, q_shift, ["left_foot"])
    th_lift = hold_commands(robot, q_lift, ["left_foot"])
    sim = Simulation(robot)
    ramp_commands(sim, robot.q_default[7:], th_shift, 2.0)
    sim.step(0.5)
    ramp_commands(sim, th_shift, th_lift, 1.0)
    sim.step(2.5)
    w = run_mean(sim, 1.0, feet_stack)
    left, right = w[:6], w[6:]
    m_left, m_right = below_sensor_mass(robot, "left_foot"), below_sensor_mass(robot, "right_foot")
    expected = (robot.total_mass - m_left) * G                # ≈ 869.8 N
    assert left[2] == pytest.approx(expected, rel=0.01)
    assert right[2] == pytest.approx(-m_right * G, abs=0.5)  # the lifted foot hangs on its sensor
    assert np.all(np.abs(right[[0, 1, 3, 4, 5]]) < 0.5)
    cop = np.array([-left[4], left[3]]) / left[2]
    assert np.linalg.norm(cop) < 0.02                         # m, under the ankle (sole origin)
    # CoP = CoM of everything above the left sensor, projected (Pinocchio, at the true posture)
    model, data = robot.model, robot.model.createData()
    q = sim.q_pinocchio()
    c = pin.centerOfMass(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    j = model.frames[robot.frame_ids["left_foot"]].parentJoint
    foot = model.inertias[j]
    c_above = (robot.total_mass * c - foot.mass * data.oMi[j].act(foot.lever)) / (robot.total_mass - foot.mass)
    sole = data.oMf[robot.frame_ids["left_foot"]]
    cop_world = sole.act(np.array([cop[0], cop[1], 0.0]))
    assert np.linalg.norm(cop_world[:2] - c_above[:2]) < 0.005   # m
    lifted = data.oMf[robot.frame_ids["right_foot"]].translation[2]
    assert 0.04 < lifted < 0.06                                # m above the floor
    assert not sim.ground_truth().fell


def test_hand_pressed_on_a_wall_matches_the_servo_deflection(robot):
    """The left hand is pushed 1 cm into a wall in front (normal −x, toward the robot). The force
    measured at the hand equals the one implied by the servo torques τ = K(θ − q) − kv·q̇ through
    the arm Jacobian (least squares on the torso and arm rows of g(q) − Jᵀw = τ), and MuJoCo's own
    contact force; it points along the wall normal."""
    model, data = robot.model, robot.model.createData()
    q0 = robot.q_default
    fid = robot.frame_ids["left_hand"]
    pin.framesForwardKinematics(model, data, q0)
    ph = data.oMf[fid].translation.copy()
    radius = robot.effectors["left_hand"].contact_radius
    normal = np.array([-1.0, 0.0, 0.0])
    wall = Wall(type="wall", position=(ph[0] + radius, ph[1], ph[2]), normal=tuple(normal), size=(0.5, 0.5))
    sim = Simulation(robot, world=[wall])
    jid = model.frames[fid].parentJoint
    arm = [model.joints[j].idx_v for j in model.supports[jid] if model.names[j].startswith("arm")]
    J = pin.computeFrameJacobian(model, data, q0, fid, LWA)[:3, arm]
    dtheta = np.zeros(robot.n)
    dtheta[np.array(arm) - 6] = np.linalg.pinv(J) @ np.array([0.01, 0.0, 0.0])
    sim.step(0.5)
    ramp_commands(sim, q0[7:], q0[7:] + dtheta, 1.0)
    sim.step(2.0)
    r = sim.read_sensors()
    q = sim.q_pinocchio()
    pin.framesForwardKinematics(model, data, q)
    f_world = data.oMf[fid].rotation @ r.wrenches["left_hand"]
    normal_force = f_world @ normal
    assert normal_force > 20.0                                 # N, pushed back along +normal
    C = frame_from_normal(normal)                              # the controller's world-fixed contact frame
    assert (C.T @ f_world)[2] == pytest.approx(normal_force)  # positive along its z (out of the wall)
    tangential = f_world - normal_force * normal
    assert np.linalg.norm(tangential) < 0.8 * normal_force     # inside the friction cone (μ = 0.8)
    # independent: servo deflection through the Jacobian
    kv = robot.stiffness * sim.options.servo_damping_time
    tau = robot.stiffness * (sim.joint_commands - r.joint_positions) - kv * r.joint_velocities
    rows = [model.joints[j].idx_v for j in model.supports[jid] if j > 1]
    g = pin.computeGeneralizedGravity(model, data, q)
    Jf = pin.computeFrameJacobian(model, data, q, fid, LWA)
    tau_full = np.concatenate([np.zeros(6), tau])
    w_ls = np.linalg.lstsq(Jf[:, rows].T, (g - tau_full)[rows], rcond=None)[0]
    assert np.linalg.norm(w_ls[:3] - f_world) < 0.01 * np.linalg.norm(f_world) + 0.1
    # independent: MuJoCo's contact solver output on the hand sphere
    f_contact = contact_force_on_hand(sim, "left_hand")
    assert np.linalg.norm(f_contact - f_world) < 1e-6 * np.linalg.norm(f_world)


def test_torso_push_200N_down_raises_the_sole_forces_by_200N(robot):
    sim = Simulation(robot)
    sim.step(2.5)
    before = run_mean(sim, 0.5, sum_fz)
    sim.apply_disturbance(Disturbance(body="torso", force=(0.0, 0.0, -200.0), duration=2.0))
    sim.step(1.0)
    during = run_mean(sim, 0.8, sum_fz)
    sim.step(1.2)
    after = run_mean(sim, 0.5, sum_fz)
    assert during - before == pytest.approx(200.0, rel=0.02)   # N (measured ≈ 199.97)
    assert abs(after - before) < 0.5                            # the push ended


def test_payload_on_a_hand_raises_the_sole_forces_by_its_weight(robot):
    """1 kg at the left hand contact point (Talos's 6.6 N·m wrist limit saturates above ≈ 1.5 kg)."""
    mass = 1.0
    nominal, loaded = Simulation(robot), Simulation(robot, model_error=ModelError(
        payload=Payload(effector="left_hand", mass=mass)))
    nominal.step(3.0)
    loaded.step(3.0)
    delta = run_mean(loaded, 1.0, sum_fz) - run_mean(nominal, 1.0, sum_fz)
    assert delta == pytest.approx(mass * G, rel=0.02)
    assert sum(loaded.model.body_mass) == pytest.approx(robot.total_mass + mass)
    assert np.allclose(loaded.read_sensors().wrenches["left_hand"], 0.0)   # no contact: no hand force


def test_mass_and_stiffness_scale_change_the_simulated_robot(robot):
    heavy = Simulation(robot, model_error=ModelError(mass_scale=1.1))
    soft = Simulation(robot, model_error=ModelError(stiffness_scale=0.5))
    nominal = Simulation(robot)
    for s in (heavy, soft, nominal):
        s.step(3.0)
    fz = run_mean(heavy, 0.5, sum_fz)
    assert fz == pytest.approx(weight_above_sensors(robot, 1.1), rel=0.01)
    # half stiffness: the servo torque is 0.5·K·(θ − q) and the knees deflect twice as much
    r, rn = soft.read_sensors(), nominal.read_sensors()
    kv = 0.5 * robot.stiffness * soft.options.servo_damping_time
    spring = 0.5 * robot.stiffness * (soft.joint_commands - r.joint_positions) - kv * r.joint_velocities
    assert np.max(np.abs(r.joint_torques - spring)) < 0.05    # N·m
    knees = [robot.joint_names.index(f"leg_{s}_4_joint") for s in ("left", "right")]
    defl = (soft.joint_commands - r.joint_positions)[knees]
    defl_n = (nominal.joint_commands - rn.joint_positions)[knees]
    assert np.all(np.abs(defl) > 0.005)                        # rad (≈ 43 N·m / 2500 N·m/rad)
    # deflection per N·m doubles (the softer robot sags a little more, so its knee torque is higher)
    tau_ratio = r.joint_torques[knees] / rn.joint_torques[knees]
    assert np.allclose(defl / defl_n, 2.0 * tau_ratio, rtol=0.01)


def test_forward_push_signs_worked_by_hand(robot):
    """A push F = +50 N along x (forward) at the torso origin, height h, on the robot standing on
    both feet. Statics about the world origin (soles at z = 0, x ≈ 0): the floor pushes back,
    Σ fx = −F, and the sole torques change by Σ Δτy = −(F·h + M·g·Δc_x) (Δc_x: the CoM's forward
    sway on the flexible joints), so the CoP moves forward (cop_x = −τy/fz grows)."""
    F = 50.0
    sim = Simulation(robot)
    sim.step(3.0)
    w0 = run_mean(sim, 0.5, feet_stack)
    c0 = sim.ground_truth().com
    soles0 = sole_positions(robot, sim)
    sim.apply_disturbance(Disturbance(body="torso", force=(F, 0.0, 0.0), duration=10.0))
    sim.step(3.0)
    w1 = run_mean(sim, 0.5, feet_stack)
    gt = sim.ground_truth()
    assert np.max(np.abs(sole_positions(robot, sim)[:, :2] - soles0[:, :2])) < 1e-4   # m: no slip
    bid, _ = sim.resolve_body("torso")
    h = sim.data.xpos[bid][2]
    assert w1[0] + w1[6] == pytest.approx(-F, rel=0.02)
    assert abs(w1[1] + w1[7]) < 0.5
    dtau_y = (w1[4] + w1[10]) - (w0[4] + w0[10])
    expected = -(F * h + robot.total_mass * G * (gt.com[0] - c0[0]))
    assert dtau_y == pytest.approx(expected, rel=0.03)
    assert dtau_y < -F * 1.0                                   # N·m: h > 1 m
    for i in (0, 6):
        cop_before = -w0[i + 4] / w0[i + 2]
        cop_after = -w1[i + 4] / w1[i + 2]
        assert cop_after - cop_before > 0.03                   # m forward


def test_imu_orientation_and_body_frame_angular_velocity(robot):
    q = robot.q_default.copy()
    yaw = 0.7
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(0.0, 0.0, yaw)).coeffs()   # xyzw
    q[:2] = pin.rpy.rpyToMatrix(0, 0, yaw)[:2, :2] @ q[:2]
    sim = Simulation(robot)
    sim.reset(q)
    sim.step(1.0)
    r = sim.read_sensors()
    assert np.linalg.norm(r.imu_quaternion - q[3:7]) < 5e-3   # stands still, yawed 0.7 rad
    # a torque about world x makes the base roll; the gyro (base frame) matches the finite
    # differences of the true base orientation
    sim.apply_disturbance(Disturbance(body="base", torque=(60.0, 0.0, 0.0), duration=0.3))
    errs, norms = [], []
    prev_R = None
    for _ in range(200):
        sim.step(0.001)
        gt = sim.ground_truth()
        R = pin.Quaternion(*gt.base_quaternion[[3, 0, 1, 2]]).toRotationMatrix()   # (w, x, y, z)
        w = sim.read_sensors().imu_angular_velocity
        if prev_R is not None:
            # MuJoCo's semi-implicit Euler: R_{k+1} = R_k · exp(ω_{k+1} dt), ω in the body frame
            fd = pin.log3(prev_R.T @ R) / 0.001
            errs.append(np.linalg.norm(fd - w))
            norms.append(np.linalg.norm(fd))
        prev_R = R
    assert max(norms) > 0.02                                   # rad/s: it does rotate
    assert max(errs) < 1e-6 * max(norms)


def test_fall_is_detected_with_its_time(robot):
    sim = Simulation(robot, fall_height=0.0)                  # only a body-floor contact counts
    sim.step(0.5)
    sim.apply_disturbance(Disturbance(body="torso", force=(400.0, 0.0, 0.0), duration=0.5))
    sim.step(2.5)
    gt = sim.ground_truth()
    assert gt.fell and "touched the floor" in gt.fall_reason
    assert 0.5 < gt.fall_time < 3.0
    assert gt.min_base_height < 0.6
    by_height = Simulation(robot, fall_height=0.6)
    by_height.apply_disturbance(Disturbance(body="torso", force=(400.0, 0.0, 0.0), duration=0.5))
    by_height.step(2.5)
    gt = by_height.ground_truth()
    assert gt.fell and gt.fall_time < 2.5
    by_height.reset(robot.q_default)
    assert not by_height.ground_truth().fell and by_height.ground_truth().fall_time is None


def _scripted_run(sim, robot) -> np.ndarray:
    sim.reset(robot.q_default)
    traj = []
    for k in range(600):
        theta = robot.q_default[7:].copy()
        theta[16] += 0.2 * np.sin(2 * np.pi * k * sim.control_dt)
        sim.set_joint_commands(theta)
        if k == 100:
            sim.apply_disturbance(Disturbance(body="torso", force=(30.0, -20.0, -50.0), duration=0.4))
        sim.step()
        r = sim.read_sensors()
        traj.append(np.concatenate([sim.q_pinocchio(), sim.data.qvel, feet_stack(r), r.joint_torques]))
    return np.array(traj)


def test_deterministic_trajectories(robot):
    world = [Wall(type="wall", position=(0.45, 0.3, 1.0), normal=(-1, 0, 0))]
    a = Simulation(robot, world=world)
    b = Simulation(robot, world=world)
    ta = _scripted_run(a, robot)
    tb = _scripted_run(b, robot)
    assert np.array_equal(ta, tb)                              # bitwise
    assert np.array_equal(_scripted_run(a, robot), ta)         # and after a reset


def test_finer_timestep_gives_the_same_statics(robot):
    sim = Simulation(robot, timestep=0.0005)
    assert sim.substeps == 4 and sim.model.opt.timestep == 0.0005
    sim.step(2.0)
    assert sim.time == pytest.approx(2.0)
    assert run_mean(sim, 0.5, sum_fz) == pytest.approx(weight_above_sensors(robot), rel=0.01)
