"""The MuJoCo model is the controller's robot: same joints, frames, masses; servos, meshes, filters,
world objects and input validation (issue 3, points 1, 2, 4, 5 and the rejection rules)."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from pydantic import ValidationError

from seiko_teleop.controller.robot import load_robot
from seiko_teleop.sim import Box, Disturbance, ModelError, Payload, Simulation, Wall, build_model, parse_world
from seiko_teleop.sim.options import SimOptions
from seiko_teleop.sim.world import BODY_BIT, CONTACT_BIT

G = 9.81


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def sim(robot):
    return Simulation(robot)


def random_q(robot, seed=0):
    rng = np.random.default_rng(seed)
    q = robot.q_default.copy()
    q[:3] += rng.uniform(-0.2, 0.2, 3)
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rng.uniform(-0.5, 0.5, 3))).coeffs()
    q[7:] = rng.uniform(robot.position_lower, robot.position_upper)
    return q


def test_configuration_roundtrip_and_joint_order(robot, sim):
    q = random_q(robot, 1)
    sim.reset(q)
    assert np.max(np.abs(sim.q_pinocchio() - q)) < 1e-12
    r = sim.read_sensors()
    assert np.max(np.abs(r.joint_positions - q[7:])) < 1e-12      # rad, Pinocchio joint order
    assert np.max(np.abs(r.imu_quaternion - q[3:7])) < 1e-12      # xyzw
    assert np.max(np.abs(sim.joint_commands - q[7:])) < 1e-12
    # each MuJoCo joint carries the Pinocchio joint of the same name
    m = sim.model
    for i, name in enumerate(robot.joint_names):
        assert m.jnt_qposadr[m.joint(name).id] == sim.sim_model.qpos_adr[i]
    sim.reset(robot.q_default)


def test_effector_and_link_frames_match_pinocchio(robot, sim):
    """Every URDF link, the sole boxes, the F/T sites and the hand contact bodies sit where
    Pinocchio puts the frames, at a random configuration (≤ 1e-9 m, 1e-9 rad)."""
    q = random_q(robot, 2)
    sim.reset(q)
    m, d = sim.model, sim.data
    pd = robot.model.createData()
    pin.framesForwardKinematics(robot.model, pd, q)
    for name, (bid, offset) in sim.sim_model.links.items():
        if name in sim.options.body_aliases:
            continue
        p_mj = d.xpos[bid] + d.xmat[bid].reshape(3, 3) @ offset
        assert np.linalg.norm(p_mj - pd.oMf[robot.model.getFrameId(name)].translation) < 1e-9, name
    for e in robot.effectors.values():
        M = pd.oMf[robot.frame_ids[e.name]]
        info = sim.sim_model.effectors[e.name]
        g = m.geom(info.geom).id
        R = d.geom_xmat[g].reshape(3, 3)
        assert np.linalg.norm(R - M.rotation) < 1e-9
        if e.kind == "plane":
            hz = 0.5 * sim.options.sole_thickness
            bottom_centre = d.geom_xpos[g] - R[:, 2] * hz     # the box's bottom face is the sole plane
            assert np.linalg.norm(bottom_centre - M.translation) < 1e-9
            assert np.allclose(m.geom_size[g], [*e.sole_half_size, hz])
            site = m.site(info.site).id
            F = pd.oMf[robot.model.getFrameId(e.ft_sensor_frame)]
            assert np.linalg.norm(d.site_xpos[site] - F.translation) < 1e-9
        else:
            assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
            assert m.geom_size[g][0] == pytest.approx(e.contact_radius)
            assert np.linalg.norm(d.geom_xpos[g] - M.translation) < 1e-9
            assert np.linalg.norm(d.site_xpos[m.site(info.site).id] - M.translation) < 1e-9
    sim.reset(robot.q_default)


def test_masses_and_default_posture(robot, sim):
    m = sim.model
    assert m.nq == robot.nq and m.nv == robot.nv and m.nu == robot.n
    assert sum(m.body_mass) == pytest.approx(robot.total_mass, abs=1e-9)     # kg, 90.27 on Talos
    # the default posture has the soles on z = 0 (contact surface)
    sim.reset(robot.q_default)
    for e in robot.effectors.values():
        if e.kind == "plane":
            g = m.geom(sim.sim_model.effectors[e.name].geom).id
            assert sim.data.geom_xpos[g][2] == pytest.approx(0.5 * sim.options.sole_thickness, abs=1e-9)


def test_servos_are_the_flexibility_model(robot, sim):
    m, sm = sim.model, sim.sim_model
    T = sim.options.servo_damping_time
    for i, name in enumerate(robot.joint_names):
        a = sm.actuator_ids[i]
        assert m.actuator_trnid[a, 0] == m.joint(name).id
        assert m.actuator_gainprm[a, 0] == pytest.approx(robot.stiffness[i])          # N·m/rad
        assert m.actuator_biasprm[a, 1] == pytest.approx(-robot.stiffness[i])
        assert m.actuator_biasprm[a, 2] == pytest.approx(-robot.stiffness[i] * T)     # N·m·s/rad
        assert m.actuator_forcelimited[a]
        assert np.allclose(m.actuator_forcerange[a], [-robot.effort_limit[i], robot.effort_limit[i]])
        dof = sm.dof_adr[i]
        assert m.dof_armature[dof] == pytest.approx(sm.armature[i])
        assert m.dof_frictionloss[dof] == 0.0
    # SRDF rotor parameters: 1e-5 kg·m² × 100² on the legs, torso, arms and head; default elsewhere
    idx = {j: i for i, j in enumerate(robot.joint_names)}
    assert sm.armature[idx["leg_left_4_joint"]] == pytest.approx(0.1)
    assert sm.armature[idx["gripper_left_joint"]] == pytest.approx(sim.options.default_armature)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.timestep == pytest.approx(0.001)
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC


def test_stiffness_scale_and_timestep_are_applied(robot):
    sm = build_model(robot, model_error=ModelError(stiffness_scale=0.5),
                     options=SimOptions.from_robot(robot, timestep=0.0005))
    a = sm.actuator_ids[robot.joint_names.index("leg_left_4_joint")]
    assert sm.model.actuator_gainprm[a, 0] == pytest.approx(2500.0)
    assert sm.model.opt.timestep == pytest.approx(0.0005)
    # contact time constant kept ≥ 2 timesteps
    assert sm.options.solref[0] >= 2 * 0.0005
    with pytest.raises(ValueError, match="timestep"):
        SimOptions.from_robot(robot, timestep=0.002)


def test_meshes_are_unique_and_collisions_filtered(robot):
    sm = build_model(robot, world=[Wall(type="wall", position=(1, 0, 1), normal=(-1, 0, 0))],
                     options=SimOptions.from_robot(robot, visual_meshes=True))
    m = sm.model
    names = [m.mesh(i).name for i in range(m.nmesh)]
    assert len(set(names)) == len(names)
    # torso/base_link.STL and gripper/base_link.STL are different meshes (MuJoCo would merge them)
    vis = {m.body(m.geom_bodyid[g]).name: m.geom_dataid[g] for g in range(m.ngeom)
           if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and m.geom_group[g] == 2}
    grip = [m.geom_dataid[g] for g in range(m.ngeom) if m.geom(g).name.startswith("gripper_left_base_link_visual")]
    assert grip and grip[0] != vis["base_link"]
    assert m.mesh_vertnum[grip[0]] != m.mesh_vertnum[vis["base_link"]]
    # no robot geom collides with another robot geom
    robot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]
    ct, ca = m.geom_contype, m.geom_conaffinity
    for i in robot_geoms:
        for j in robot_geoms:
            assert not (ct[i] & ca[j]), (m.geom(i).name, m.geom(j).name)
    # only soles and hand spheres touch walls; link geoms touch only the floor
    wall, floor = m.geom("world_0_wall").id, m.geom("floor").id
    contact = {g for g in robot_geoms if ct[g] & ca[wall]}
    assert {m.geom(g).name for g in contact} == {i.geom for i in sm.effectors.values()}
    assert all(ct[g] & ca[floor] for g in robot_geoms if ct[g] & BODY_BIT)
    assert all(ct[g] in (0, CONTACT_BIT, BODY_BIT) for g in robot_geoms)
    # feet and hands carry no link collision geometry (only their box / sphere)
    for g in robot_geoms:
        if ct[g] & BODY_BIT:
            assert m.body(m.geom_bodyid[g]).name not in {"leg_left_6_link", "arm_left_7_link",
                                                         "gripper_left_motor_double_link"}


def test_world_objects_are_placed_in_the_world_frame():
    wall = Wall(type="wall", position=(0.8, 0.1, 1.0), normal=(-1, 0, 0), size=(1.0, 2.0), thickness=0.04,
                friction=0.5)
    box = Box(type="box", size=(0.4, 0.6, 0.8), position=(0.5, -0.5, 0.4), rpy=(0.1, 0.2, 0.3), friction=0.7)
    robot = load_robot()
    m = build_model(robot, world=[wall, box.model_dump()]).model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    w, b = m.geom("world_0_wall").id, m.geom("world_1_box").id
    Rw = d.geom_xmat[w].reshape(3, 3)
    assert np.allclose(Rw[:, 2], [-1, 0, 0], atol=1e-12)                  # box z = wall normal
    assert np.allclose(d.geom_xpos[w], [0.82, 0.1, 1.0], atol=1e-12)      # front face through position
    assert np.allclose(m.geom_size[w], [0.5, 1.0, 0.02])
    assert np.allclose(Rw[:, 1], [0, 0, 1], atol=1e-12)                   # height axis is vertical
    assert m.geom_friction[w][0] == pytest.approx(0.5)
    assert np.allclose(d.geom_xpos[b], [0.5, -0.5, 0.4])
    assert np.allclose(m.geom_size[b], [0.2, 0.3, 0.4])
    assert np.allclose(d.geom_xmat[b].reshape(3, 3), pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), atol=1e-9)
    assert m.geom_friction[b][0] == pytest.approx(0.7)
    assert m.geom_friction[m.geom("floor").id][0] == pytest.approx(1.0)


@pytest.mark.parametrize("entry, key", [
    ({"type": "box", "size": [-0.1, 1, 1], "position": [0, 0, 0]}, "size"),
    ({"type": "box", "size": [0.1, 1, 1], "position": [0, 0, 0], "colour": "red"}, "colour"),
    ({"type": "cylinder", "size": [0.1, 1, 1], "position": [0, 0, 0]}, "type"),
    ({"type": "wall", "position": [1, 0, 1], "normal": [0, 0, 0]}, "normal"),
    ({"type": "wall", "position": [1, 0, 1], "normal": [-1, 0, 0], "friction": -1}, "friction"),
    ({"type": "box", "size": [0.1, 1, 1]}, "position"),
])
def test_bad_world_entries_are_rejected_naming_the_key(robot, entry, key):
    with pytest.raises(ValidationError, match=key):
        parse_world([entry])
    with pytest.raises(ValidationError, match=key):
        Simulation(robot, world=[entry])


def test_bad_model_errors_and_disturbances_are_rejected(robot, sim):
    with pytest.raises(ValidationError, match="mass"):
        Payload(effector="left_hand", mass=-1.0)
    with pytest.raises(ValidationError, match=r"payload\.mass"):
        ModelError.model_validate({"payload": {"effector": "left_hand", "mass": -2.0}})
    with pytest.raises(ValidationError, match="mass_scale"):
        ModelError(mass_scale=0.0)
    with pytest.raises(ValueError, match="left_tentacle"):
        build_model(robot, model_error=ModelError(payload=Payload(effector="left_tentacle", mass=1.0)))
    with pytest.raises(ValueError, match="tail_link") as err:
        sim.apply_disturbance(Disturbance(body="tail_link", force=(0, 0, -10), duration=1.0))
    assert "torso" in str(err.value) and "base_link" in str(err.value)
    with pytest.raises(ValidationError, match="duration"):
        Disturbance(body="torso", force=(0, 0, -10), duration=-1.0)
    with pytest.raises(ValueError, match="servo_gain"):
        Simulation(robot, servo_gain=3.0)


NAN, INF = float("nan"), float("inf")
VALID = {Disturbance: {"body": "torso", "force": [0, 0, -10], "torque": [0, 0, 0], "duration": 1.0},
         Wall: {"type": "wall", "position": [1, 0, 1], "normal": [-1, 0, 0], "size": [1, 2], "thickness": 0.05,
                "friction": 0.8},
         Box: {"type": "box", "size": [0.1, 1, 1], "position": [0, 0, 0], "rpy": [0, 0, 0], "friction": 0.8},
         Payload: {"effector": "left_hand", "mass": 1.0},
         ModelError: {"mass_scale": 1.0, "stiffness_scale": 1.0}}
# (model, field, bad value, the error's location, pydantic error type)
BAD_NUMBERS = [
    (Disturbance, "force", [0, NAN, 0], ("force", 1), "finite_number"),
    (Disturbance, "force", [INF, 0, 0], ("force", 0), "finite_number"),
    (Disturbance, "force", [0, 0], ("force", 2), "missing"),
    (Disturbance, "force", [0, 0, 0, 0], ("force",), "too_long"),
    (Disturbance, "force", [0, True, 0], ("force", 1), "float_type"),
    (Disturbance, "torque", [0, 0, -INF], ("torque", 2), "finite_number"),
    (Disturbance, "torque", "1 2 3", ("torque",), "tuple_type"),
    (Disturbance, "duration", NAN, ("duration",), "finite_number"),
    (Disturbance, "duration", INF, ("duration",), "finite_number"),
    (Disturbance, "duration", "1.0", ("duration",), "float_type"),
    (Wall, "position", [1, NAN, 1], ("position", 1), "finite_number"),
    (Wall, "normal", [-1, 0], ("normal", 2), "missing"),
    (Wall, "size", [INF, 1], ("size", 0), "finite_number"),
    (Wall, "thickness", NAN, ("thickness",), "finite_number"),
    (Wall, "friction", INF, ("friction",), "finite_number"),
    (Box, "size", [0.1, NAN, 1], ("size", 1), "finite_number"),
    (Box, "size", [0.1, 0.0, 1], ("size", 1), "greater_than"),
    (Box, "rpy", [0, 0, INF], ("rpy", 2), "finite_number"),
    (Box, "position", [0, 0, 0, 1], ("position",), "too_long"),
    (Payload, "mass", NAN, ("mass",), "finite_number"),
    (ModelError, "mass_scale", INF, ("mass_scale",), "finite_number"),
    (ModelError, "stiffness_scale", NAN, ("stiffness_scale",), "finite_number"),
    (ModelError, "stiffness_scale", False, ("stiffness_scale",), "float_type"),
]


@pytest.mark.parametrize("model, field, value, loc, kind", BAD_NUMBERS,
                         ids=[f"{m.__name__}.{f}={v!r}" for m, f, v, _, _ in BAD_NUMBERS])
def test_non_finite_numbers_and_wrong_lengths_are_rejected_naming_the_field(model, field, value, loc, kind):
    model.model_validate(VALID[model])                       # the valid entry passes
    with pytest.raises(ValidationError) as err:
        model.model_validate({**VALID[model], field: value})
    errors = err.value.errors()
    assert len(errors) == 1 and errors[0]["loc"] == loc and errors[0]["type"] == kind, errors
    assert str(err.value).splitlines()[1] == ".".join(map(str, loc))   # the message names the field


def test_a_disturbance_from_json_with_nan_names_the_field():
    with pytest.raises(ValidationError) as err:
        Disturbance.model_validate_json('{"body": "torso", "force": [0, NaN, 0], "duration": 1}')
    assert err.value.errors()[0]["loc"] == ("force", 1) and "finite" in err.value.errors()[0]["msg"]


def test_disturbance_body_aliases(robot, sim):
    links = sim.sim_model.links
    assert links["torso"] == links["torso_2_link"]
    assert links["pelvis"] == links["base_link"] == links["base"]
    assert sim.model.body(links["torso"][0]).name == "torso_2_link"
    # a link fused into its parent by MuJoCo is still accepted (its origin is used)
    bid, offset = sim.resolve_body("wrist_left_ft_link")
    assert sim.model.body(bid).name == "arm_left_7_link" and np.linalg.norm(offset) > 0.01


def test_commands_are_interpolated_over_the_control_period(robot):
    sim = Simulation(robot)
    assert sim.substeps == 2                       # 500 Hz commands, 1 kHz physics
    theta0 = robot.q_default[7:].copy()
    theta1 = theta0.copy()
    theta1[3] += 0.02                               # rad, left knee
    sim.set_joint_commands(theta1)
    assert np.array_equal(sim.joint_commands, theta0)
    sim.step(0.001)
    assert np.allclose(sim.joint_commands, 0.5 * (theta0 + theta1), atol=1e-15)
    sim.step(0.001)
    assert np.allclose(sim.joint_commands, theta1, atol=1e-15)
    sim.step(0.01)
    assert np.allclose(sim.joint_commands, theta1, atol=1e-15)
    assert sim.time == pytest.approx(0.012)
    # a new command mid-period starts from the target in force
    sim.set_joint_commands(theta0)
    sim.step(0.001)
    assert np.allclose(sim.joint_commands, 0.5 * (theta0 + theta1), atol=1e-15)
    with pytest.raises(ValueError, match="theta"):
        sim.set_joint_commands(theta0[:5])
