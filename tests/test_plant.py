"""The plant can differ from the model (issue 12, item 1): sensor noise, bias and low-pass with the
configured statistics, deterministic per seed; mass, CoM, stiffness, damping and backlash errors
showing up as the forces and torques they imply. Real MuJoCo; units N, N·m, rad, kg, s."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from pydantic import ValidationError

from seiko_teleop.controller.robot import load_robot, robot_from_config
from seiko_teleop.sim import ModelError, Simulation
from seiko_teleop.sim.plant import SensorErrorModel, dead_band, resolve_model_error

G = 9.81
FEET = ("left_foot", "right_foot")


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def realistic_noise(robot):
    return resolve_model_error(robot, {"preset": "realistic"}).sensor_noise


def record(sim, seconds: float):
    """Noisy and exact readings at every control period from the reset (t = 0) on."""
    noisy, exact = [sim.read_sensors()], [sim.exact_sensors()]
    for _ in range(int(round(seconds / sim.control_dt))):
        sim.step()
        noisy.append(sim.read_sensors())
        exact.append(sim.exact_sensors())
    return noisy, exact


def lowpass(x: np.ndarray, cutoff_hz: float | None, dt: float) -> np.ndarray:
    """First-order low-pass of the rows of x, started at x[0] (the sensor model's recursion)."""
    if cutoff_hz is None:
        return x
    a = math.exp(-2.0 * math.pi * cutoff_hz * dt)
    y = np.empty_like(x)
    y[0] = x[0]
    for k in range(1, len(x)):
        y[k] = a * y[k - 1] + (1.0 - a) * x[k]
    return y


def check_channel(noisy: np.ndarray, exact: np.ndarray, noise, dt: float, skip: int):
    """Residual = reading − bias − LP(exact) is the low-passed noise alone: its std and mean.

    Tolerances from the sample size: the low-passed noise is AR(1) with a = exp(−2π f dt), so
    the mean of N samples has std σ_out·sqrt((1 + a)/((1 − a) N)) and the sample std a relative
    std of sqrt((1 + a²)/(2 N (1 − a²))); 4 of those (per component, pooled for the std)."""
    bias = np.broadcast_to(np.asarray(noise.bias, float), noisy.shape[1:])
    r = (noisy - bias - lowpass(exact, noise.cutoff_hz, dt))[skip:]
    n, comps = r.shape
    a = 0.0 if noise.cutoff_hz is None else math.exp(-2.0 * math.pi * noise.cutoff_hz * dt)
    sigma = SensorErrorModel.filtered_std(noise.std, noise.cutoff_hz, dt)
    mean_tol = 4.0 * sigma * math.sqrt((1 + a) / ((1 - a) * n))
    std_rel_tol = 4.0 * math.sqrt((1 + a * a) / (2 * n * comps * (1 - a * a)))
    assert np.all(np.abs(r.mean(axis=0)) < mean_tol), (r.mean(axis=0), mean_tol)
    measured = float(np.sqrt(np.mean((r - r.mean(axis=0)) ** 2)))
    assert measured == pytest.approx(sigma, rel=std_rel_tol), (measured, sigma, std_rel_tol)
    return measured, sigma


def test_realistic_sensor_noise_has_the_configured_std_bias_and_lowpass(robot):
    """Standing robot, realistic preset, 20 s at 500 Hz: for each channel the reading minus its
    bias minus the low-passed exact reading has zero mean and the std the noise model implies."""
    noise = realistic_noise(robot)
    sim = Simulation(robot, model_error={"preset": "realistic"})
    dt = sim.control_dt
    noisy, exact = record(sim, 20.0)
    skip = int(0.5 / dt)                                   # the low-passed noise builds up over ≈ 5/(2π f)
    feet_f = lambda rs, e: np.array([r.wrenches[e][:3] for r in rs])   # noqa: E731
    feet_t = lambda rs, e: np.array([r.wrenches[e][3:] for r in rs])   # noqa: E731
    for e in FEET:
        check_channel(feet_f(noisy, e), feet_f(exact, e), noise.foot_force, dt, skip)
        check_channel(feet_t(noisy, e), feet_t(exact, e), noise.foot_torque, dt, skip)
    for e in ("left_hand", "right_hand"):
        check_channel(feet_f(noisy, e), feet_f(exact, e), noise.hand_force, dt, skip)
    tau = lambda rs: np.array([r.joint_torques for r in rs])           # noqa: E731
    measured, sigma = check_channel(tau(noisy), tau(exact), noise.joint_torque, dt, skip)
    assert sigma == noise.joint_torque.std > 0                         # no low-pass on the torques
    gyro = lambda rs: np.array([r.imu_angular_velocity for r in rs])   # noqa: E731
    check_channel(gyro(noisy), gyro(exact), noise.gyro, dt, skip)
    # orientation: q_read = q ⊗ exp(bias + n), n ~ N(0, std²) per axis (base frame)
    rot = np.array([pin.log3(pin.Quaternion(*np.roll(e.imu_quaternion, 1)).matrix().T
                             @ pin.Quaternion(*np.roll(n.imu_quaternion, 1)).matrix())
                    for n, e in zip(noisy, exact)])
    check_channel(rot, np.zeros_like(rot), noise.orientation, dt, 1)
    # the foot F/T sum reads the standing weight plus the two fz biases, on average
    fz = np.array([sum(r.wrenches[e][2] for e in FEET) for r in noisy[skip:]])
    fz_exact = np.array([sum(r.wrenches[e][2] for e in FEET) for r in exact[skip:]])
    assert np.mean(fz - fz_exact) == pytest.approx(2 * noise.foot_force.bias[2], abs=0.2)   # N


def test_sensor_noise_is_deterministic_per_seed(robot):
    def run(seed):
        sim = Simulation(robot, model_error={"preset": "realistic", "seed": seed})
        sim.step()
        return sim.read_sensors(), sim

    a, sim_a = run(3)
    b, sim_b = run(3)
    c, _ = run(4)
    assert np.array_equal(a.joint_torques, b.joint_torques) and np.array_equal(a.wrenches["left_foot"],
                                                                                 b.wrenches["left_foot"])
    assert not np.array_equal(a.joint_torques, c.joint_torques)
    assert sim_a.read_sensors() is sim_a.read_sensors()          # one draw per sample time
    sim_a.reset()                                                 # a reset restarts the generator
    sim_a.step()
    assert np.array_equal(sim_a.read_sensors().joint_torques, a.joint_torques)
    # the physics does not depend on the sensor noise: the seeds differ, the trajectories do not
    sim_b.step(0.5)
    _, sim_c = run(4)
    sim_c.step(0.5)
    assert np.array_equal(sim_b.q_pinocchio(), sim_c.q_pinocchio())


def sum_fz(readings) -> float:
    return float(sum(readings.wrenches[e][2] for e in FEET))


def settled_fz(sim, seconds=3.0, mean_over=1.0) -> float:
    sim.step(seconds)
    out = []
    for _ in range(int(mean_over / sim.control_dt)):
        sim.step()
        out.append(sum_fz(sim.exact_sensors()))
    return float(np.mean(out))


def test_a_6kg_mass_error_reads_58_9N_more_on_the_soles(robot):
    """+6 kg on the torso link (link_mass_scale) and the realistic preset's whole-robot × 1.0675:
    the foot F/T sensors (which miss the feet below them) read the added weight above them."""
    sm = Simulation(robot).sim_model
    torso = sm.model.body("torso_2_link").mass[0]   # kg (17.56; 3 g of it a fixed child MuJoCo fuses in, not scaled)
    nominal = settled_fz(Simulation(robot))
    heavy = Simulation(robot, model_error={"link_mass_scale": {"torso_2_link": (torso + 6.0) / torso}})
    added = heavy.model.body_mass.sum() - robot.total_mass
    assert added == pytest.approx(6.0, abs=0.005)                       # kg
    delta = settled_fz(heavy) - nominal
    assert delta == pytest.approx(6.0 * G, rel=0.01)                  # 58.86 N
    real = Simulation(robot, model_error={"preset": "realistic"})
    scale = real.model_error.mass_scale
    below = sum(sm.model.body(f"leg_{s}_6_link").mass[0] for s in ("left", "right"))   # kg, under the sensors
    above = (robot.total_mass - below) * G                             # N, weight above the sensors
    assert settled_fz(real) - nominal == pytest.approx((scale - 1.0) * above, rel=0.01)


def test_torso_com_offset_moves_the_whole_body_com(robot):
    offset = np.array([0.01, 0.0, 0.0])
    nominal = Simulation(robot).ground_truth().com
    sim = Simulation(robot, model_error={"com_offset": {"torso_2_link": tuple(offset)}})
    R = sim.data.xmat[sim.model.body("torso_2_link").id].reshape(3, 3)
    m_torso = sim.sim_model.spec.body("torso_2_link").mass            # kg, the link's own mass (shifted)
    expected = R @ offset * m_torso / sim.model.body_mass.sum()        # m, ≈ 1.9 mm forward
    assert np.allclose(sim.ground_truth().com - nominal, expected, atol=2e-5)     # m (1 % of the shift)


def test_joint_stiffness_scale_and_servo_damping_set_the_servos(robot):
    sim = Simulation(robot, model_error={"joint_stiffness_scale": {"leg_*_1_joint": 0.7, "leg_*": 0.5},
                                         "servo_damping_time": 0.01})
    m, ids = sim.model, sim.sim_model.actuator_ids
    kp, kv = m.actuator_gainprm[ids, 0], -m.actuator_biasprm[ids, 2]
    expected = np.array([0.7 if j.endswith("_1_joint") and j.startswith("leg") else 0.5 if j.startswith("leg")
                         else 1.0 for j in robot.joint_names]) * robot.stiffness
    assert np.allclose(kp, expected) and np.allclose(kv, 0.01 * kp)


def knee_deflection_and_torque(sim):
    sim.step(3.0)
    r = sim.exact_sensors()
    k = sim.robot.joint_names.index("leg_left_4_joint")
    return float(sim.joint_commands[k] - r.joint_positions[k]), float(r.joint_torques[k])


def test_softer_legs_read_the_same_weight_with_a_deflection_that_follows_the_stiffness(robot):
    """Legs × 0.5: the soles still carry the weight (statics do not depend on K), the knee servo
    deflects twice as far per N·m (τ = 0.5 K (θ − q)) — the force/deflection offset a controller
    with the nominal K would misread."""
    nominal, soft = Simulation(robot), Simulation(robot, model_error={"joint_stiffness_scale": {"leg_*": 0.5}})
    d1, t1 = knee_deflection_and_torque(nominal)
    d2, t2 = knee_deflection_and_torque(soft)
    K = robot.stiffness[robot.joint_names.index("leg_left_4_joint")]
    assert t1 == pytest.approx(K * d1, rel=0.01) and t2 == pytest.approx(0.5 * K * d2, rel=0.01)
    assert (d2 / t2) / (d1 / t1) == pytest.approx(2.0, rel=0.01)
    assert sum_fz(soft.exact_sensors()) == pytest.approx(sum_fz(nominal.exact_sensors()), abs=0.5)   # N


def test_backlash_is_a_dead_band_on_the_servo_error(robot):
    """A 0.01 rad dead band: every servo torque is kp·deadband(θ − q, 0.005) − kv·q̇ (clamped to
    the effort), and the gravity-loaded knee sits 0.005 rad further from its command than its
    torque needs (|θ − q| = |τ|/K + 0.005)."""
    b = 0.01
    nominal, loose = Simulation(robot), Simulation(robot, model_error={"backlash": {"*": b}})
    d1, t1 = knee_deflection_and_torque(nominal)
    d2, t2 = knee_deflection_and_torque(loose)
    r = loose.exact_sensors()
    ids = loose.sim_model.actuator_ids
    kp, kv = loose.model.actuator_gainprm[ids, 0], -loose.model.actuator_biasprm[ids, 2]
    # the physics step after the sample: the ctrl was set from the sampled q
    law = kp * dead_band(loose.joint_commands - r.joint_positions, 0.5 * b) - kv * r.joint_velocities
    law = np.clip(law, -robot.effort_limit, robot.effort_limit)
    assert np.max(np.abs(law - r.joint_torques)) < 1e-6                 # N·m
    K = robot.stiffness[robot.joint_names.index("leg_left_4_joint")]
    assert abs(d1) == pytest.approx(abs(t1) / K, rel=0.002)              # rad, no dead band
    assert abs(d2) == pytest.approx(abs(t2) / K + 0.5 * b, rel=0.002)    # rad, + half the dead band
    assert abs(d2) - abs(d1) > 0.9 * 0.5 * b


def test_command_lowpass_delays_the_servo_target(robot):
    """10 Hz low-pass on the servo targets: after a step command the applied target has covered
    1 − exp(−2π·10·t) of it (t = 20 ms: 71.5 %)."""
    sim = Simulation(robot, model_error={"command_cutoff_hz": 10.0})
    sim.step(0.2)
    theta = sim.joint_commands
    step = np.zeros(robot.n)
    k = robot.joint_names.index("arm_left_4_joint")
    step[k] = 0.05
    sim.set_joint_commands(theta + step)
    sim.step(0.02)                                                      # 10 control periods
    ctrl = sim.data.ctrl[sim.sim_model.actuator_ids[k]]
    a = math.exp(-2 * math.pi * 10.0 * sim.options.timestep)
    # the 2 ms linear ramp, then the hold: the recursion in closed form, per physics step
    u, target = theta[k], theta[k]
    for i in range(20):
        target = theta[k] + 0.05 * min(1.0, (i + 1) / sim.substeps)
        u = a * u + (1 - a) * target
    assert ctrl == pytest.approx(u, abs=1e-12)
    assert (ctrl - theta[k]) / 0.05 == pytest.approx(1 - math.exp(-2 * math.pi * 10 * 0.02), abs=0.02)


def test_presets_and_overrides_resolve(robot):
    real = resolve_model_error(robot, {"preset": "realistic"})
    assert real.mass_scale == pytest.approx(99.7 / 93.4, rel=1e-3) and real.sensor_noise is not None
    over = resolve_model_error(robot, {"preset": "realistic", "mass_scale": 1.0})
    assert over.mass_scale == 1.0 and over.servo_damping_time == real.servo_damping_time
    assert resolve_model_error(robot, None) == ModelError(preset="ideal")
    assert resolve_model_error(robot, real) == real                      # resolving again changes nothing
    ideal = Simulation(robot, model_error={"preset": "ideal"})
    assert ideal.read_sensors().joint_torques is not ideal.read_sensors().joint_torques   # exact path


BAD = [
    ({"preset": "heavy"}, ValueError, "model_error.preset"),
    ({"joint_stiffness_scale": {"leg_*_9_joint": 0.5}}, ValueError, r"joint_stiffness_scale\.leg_\*_9_joint"),
    ({"backlash": {"*": -1e-3}}, ValidationError, "backlash"),
    ({"link_mass_scale": {"tail_link": 2.0}}, ValueError, "link_mass_scale.tail_link"),
    ({"com_offset": {"tail_link": [0.0, 0.0, 0.1]}}, ValueError, "com_offset.tail_link"),
    ({"sensor_noise": {"gyro": {"std": float("nan")}}}, ValidationError, "sensor_noise.gyro.std"),
    ({"sensor_noise": {"foot_force": {"bias": [1.0, 2.0]}}}, ValueError, "sensor_noise.foot_force.bias"),
    ({"sensor_noise": {"gyro": {"cutoff_hz": 0.0}}}, ValidationError, "cutoff_hz"),
    ({"sensor_noise": {"imu": {}}}, ValidationError, "imu"),
    ({"seed": -1}, ValidationError, "seed"),
    ({"servo_damping_time": "0.01"}, ValidationError, "servo_damping_time"),
]


@pytest.mark.parametrize("error, kind, field", BAD, ids=[b[2] for b in BAD])
def test_bad_plant_keys_are_rejected_naming_the_field(robot, error, kind, field):
    with pytest.raises(kind, match=field):
        Simulation(robot, model_error=error)


def test_bad_preset_tables_in_the_robot_config_are_rejected(robot):
    cfg = dict(robot.raw)
    cfg["plant"] = {"default": "realistic", "presets": {"realistic": {"mass_scale": -1.0}}}
    bad = robot_from_config(cfg)
    with pytest.raises(ValueError, match=r"plant\.presets\.realistic\.mass_scale"):
        Simulation(bad)
    cfg["plant"] = {"default": "wet"}
    with pytest.raises(ValueError, match="plant.default"):
        Simulation(robot_from_config(cfg))
    cfg["plant"] = {"presets": {"ideal": {"mass_scale": 1.1}}}
    with pytest.raises(ValueError, match="plant.presets.ideal"):
        Simulation(robot_from_config(cfg))


@pytest.mark.parametrize("at", ["contact", "wrist"])
def test_hand_payload_hangs_where_it_is_attached(robot, at):
    """A 5 kg payload at the left hand, at its contact point or at the wrist (the origin of the last
    arm joint's body): MuJoCo's gravity torque on the arm joints (qfrc_bias at rest, default posture)
    grows by ``J_pᵀ m g`` with J_p Pinocchio's Jacobian of that point (independent model). At the
    contact point the last wrist joint carries m·g times its horizontal lever (≈ 2 N·m/kg); at the
    wrist it carries none of it."""
    import mujoco

    from seiko_teleop.sim.model import build_model
    from seiko_teleop.sim.spec import Payload

    mass = 5.0
    built = {"none": build_model(robot),
             at: build_model(robot, model_error=ModelError(payload=Payload(effector="left_hand", mass=mass, at=at)))}
    bias = {}
    for key, sm in built.items():
        mj = sm.model
        d = mujoco.MjData(mj)
        d.qpos[:] = mj.qpos0
        d.qpos[sm.qpos_adr] = robot.q_default[7:]
        mujoco.mj_forward(mj, d)
        bias[key] = d.qfrc_bias[sm.dof_adr].copy()         # Pinocchio joint order
    delta = bias[at] - bias["none"]                          # N·m per joint
    model, data = robot.model, robot.model.createData()
    q = robot.q_default.copy()
    e = robot.effectors["left_hand"]
    frame = model.frames[model.getFrameId(e.frame)]
    pin.forwardKinematics(model, data, q)
    pin.computeJointJacobians(model, data, q)
    point = frame.placement if at == "contact" else pin.SE3.Identity()
    J = pin.getFrameJacobian(model, data, frame.parentJoint, point, pin.LOCAL_WORLD_ALIGNED) \
        if at == "wrist" else pin.getFrameJacobian(model, data, model.getFrameId(e.frame), pin.LOCAL_WORLD_ALIGNED)
    expected = (J[:3, 6:].T @ np.array([0.0, 0.0, mass * G]))  # N·m: the payload's weight through J_pᵀ
    assert np.max(np.abs(delta - expected)) < 0.01 * mass * G * 0.3   # within 1 % of m·g × 0.3 m
    wrist = robot.joint_names.index("arm_left_7_joint")
    if at == "contact":
        assert abs(delta[wrist]) > 1.0 * mass                 # N·m: the wrist holds the lever
    else:
        assert abs(delta[wrist]) < 1e-6 * mass * G            # on its axis: nothing
