"""The flexibility model (paper eqs. 5–7) against the simulated spring equilibrium.

The SEIKO Controller predicts Δλ_flex = ∂λ/∂θcmd · Δθcmd from K and the rigid-body statics. MuJoCo
simulates the same joint springs (position servos with kp = K) with soft contacts; the wrench change
it settles to for a small command change (central finite difference, ±4 mrad, 3 s settling each,
averaged over the last 0.5 s) must match the prediction.
"""

import numpy as np
import pytest

from seiko_teleop.controller.seiko_controller import SeikoController
from seiko_teleop.controller.teleop import Retargeter
from seiko_teleop.sim import Simulation

DELTA = 0.004   # rad
CASES = {       # command change directions (joint → sign)
    "hip_roll": {"leg_left_2_joint": 1, "leg_right_2_joint": 1},
    "ankle_pitch_antisymmetric": {"leg_left_5_joint": 1, "leg_right_5_joint": -1},
    "left_knee": {"leg_left_4_joint": 1},
}


@pytest.fixture(scope="module")
def setup(robot):
    sim = Simulation(robot)
    rt = Retargeter(robot)
    ctrl = SeikoController(robot)
    ctrl.reset(rt.state.q, rt.state.wrenches, rt.switcher.active_mask(),
               {n: s.rotation for n, s in rt.contacts.items()})
    for _ in range(3):
        ctrl.init(rt.state.q)
    return robot, sim, ctrl


def settled_wrenches(robot, sim, theta, duration=3.0):
    sim.set_joint_commands(theta)
    samples = []
    for k in range(int(round(duration / robot.dt))):
        sim.step()
        if (k + 1) * robot.dt > duration - 0.5:
            samples.append(sim.read_sensors().stacked_wrenches(list(robot.effectors)))
    return np.mean(samples, axis=0)


def simulated_change(robot, sim, direction):
    theta0 = robot.q_default[7:].copy()
    out = []
    for sign in (1.0, -1.0):
        sim.reset(robot.q_default)
        settled_wrenches(robot, sim, theta0)
        out.append(settled_wrenches(robot, sim, theta0 + sign * direction))
    return (out[0] - out[1]) / 2.0


def test_flexible_state_matches_the_simulated_standing_forces(setup):
    robot, sim, ctrl = setup
    sim.reset(robot.q_default)
    measured = settled_wrenches(robot, sim, robot.q_default[7:])
    # the model's feet carry the full weight; the sensors miss the feet below them (≈ 31 N in all)
    predicted_share = ctrl.wrenches[2] / (ctrl.wrenches[2] + ctrl.wrenches[8])
    measured_share = measured[2] / (measured[2] + measured[8])
    assert predicted_share == pytest.approx(measured_share, abs=0.01)
    # totals: the model carries the whole weight, the sensors the weight above them
    g = 9.81
    assert ctrl.wrenches[2] + ctrl.wrenches[8] == pytest.approx(robot.total_mass * g, rel=1e-3)   # 885.6 N
    assert measured[2] + measured[8] == pytest.approx(854.1, rel=0.01)                             # N
    # and the moment split: each foot's CoP stays under it in both (the model's within 5 mm of MuJoCo's)
    for f, t in ((2, 3), (8, 9)):
        cop_model = np.array([-ctrl.wrenches[t + 1], ctrl.wrenches[t]]) / ctrl.wrenches[f]
        cop_sim = np.array([-measured[t + 1], measured[t]]) / measured[f]
        assert np.abs(cop_model - cop_sim).max() < 0.005                                          # m


@pytest.mark.parametrize("case", list(CASES))
def test_predicted_wrench_change_matches_finite_differences_of_the_simulation(setup, case):
    robot, sim, ctrl = setup
    direction = np.zeros(robot.n)
    for joint, sign in CASES[case].items():
        direction[robot.joint_names.index(joint)] = sign * DELTA
    predicted = ctrl.predict_wrench_change(direction)[:12]          # both feet, 12 components
    simulated = simulated_change(robot, sim, direction)[:12]
    # normal forces (N): within 15 % (MuJoCo's soft contacts add a little compliance the model lacks)
    for i in (2, 8):
        assert predicted[i] == pytest.approx(simulated[i], rel=0.15), (predicted[i], simulated[i])
    # the whole feet wrench change points the same way (cosine similarity)
    cos = predicted @ simulated / (np.linalg.norm(predicted) * np.linalg.norm(simulated))
    assert cos > 0.98
    # a 4 mrad command change moves tens of newtons: the map is far from negligible
    assert abs(simulated[2]) > 20.0
