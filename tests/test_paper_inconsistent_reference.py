"""Paper Fig. S1 (inconsistent reference): SEIKO shifts the CoM to realise an equal split that the
posture does not support; the effector-admittance baseline cannot, and falls or diverges.

The scenario starts in open loop; at 6 s the event switches to the mode under test, so the run is
made with the scenario's file and only the switched-to mode differs.
"""

import numpy as np
import pytest

from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import load_scenario
from tests.paper_runs import robot, series, times, window

pytestmark = pytest.mark.slow        # whole closed-loop runs of a shipped scenario

START = 6.0   # s, the controller starts
END = 20.0    # s, the scenario's duration


def run_with(mode: str) -> ScenarioRunner:
    runner = ScenarioRunner(load_scenario("inconsistent_reference").with_controller(mode), robot=robot())
    runner.metrics_at_end = runner.run()
    return runner


@pytest.fixture(scope="module")
def seiko():
    return run_with("seiko")


@pytest.fixture(scope="module")
def admittance():
    return run_with("admittance")


def split(runner):
    """Left share of the summed measured sole normal forces, per sample."""
    left, right = series(runner, "left_foot", 2), series(runner, "right_foot", 2)
    return left / np.maximum(left + right, 1.0)


def test_reference_is_inconsistent_before_the_controller_starts(seiko):
    s = split(seiko)[window(seiko, 5.0, START)]
    # open loop: the posture keeps most of the weight on the right foot, far from the 50 % asked for
    assert s.max() < 0.46
    desired = series(seiko, "left_foot", 2, "desired")[window(seiko, 2.0, START)]
    np.testing.assert_allclose(desired, 416.0, atol=1e-9)


def test_seiko_reaches_the_equal_split_within_6_s_and_stays_up(seiko):
    s = split(seiko)
    t = times(seiko)
    inside = np.abs(s - 0.5) <= 0.025            # equal split within 5 % of the 50 % share
    # the first time after which it stays inside until the end
    outside_after_start = np.flatnonzero(~inside & (t >= START))
    settle = t[outside_after_start[-1] + 1] if outside_after_start.size else START
    assert settle - START <= 6.0, f"settled {settle - START:.2f} s after the start"
    m = seiko.metrics_at_end
    assert not m["fell"] and m["controller_faults"] == 0 and m["solver_failures"] == 0
    assert m["min_base_height_m"] > 0.95
    # the measured total stays the weight above the sensors (854 N): the CoM moved, not the load
    total = series(seiko, "left_foot", 2) + series(seiko, "right_foot", 2)
    assert total[window(seiko, 10.0, 14.0)].mean() == pytest.approx(854.1, rel=0.01)


def test_seiko_moves_the_com_toward_the_middle(seiko):
    # without ground truth in the controller: the flexible model's posture moves the pelvis over
    # the middle of the feet; checked on the simulator's CoM
    sim = seiko.plant.sim
    com_y_end = sim.ground_truth().com[1]
    assert abs(com_y_end) < 0.022      # started near −0.03 m, the middle of the feet is 0


def test_admittance_falls_or_diverges(admittance):
    m = admittance.metrics_at_end
    s = split(admittance)
    diverged = np.any(np.abs(s[window(admittance, START, END)] - 0.5) > 0.3)
    assert m["fell"] or diverged
    if m["fell"]:
        assert START < m["fall_time_s"] < END


def test_admittance_carries_the_com_moment_in_the_ankles(admittance):
    # the mechanism: the normal split is met by raising the loaded foot, so the CoM's moment goes
    # to the ankle roll torques, which drift away from their targets until the robot tips
    roll_error = np.abs(series(admittance, "right_foot", 3) - series(admittance, "right_foot", 3, "desired"))
    assert roll_error[window(admittance, START - 1.0, START)].mean() < 5.0          # N·m, before
    assert roll_error[window(admittance, START + 6.0, START + 8.0)].mean() > 15.0   # N·m, after
