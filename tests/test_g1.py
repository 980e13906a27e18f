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
#: N·m/rad: unitree_rl_lab UNITREE_G1_29DOF_CFG (the source cited in g1.toml); ankle pitch is the
#: config's stated departure (300, not 40: at 40 the robot tips over on its servos)
CITED_STIFFNESS = {"hip_pitch": 100, "hip_roll": 100, "hip_yaw": 100, "knee": 150, "ankle_pitch": 300,
                   "ankle_roll": 40, "waist_yaw": 200, "waist_roll": 40, "waist_pitch": 40, "shoulder_pitch": 40,
                   "shoulder_roll": 40, "shoulder_yaw": 40, "elbow": 40, "wrist_roll": 40, "wrist_pitch": 40,
                   "wrist_yaw": 40}


@pytest.fixture(scope="module")
def g1():
    return paper_runs.robot("g1")


def group(joint: str) -> str:
    return joint.removeprefix("left_").removeprefix("right_").removesuffix("_joint")


def test_g1_has_29_joints_the_cited_gains_and_its_urdf_mass(g1):
    assert g1.n == 29 and g1.nv == 35
    assert g1.total_mass == pytest.approx(33.341, abs=1e-3)                        # kg, the URDF's
    for j, k in zip(g1.joint_names, g1.stiffness):
        assert k == CITED_STIFFNESS[group(j)], j
    talos = paper_runs.robot("talos")
    legs = [i for i, j in enumerate(talos.joint_names) if j.startswith("leg_")]
    hips_knees = [i for i, j in enumerate(g1.joint_names) if "hip" in j or "knee" in j]
    ratio = talos.stiffness[legs].max() / g1.stiffness[hips_knees]
    assert ratio.min() == pytest.approx(33.3, abs=0.1) and ratio.max() == 50.0     # "30-50× softer"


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
    """Two 22 N × 0.15 s forward pushes (Talos's 60 N × 327/915): no fall, the base stays up and the
    soles carry the weight again 2 s after the second push. (The base ends ≈ 7 cm forward of where it
    stood: measured, not yet explained.)"""
    runner = paper_runs.run("g1/torso_push", "seiko")
    m = runner.metrics_at_end
    assert not m["fell"] and m["solver_failures"] == 0
    assert runner.base_height.min() > 0.98 * g1.q_default[2]                     # m
    last = paper_runs.window(runner, 6.0, 6.5)
    measured = sum(paper_runs.series(runner, f, 2)[last].mean() for f in FEET)
    assert measured == pytest.approx(weight_above_sensors(g1), rel=5e-3)        # N


# --- closed loop: a hand pushing on a wall, SEIKO against open loop ----------------------------------

def test_g1_wall_push_tracks_the_normal_force_with_seiko_and_open_loop_falls(g1):
    """g1/wall_push up to the end of its 20 N plateau (14 s): with the SEIKO Controller the hand's
    measured normal force (MuJoCo's, in the contact frame) is within 1 N of 20 N over 12.5–14 s
    (measured ≈ 19.8 N in magnitude). Open loop (retargeted joints straight to the servos) G1's soft
    joints sag and it falls before the hand reaches the wall (measured: 3.59 s)."""
    seiko = paper_runs.run("g1/wall_push", "seiko", 14.0)
    assert not seiko.metrics_at_end["fell"] and seiko.metrics_at_end["solver_failures"] == 0
    plateau = paper_runs.window(seiko, 12.5, 14.0)
    desired = paper_runs.series(seiko, "left_hand", 2, "desired")[plateau]
    measured = paper_runs.series(seiko, "left_hand", 2)[plateau]
    np.testing.assert_allclose(desired, 20.0, atol=1e-4)                         # N, the pushing target
    assert np.abs(measured - 20.0).max() < 1.0                                   # N
    open_loop = paper_runs.run("g1/wall_push", "open_loop", 4.5)
    assert open_loop.metrics_at_end["fell"] and open_loop.metrics_at_end["fall_time_s"] < 4.5
