"""Stairs (paper video, seiko-papers.md §6C item 17): a hand-supported 15 cm step-up.

Scenario ``step_up`` (seiko): the right hand rests on a rail beside the robot, a 15 cm step is in
front. The right foot is unloaded, lifted 20 cm, moved 30 cm forward above the step, lowered onto
it and re-enabled (17 s); then the left foot is unloaded (the weight goes onto the step), brought
up the same way and re-enabled (41 s). The tests check that the robot never falls and the feet on
the step carry measured load. The sole positions are read from the simulator (ground truth) for
the checks only.
"""

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop.server.runner import ScenarioRunner
from tests.paper_runs import robot, series, window

pytestmark = pytest.mark.slow        # whole closed-loop runs of a shipped scenario

STEP_TOP = 0.15        # m, the step's top face
STEP_X = (0.15, 0.60)  # m, the step's extent along x


class StepUp:
    """The finished run with the simulator's sole positions (ticks × 2 × 3, left then right)."""

    def __init__(self):
        R = robot()
        self.runner = ScenarioRunner("step_up", robot=R, controller="seiko")
        data = R.model.createData()
        ids = [R.frame_ids[n] for n in ("left_foot", "right_foot")]
        soles = []

        def on_tick(run):
            pin.framesForwardKinematics(R.model, data, run.plant.sim.q_pinocchio())
            soles.append([data.oMf[i].translation.copy() for i in ids])

        self.metrics = self.runner.run(on_tick=on_tick)
        self.soles = np.array(soles)


@pytest.fixture(scope="module")
def step_up():
    return StepUp()


def test_no_fall_and_every_command_accepted(step_up):
    m = step_up.metrics
    assert not m["fell"] and m["fall_time_s"] is None
    assert m["min_base_height_m"] > 0.95            # m (lowest ≈ 1.03 m, while the weight shifts)
    assert m["solver_failures"] == 0 and m["controller_faults"] == 0 and m["rejected_commands"] == []
    for foot in ("left_foot", "right_foot"):
        assert m["contacts"][foot]["phase"] == "enabled"
        assert [c["to"] for c in m["phase_changes"] if c["effector"] == foot] == \
            ["disabling", "disabled", "enabling", "enabled"]
    # up on the step: the base is ≈ 12 cm higher than standing (1.05 m)
    assert step_up.runner.base_height[-1] == pytest.approx(1.05 + 0.125, abs=0.02)


def test_retargeting_solves_stay_fast(step_up):
    """No long run of slow warm solves: a stale ProxSuite preconditioner once made ≈ 500 consecutive
    ticks around the re-enabled right foot (20.5–21.5 s) take 600–1300 iterations (8–17 ms) each;
    it is now recomputed after a contact switch and after a slow solve."""
    q = step_up.metrics["qp_iterations"]
    assert q["median"] <= 3
    assert q["slow_ticks"] <= 80, q          # ticks over dense_qp.SLOW_SOLVE_ITERATIONS (100)


def test_both_feet_end_on_the_step(step_up):
    for k in (0, 1):                                                    # left, right
        end = step_up.soles[-1, k]
        assert end[2] == pytest.approx(STEP_TOP, abs=0.005)             # m: on the top face
        assert STEP_X[0] + 0.10 <= end[0] <= STEP_X[1] - 0.10           # m: the whole sole on it
        assert end[0] == pytest.approx(0.30, abs=0.02)


def test_right_foot_on_the_step_carries_the_load(step_up):
    r = step_up.runner
    # first foot up, loaded, before the weight shift (17–21.5 s): ≈ 245 N desired
    f = series(r, "right_foot", 2)[window(r, 20.5, 21.5)]
    d = series(r, "right_foot", 2, "desired")[window(r, 20.5, 21.5)]
    assert f.min() > 100.0                                              # N, measured
    assert np.abs(f - d).mean() < 30.0                                  # N
    # the whole weight on it while the left foot is in the air (≈ 850 N measured)
    assert series(r, "right_foot", 2)[window(r, 35.0, 40.0)].mean() > 800.0
    # at the end it carries ≈ 640 N
    assert series(r, "right_foot", 2)[window(r, r.time - 0.5, r.time)].min() > 100.0


def test_left_foot_reloaded_on_the_step(step_up):
    r = step_up.runner
    f = series(r, "left_foot", 2)[window(r, r.time - 0.5, r.time)]
    assert f.min() > 100.0                                              # N (≈ 200 N, still ramping at 60 N/s)


def test_feet_cleared_the_step_edge(step_up):
    for k in (0, 1):
        # while a sole's front (x + 10 cm) was over the step it was above the top face
        sole = step_up.soles[:, k]
        over = sole[:, 0] + 0.10 > STEP_X[0]
        assert over.any()
        assert sole[over, 2].min() > STEP_TOP - 0.002                   # m
        assert sole[:, 2].max() == pytest.approx(0.20, abs=0.02)        # m, lifted 20 cm


def test_the_hand_on_the_rail_is_loaded_until_the_body_rises(step_up):
    r = step_up.runner
    # N, measured normal force on the rail: 50–95 N until the left foot leaves the floor (≈ 32 s)
    assert series(r, "right_hand", 2)[window(r, 1.0, 32.0)].min() > 20.0
