"""Every shipped scenario, stepped by the retargeting alone (kinematic mode): at every tick the
retargeted state satisfies the full nonlinear equilibrium (RNEA) and every joint, torque, friction,
CoP and rate limit (tolerances and their justification: tests/test_retargeting.py).

Closed-loop scenarios run here without physics: their ``controller`` events are refused (recorded,
the run goes on) and their disturbances ignored; the retargeting's own guarantees must still hold.
"""

import re
from pathlib import Path

import numpy as np
import pytest

from seiko_teleop.server.scenario import list_scenarios, load_scenario
from tests.paper_runs import KINEMATIC_GROUP, SHARED_KINEMATIC, kinematic
from tests.test_retargeting import TOLERANCES

SCENARIOS = [s.name for s in list_scenarios()]


def test_the_shipped_set_is_complete():
    for name in ("left_hand_reach", "foot_lift", "hand_push", "inconsistent_reference", "contact_switch",
                 "far_reach_payload", "torso_pushes", "step_up"):
        assert name in SCENARIOS
    for name in ("standing", "left_hand_reach", "foot_lift", "wall_push", "torso_push", "torso_push_down"):
        assert f"g1/{name}" in SCENARIOS


def docs_table() -> dict[str, list[str]]:
    """The rows of docs/scenarios.md's shipped-scenarios table: scenario name → its cells."""
    text = (Path(__file__).parents[1] / "docs" / "scenarios.md").read_text(encoding="utf-8")
    section = text.split("## Shipped scenarios", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| `") and len(cells) == 5:
            rows[cells[0].strip("`")] = cells[1:]
    return rows


def test_the_docs_list_every_shipped_scenario_with_its_controller_and_initial_contacts():
    rows = docs_table()
    assert sorted(rows) == sorted(SCENARIOS) and len(rows) == 16
    for name, (controller, contacts, duration, _) in rows.items():
        scn = load_scenario(name)
        assert re.findall(r"`(\w+)`", controller)[0] == scn.controller, name
        for e in (e for e in scn.events if e.kind == "controller"):     # the modes it switches to
            assert f"`{e.action.mode}` at {e.at:g} s" in controller, name
        if scn.controller_gains.gain_d is not None:
            assert f"gain_d: {scn.controller_gains.gain_d:g}" in controller, name
        named = [c for c in re.findall(r"`(\w+)`", contacts) if c in ("left_hand", "right_hand")]
        feet = ["left_foot", "right_foot"] if contacts.startswith("both feet") else []
        assert sorted(scn.initial.contacts) == sorted(feet + named), name
        assert ("initial.joints" in contacts) == bool(scn.initial.joints), name
        assert duration == f"{scn.duration:g} s", name


@pytest.mark.slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xdist_group(KINEMATIC_GROUP))
                                  if n in SHARED_KINEMATIC else n for n in SCENARIOS])
def test_every_tick_is_in_equilibrium_and_within_every_limit(name):
    _, metrics, _, log = kinematic(name)          # tests/paper_runs.py: one run, shared with test_runner
    assert metrics["solver_failures"] == 0
    assert all(r["kind"] == "controller" for r in metrics["rejected_commands"]), metrics["rejected_commands"]
    for key, tol in TOLERANCES.items():
        values = np.array([t[key] for t in log if not (key == "rate" and t["relaxed"])])
        assert values.size == 0 or values.max() <= tol, f"{name}: {key} worst {values.max():.3g} > {tol:g}"
    assert sum(t["relaxed"] for t in log) <= 0.001 * len(log)
