"""The Unitree G1 (controller/robots/g1.toml) against independent sources: the PD gains its config
cites, its foot mesh (the STL read here, not through the model), Pinocchio's masses; and its
closed-loop standing under the SEIKO Controller in MuJoCo. The families shared with Talos (the every-tick
RNEA/limits sweep of tests/test_shipped_scenarios.py, the standing sim test of test_sim_physics.py)
run on both robots. Units: N, N·m, m, kg, s."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tests import paper_runs

G = 9.81
FEET = ("left_foot", "right_foot")
#: N·m/rad: the gains G1 users run (unitree_rl_lab UNITREE_G1_29DOF_CFG, the source cited in g1.toml)
PUBLISHED_STIFFNESS = {"hip_pitch": 100, "hip_roll": 100, "hip_yaw": 100, "knee": 150, "ankle_pitch": 40,
                       "ankle_roll": 40, "waist_yaw": 200, "waist_roll": 40, "waist_pitch": 40, "shoulder_pitch": 40,
                       "shoulder_roll": 40, "shoulder_yaw": 40, "elbow": 40, "wrist_roll": 40, "wrist_pitch": 40,
                       "wrist_yaw": 40}
#: N·m/rad: g1.toml's stated departure on the legs and waist (a statically stable one-foot stance on
#: the servos, test_g1_foot_lift_closed_loop); the arms keep the published gains
DEPARTURE = {"hip_pitch": 200, "hip_roll": 200, "hip_yaw": 200, "knee": 300, "ankle_pitch": 500,
             "ankle_roll": 500, "waist_yaw": 200, "waist_roll": 200, "waist_pitch": 200}
CONFIGURED_STIFFNESS = {**PUBLISHED_STIFFNESS, **DEPARTURE}


@pytest.fixture(scope="module")
def g1():
    return paper_runs.robot("g1")


def group(joint: str) -> str:
    return joint.removeprefix("left_").removeprefix("right_").removesuffix("_joint")


def test_g1_has_29_joints_the_cited_gains_and_its_urdf_mass(g1):
    assert g1.n == 29 and g1.nv == 35
    assert g1.total_mass == pytest.approx(33.341, abs=1e-3)                        # kg, the URDF's
    for j, k in zip(g1.joint_names, g1.stiffness):
        assert k == CONFIGURED_STIFFNESS[group(j)], j
    talos = paper_runs.robot("talos")
    legs = [i for i, j in enumerate(talos.joint_names) if j.startswith("leg_")]
    hips_knees = [i for i, j in enumerate(g1.joint_names) if "hip" in j or "knee" in j]
    ratio = talos.stiffness[legs].max() / g1.stiffness[hips_knees]
    assert ratio.min() == pytest.approx(16.7, abs=0.1) and ratio.max() == 25.0     # still 17-25× softer
    published = np.array([PUBLISHED_STIFFNESS[group(j)] for j in g1.joint_names])
    assert (g1.stiffness / published).max() == 12.5                                 # the ankles: 500 / 40


def stl_bounds(path) -> tuple[np.ndarray, np.ndarray]:
    """Min and max vertex (m) of a binary STL file."""
    data = path.read_bytes()
    n = int(np.frombuffer(data[80:84], np.uint32)[0])
    tri = np.frombuffer(data[84:84 + 50 * n], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    v = tri["v"].reshape(-1, 3)
    return v.min(axis=0), v.max(axis=0)


@pytest.mark.parametrize("foot", FEET)
def test_g1_sole_frame_is_the_underside_of_the_foot_mesh(g1, foot):
    e = g1.effectors[foot]
    side = foot.split("_")[0]
    lo, hi = stl_bounds(g1.urdf_path.parents[1] / "meshes" / f"{side}_ankle_roll_link.STL")
    f = g1.model.frames[g1.frame_ids[foot]]
    parent = g1.model.frames[g1.model.getFrameId(f"{side}_ankle_roll_link")]
    X = parent.placement.inverse() * f.placement                                 # sole in the link frame
    np.testing.assert_allclose(X.rotation, np.eye(3), atol=1e-12)
    assert X.translation[2] == pytest.approx(lo[2], abs=1e-3)                    # m, on the underside
    hx, hy = e.sole_half_size
    assert lo[0] <= X.translation[0] - hx and X.translation[0] + hx <= hi[0]     # the box is inside the mesh
    assert lo[1] <= -hy and hy <= hi[1]
    assert abs(X.translation[0] - 0.5 * (lo[0] + hi[0])) < 0.005                 # centred on it (m)


def test_g1_default_posture_has_level_soles_on_the_floor(g1):
    data = g1.model.createData()
    pin.framesForwardKinematics(g1.model, data, g1.q_default)
    for foot in FEET:
        M = data.oMf[g1.frame_ids[foot]]
        assert abs(M.translation[2]) < 1e-9 and np.allclose(M.rotation, np.eye(3), atol=1e-9)


def test_g1_sim_servos_are_the_configured_springs(g1):
    """The simulator's position servos are the model's K and the configured damping (no hidden gain)."""
    from seiko_teleop.sim import Simulation
    sim = Simulation(g1)
    m, ids = sim.model, sim.sim_model.actuator_ids
    np.testing.assert_array_equal(m.actuator_gainprm[ids, 0], g1.stiffness)        # N·m/rad
    np.testing.assert_array_equal(-m.actuator_biasprm[ids, 1], g1.stiffness)
    np.testing.assert_array_equal(-m.actuator_biasprm[ids, 2], g1.damping)          # N·m·s/rad


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_standing_is_statically_stable_on_the_servos(name):
    """The flexible equilibrium of the default double-support stance has a positive definite stiffness
    on the contact manifold (SeikoController.static_stiffness; tangent coordinates m, rad). Measured:
    Talos 298, G1 39.9 (its arms' 40); G1 at the published gains: 0.5 (waist pitch 40, nearly neutral)."""
    from seiko_teleop.controller.pipeline import ControlPipeline
    robot = paper_runs.robot(name)
    p = ControlPipeline(robot, "seiko")
    p.reset(robot.q_default, list(FEET))
    assert p.controller.static_stiffness()[0] > 0.5 * robot.stiffness.min()


@pytest.mark.parametrize("gains", ["configured", "published"])
def test_one_foot_static_stiffness_against_the_potential_energy(g1, gains):
    """SeikoController.static_stiffness() against an independent computation: the finite-difference
    Hessian (joint coordinates) of the potential energy m·g·z_com + ½ Σ K (θ − q)² with the base placed
    so that the left sole stays at its frozen pose, at the one-foot flexible equilibrium reached from
    the default posture (its gradient: < 1e-5 N·m). The counts of negative eigenvalues (a coordinate-free
    property at an equilibrium) agree: 0 with g1.toml's gains, 2 with the published ones (measured
    -70.0 and -66.7 here; FD -192 and -162 in joint coordinates)."""
    import dataclasses

    from seiko_teleop.controller.pipeline import ControlPipeline
    K = g1.stiffness if gains == "configured" else np.array(
        [float(PUBLISHED_STIFFNESS[group(j)]) for j in g1.joint_names])
    robot = dataclasses.replace(g1, stiffness=K)
    p = ControlPipeline(robot, "seiko")
    p.reset(robot.q_default, list(FEET))
    c = p.controller
    c.set_contacts(np.array([True, False, False, False]), p._rotations(), p.retargeter.state.q)
    for _ in range(5):
        c.init(p.retargeter.state.q)
    w = c.static_stiffness()
    m, data = robot.model, robot.model.createData()
    fid, frozen, theta = robot.frame_ids["left_foot"], c.frozen["left_foot"], c.command.copy()

    def energy(qj):
        q = np.zeros(m.nq)
        q[6], q[7:] = 1.0, qj
        pin.framesForwardKinematics(m, data, q)
        base = frozen * data.oMf[fid].inverse()
        q[:3], q[3:7] = base.translation, pin.Quaternion(base.rotation).coeffs()
        return robot.total_mass * G * pin.centerOfMass(m, data, q)[2] + 0.5 * np.sum(K * (theta - qj) ** 2)
    q0, h = c.q[7:].copy(), 1e-4
    E = np.eye(robot.n) * h
    grad = np.array([(energy(q0 + e) - energy(q0 - e)) / (2 * h) for e in E])
    H = np.zeros((robot.n, robot.n))
    for i in range(robot.n):
        for j in range(i, robot.n):
            H[i, j] = H[j, i] = (energy(q0 + E[i] + E[j]) - energy(q0 + E[i] - E[j]) - energy(q0 - E[i] + E[j])
                                 + energy(q0 - E[i] - E[j])) / (4 * h * h)
    assert np.abs(grad).max() < 1e-5                                             # N·m: an equilibrium
    negative = int((w < 0).sum())
    assert negative == int((np.linalg.eigvalsh(H) < 0).sum()) == (0 if gains == "configured" else 2)


# --- closed loop: standing under the SEIKO Controller --------------------------------------------

STAND_SECONDS = 5.0


@pytest.fixture(scope="module")
def standing():
    return paper_runs.run("g1/standing", "seiko", STAND_SECONDS)


def weight_above_sensors(robot) -> float:
    m = robot.model
    below = 0.0
    for foot in FEET:
        j = m.frames[m.getFrameId(robot.effectors[foot].ft_sensor_frame)].parentJoint
        below += sum(m.inertias[k].mass for k in m.subtrees[j])
    return (robot.total_mass - below) * G


def test_g1_stands_under_seiko_and_the_soles_carry_its_weight(standing, g1):
    runner = standing
    m = runner.metrics_at_end
    assert not m["fell"] and m["solver_failures"] == 0
    assert runner.base_height.min() > 0.99 * g1.q_default[2]                     # m
    last = paper_runs.window(runner, STAND_SECONDS - 1.0, STAND_SECONDS)
    desired = sum(paper_runs.series(runner, f, 2, "desired")[last].mean() for f in FEET)
    measured = sum(paper_runs.series(runner, f, 2)[last].mean() for f in FEET)
    assert desired == pytest.approx(g1.total_mass * G, rel=1e-3)                 # N, the retargeting: m·g
    # the measured sole forces: the weight above the ankle sensors (the feet hang below them)
    assert measured == pytest.approx(weight_above_sensors(g1), rel=1e-3)


# --- retargeting: the foot lift (the run shared with the every-tick sweep of test_shipped_scenarios) ---

@pytest.mark.slow
@pytest.mark.xdist_group(paper_runs.KINEMATIC_GROUP)
def test_g1_foot_lift_unloads_at_the_rate_limit_then_lifts_and_reloads(g1):
    _, metrics, trace, _ = paper_runs.kinematic("g1/foot_lift")
    assert metrics["solver_failures"] == 0 and not metrics["rejected_commands"]
    t = np.asarray(trace.t)
    fz = np.array([f[2] for f in trace.force["right_foot"]])                    # N, desired
    z = np.array([p[2] for p in trace.pos["right_foot"]])                       # m, sole height
    rate = g1.effectors["right_foot"].force_rate                                # 30 N/s
    slope = np.diff(fz) / np.diff(t)
    unloading = (t[1:] > 2.5) & (fz[1:] > 5.0) & (t[1:] < 7.5)                  # after the start-up ramp
    assert slope.min() >= -rate - 1e-6                                          # never faster than the limit
    assert np.median(slope[unloading]) == pytest.approx(-rate, rel=0.02)        # and at the limit
    assert fz[trace.at(7.4)] < 1e-6 and trace.phase["right_foot"][trace.at(7.4)].value == "disabled"
    assert z[trace.at(9.9)] == pytest.approx(0.05, abs=2e-3)                    # lifted 5 cm
    assert abs(z[-1]) < 1e-3                                                   # m, put back (measured 0.41 mm)
    assert fz[-1] > 30.0                                                        # N, reloading (measured 75 N)


# --- closed loop: torso pushes scaled to G1's weight -----------------------------------------------

def test_g1_absorbs_the_scaled_torso_pushes(g1):
    """Two 22 N × 0.15 s forward pushes (Talos's 60 N × 327/915): no fall, the base stays up, the soles
    carry the weight again 2 s after the second push and the base is back near where it stood: it
    oscillates ±2.5 cm at ≈ 0.65 Hz (the lightly damped sagittal mode; open loop the same) and ends
    1.1 cm forward. At the published gains it ended 6.8 cm forward: that stance had a nearly neutral
    mode (static_stiffness +0.5, waist pitch 40), so each push's 3.3 N·s moved it along the mode and
    nothing brought it back (CoM x from -0.4 to +4.9 cm after the first push, +8.2 cm peak after the
    second; the controller's flexible base meanwhile went 5 cm backward)."""
    runner = paper_runs.run("g1/torso_push", "seiko")
    m = runner.metrics_at_end
    assert not m["fell"] and m["solver_failures"] == 0
    assert runner.base_height.min() > 0.98 * g1.q_default[2]                     # m
    last = paper_runs.window(runner, 6.0, 6.5)
    measured = sum(paper_runs.series(runner, f, 2)[last].mean() for f in FEET)
    assert measured == pytest.approx(weight_above_sensors(g1), rel=5e-3)        # N
    drift = runner.plant.sim.ground_truth().base_position[0] - runner.q_initial[0]
    assert abs(drift) < 0.03                                                     # m (measured 0.011)


# --- closed loop: a hand pushing on a wall, SEIKO against open loop ----------------------------------

def test_g1_wall_push_tracks_the_normal_force_with_seiko_and_clearly_worse_open_loop(g1):
    """g1/wall_push up to the end of its 20 N plateau (14 s): with the SEIKO Controller the hand's
    measured normal force (MuJoCo's, in the contact frame) is within 1 N of 20 N over 12.5–14 s
    (measured 19.9 N mean, 0.62 N worst). Open loop (retargeted joints straight to the servos, no
    wrench feedback) it stays far below: measured 4.9 N mean, 15.5 N worst error. (At the published gains the
    open-loop robot fell at 3.59 s, before the hand reached the wall.)"""
    seiko = paper_runs.run("g1/wall_push", "seiko", 14.0)
    assert not seiko.metrics_at_end["fell"] and seiko.metrics_at_end["solver_failures"] == 0
    plateau = paper_runs.window(seiko, 12.5, 14.0)
    desired = paper_runs.series(seiko, "left_hand", 2, "desired")[plateau]
    measured = paper_runs.series(seiko, "left_hand", 2)[plateau]
    np.testing.assert_allclose(desired, 20.0, atol=1e-4)                         # N, the pushing target
    assert np.abs(measured - 20.0).max() < 1.0                                   # N
    open_loop = paper_runs.run("g1/wall_push", "open_loop", 14.0)
    assert not open_loop.metrics_at_end["fell"]
    measured_ol = paper_runs.series(open_loop, "left_hand", 2)[plateau]
    assert np.abs(measured_ol - 20.0).mean() > 10.0                              # N: clearly worse


# --- closed loop: the foot lift on one foot, and the scaled downward torso push ---------------------

@pytest.mark.slow
def test_g1_foot_lift_closed_loop_lifts_holds_on_one_foot_and_puts_the_foot_back(g1):
    """g1/foot_lift under the SEIKO Controller (MuJoCo, lockstep): the right foot unloads at the rate
    limit with its measured force on the desired one, G1 stands on the left foot while the right one
    is lifted 5 cm and held, then puts it back and reloads it. With the published gains it fell
    backward at 8.57 s (the one-foot flexible equilibrium had eigenvalues -72.7 and -26.7)."""
    from seiko_teleop.server.runner import ScenarioRunner
    stiffness = {}

    def on_tick(r):
        if r.tick in (2000, 4500):              # 4 s double support, 9 s on one foot, foot lifted
            stiffness[r.tick] = r.pipeline.control.controller.static_stiffness()[0]
    runner = ScenarioRunner("g1/foot_lift", robot=g1, controller="seiko", meshes=False)
    sole_z, fid, data = [], g1.frame_ids["right_foot"], g1.model.createData()

    def track(r):
        on_tick(r)
        if r.tick % 25 == 0:
            pin.framesForwardKinematics(g1.model, data, r.plant.sim.q_pinocchio())
            sole_z.append((r.time, data.oMf[fid].translation[2]))
    m = runner.run(on_tick=track)
    assert not m["fell"] and m["solver_failures"] == 0 and m["controller_faults"] == 0
    assert min(stiffness.values()) > 5.0       # statically stable (measured 13.5 on one foot, 39.7)
    t, z = np.array(sole_z).T
    held = (t > 8.6) & (t < 10.0)
    assert z[held].min() > 0.045                                                 # m, lifted ≥ 4.5 cm (5 cm commanded)
    assert abs(z[-1]) < 1e-3                                                     # m, put back on the floor
    left, right = (paper_runs.series(runner, f, 2) for f in FEET)
    left_d, right_d = (paper_runs.series(runner, f, 2, "desired") for f in FEET)
    unloading = paper_runs.window(runner, 2.5, 6.0)
    assert np.abs(right[unloading] - right_d[unloading]).max() < 10.0             # N (measured ≈ 8 N)
    one_foot = paper_runs.window(runner, 9.0, 10.0)                             # held up, after the lift
    assert np.all(right_d[one_foot] == 0.0)
    total = left[one_foot] + right[one_foot]                                     # N: the foot hangs below its sensor
    weight = weight_above_sensors(g1)
    assert total.mean() == pytest.approx(weight, rel=5e-3)                       # N
    assert np.abs(total - weight).max() < 0.015 * weight                         # N (3.5 N at 8.6 s, the lift's end)
    end = paper_runs.window(runner, 14.5, 15.0)
    assert right[end].mean() > 50.0 and abs(right[end].mean() - right_d[end].mean()) < 10.0    # N, reloaded


def test_g1_absorbs_the_scaled_downward_torso_push(g1):
    """g1/torso_push_down: the paper's 200 N downward torso push × 327/915 = 72 N, held 2 s then
    released, in double support under SEIKO: no fall; while it acts the soles carry the weight plus
    72 N and the base sinks < 2 mm; after it the weight again. (At the published
    gains the CoM went 9 cm backward under it and G1 fell at 4.05 s.)"""
    runner = paper_runs.run("g1/torso_push_down", "seiko")
    m = runner.metrics_at_end
    assert not m["fell"] and m["solver_failures"] == 0
    weight = weight_above_sensors(g1)
    fz = sum(paper_runs.series(runner, f, 2) for f in FEET)
    pushed = paper_runs.window(runner, 1.5, 3.0)
    assert fz[pushed].mean() == pytest.approx(weight + 72.0, rel=5e-3)           # N
    assert runner.base_height.min() > g1.q_default[2] - 0.002                    # m
    after = paper_runs.window(runner, 4.0, 4.5)
    assert fz[after].mean() == pytest.approx(weight, rel=5e-3)                   # N
