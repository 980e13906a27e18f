"""Paper Fig. 6 (far reach with an unmodelled load): the left hand reaches forward as far as the
retargeting allows, then a load the controller does not know about hangs on the gripper.

Scenario ``far_reach_payload`` (seiko): at 1 s the left hand is sent to [1.2, 0.3, 0.8] m at
0.05 m/s, far out of reach; it saturates near x = 0.99 m. From 17 s a 1 kg weight (9.81 N down on
``gripper_left_base_link``) pulls on the hand until the end (27 s). The paper hung 9 kg on Talos's
ball hand; this model's arm (shoulder roll 22.3 N·m, wrist 6.6 N·m) already sits at the
retargeting's 0.65 torque ratio on the shoulder at full reach and each kg at the gripper adds
≈ 0.17 of its effort, so 2 kg would saturate it and the arm would give way: 1 kg is what it holds.

The measured joint torques are read from the simulator every tick (``on_tick``).
"""

import numpy as np
import pytest

from seiko_teleop.server.runner import ScenarioRunner
from tests.paper_runs import robot, series, times, window

pytestmark = pytest.mark.slow        # whole closed-loop runs of a shipped scenario

LOAD = 17.0              # s, the load is applied
END = 27.0               # s
LIMIT = 0.75             # robot.controller_torque_ratio (checked below)
GROUPS = {               # joint groups of the report (left arm reaches)
    "hip_pitch": ("leg_left_3_joint", "leg_right_3_joint"),
    "knee": ("leg_left_4_joint", "leg_right_4_joint"),
    "ankle_pitch": ("leg_left_5_joint", "leg_right_5_joint"),
    "hip_roll": ("leg_left_2_joint", "leg_right_2_joint"),
    "torso": ("torso_1_joint", "torso_2_joint"),
    "shoulder": ("arm_left_1_joint", "arm_left_2_joint", "arm_left_3_joint"),
    "elbow": ("arm_left_4_joint",),
    "wrist": ("arm_left_5_joint", "arm_left_6_joint", "arm_left_7_joint"),
}


class Reach:
    """The finished run, with |τ_read| / τ_URDF (ticks × n) and the retargeted hand position (ticks × 3)."""

    def __init__(self):
        R = robot()
        self.runner = ScenarioRunner("far_reach_payload", robot=R, controller="seiko")
        ratios, hand = [], []

        def on_tick(run):
            ratios.append(np.abs(run.plant.sim.read_sensors().joint_torques) / R.effort_limit)
            hand.append(run.retargeter.effector_pose("left_hand").translation.copy())

        self.metrics = self.runner.run(on_tick=on_tick)
        self.ratios, self.hand = np.array(ratios), np.array(hand)
        self.names = R.joint_names

    def peak(self, group: str, t0: float, t1: float) -> float:
        idx = [self.names.index(j) for j in GROUPS[group]]
        return float(self.ratios[window(self.runner, t0, t1)][:, idx].max())


@pytest.fixture(scope="module")
def reach():
    return Reach()


def cop_x(runner, foot: str, source: str) -> np.ndarray:
    """m, sagittal centre of pressure −τy/fz in the sole frame."""
    return -series(runner, foot, 4, source) / np.maximum(series(runner, foot, 2, source), 1.0)


def test_stays_up_without_faults(reach):
    m = reach.metrics
    assert not m["fell"] and m["fall_time_s"] is None
    assert m["solver_failures"] == 0 and m["controller_faults"] == 0
    assert m["rejected_commands"] == [] and m["ignored_events"] == []
    assert m["min_base_height_m"] > 0.9          # m: the retargeting crouches to ≈ 0.945 m, no collapse


def test_hand_reaches_as_far_as_the_retargeting_allows(reach):
    x0, x_load, x_end = reach.hand[0, 0], reach.hand[int(LOAD / 0.002) - 1, 0], reach.hand[-1, 0]
    assert x0 == pytest.approx(0.397, abs=0.005)                 # m, default posture
    assert x_load - x0 == pytest.approx(0.59, abs=0.04)          # m forward (paper: ~27 → ~90 cm)
    assert x_end < 1.05                                          # m: saturated, far short of the 1.2 m goal
    # saturated: the last 2 s before the load moved it less than 1 cm
    assert x_load - reach.hand[int((LOAD - 2.0) / 0.002), 0] < 0.01


def test_desired_cop_saturates_at_the_front_edge(reach):
    r = reach.runner
    hold = window(r, 10.0, END)
    for foot in ("left_foot", "right_foot"):
        d = cop_x(r, foot, "desired")[hold]
        assert d.min() > 0.039 and d.max() < 0.0401              # m: the 4 cm CoP box edge
        meas = cop_x(r, foot, "measured")
        # measured follows (≈ 4.1 cm) before the load; the load pushes it to ≈ 5 cm, the controller
        # brings it back toward 4 cm while the load stays
        assert meas[window(r, 12.0, LOAD)].mean() == pytest.approx(0.04, abs=0.005)
        after, late = meas[window(r, LOAD + 0.5, LOAD + 1.5)].mean(), meas[window(r, END - 2.0, END)].mean()
        assert after > 0.046
        assert late < after - 0.004 and late == pytest.approx(0.04, abs=0.0075)


def test_torque_ratios_stay_near_the_controller_limit(reach):
    assert robot().controller_torque_ratio == LIMIT
    # legs and torso, where the controller adapts the posture: within the limit, with and without load
    for group in ("hip_pitch", "knee", "ankle_pitch", "hip_roll", "torso"):
        assert reach.peak(group, 0.5, LOAD) < LIMIT + 0.03, group     # measured ≤ 0.72 (torso)
        assert reach.peak(group, LOAD, END) < LIMIT + 0.03, group     # measured ≤ 0.70 (hip pitch)
    # the arm before the load: within the limit
    for group in ("shoulder", "elbow", "wrist"):
        assert reach.peak(group, 0.5, LOAD) < LIMIT, group           # shoulder 0.68, elbow 0.52
    # with the load the shoulder roll carries it directly: the controller cannot unload it without
    # moving the hand off its retargeted pose, so it overshoots the 0.75 limit by ≤ 0.12 (≈ 0.84;
    # the paper saw +0.07 over its 0.6) and stays below the physical 1.0
    assert LIMIT < reach.peak("shoulder", LOAD, END) < LIMIT + 0.12
    assert reach.peak("elbow", LOAD, END) < LIMIT                     # ≈ 0.57
    assert reach.peak("wrist", LOAD, END) < LIMIT                     # ≈ 0.39
    assert reach.ratios.max() < 0.95


def test_load_shows_in_the_measured_foot_forces(reach):
    r = reach.runner
    total = series(r, "left_foot", 2) + series(r, "right_foot", 2)
    before, after = total[window(r, 14.0, LOAD)].mean(), total[window(r, END - 2.0, END)].mean()
    assert after - before == pytest.approx(9.81, abs=3.0)            # N: the 1 kg weight
    assert times(r)[-1] == pytest.approx(END)
