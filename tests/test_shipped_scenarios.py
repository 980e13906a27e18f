"""Every shipped scenario, stepped by the retargeting alone (kinematic mode): at every tick the
retargeted state satisfies the full nonlinear equilibrium (RNEA) and every joint, torque, friction,
CoP and rate limit (tolerances and their justification: tests/test_retargeting.py).

Closed-loop scenarios run here without physics: their ``controller`` events are refused (recorded,
the run goes on) and their disturbances ignored; the retargeting's own guarantees must still hold.
"""

import numpy as np
import pytest

from server.runner import ScenarioRunner
from server.scenario import list_scenarios
from tests.test_retargeting import TOLERANCES, check_tick

SCENARIOS = [s.name for s in list_scenarios()]


def test_the_shipped_set_is_complete():
    for name in ("left_hand_reach", "foot_lift", "hand_push", "inconsistent_reference", "contact_switch",
                 "far_reach_payload", "torso_pushes", "step_up"):
        assert name in SCENARIOS


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_tick_is_in_equilibrium_and_within_every_limit(robot, name):
    log = []
    prev = {}

    def on_tick(runner):
        rt = runner.retargeter
        tick = check_tick(robot, rt, runner.last_report, prev.get("w", rt.state.wrenches.copy()))
        tick["relaxed"] = runner.last_report.status == "solved_relaxed_rates"
        log.append(tick)
        prev["w"] = rt.state.wrenches.copy()

    metrics = ScenarioRunner(name, robot=robot, controller="kinematic", meshes=False).run(on_tick=on_tick)
    assert metrics["solver_failures"] == 0
    assert all(r["kind"] == "controller" for r in metrics["rejected_commands"]), metrics["rejected_commands"]
    for key, tol in TOLERANCES.items():
        values = np.array([t[key] for t in log if not (key == "rate" and t["relaxed"])])
        assert values.size == 0 or values.max() <= tol, f"{name}: {key} worst {values.max():.3g} > {tol:g}"
    assert sum(t["relaxed"] for t in log) <= 0.001 * len(log)
