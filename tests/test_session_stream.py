"""The recorder builds a live session's scenario from the control node's ``P/control/session`` stream
(issue 15, item 9: the control node no longer rebuilds the whole session for it).

Real processes on loopback: a hub, the robot (MuJoCo, 500 Hz), the control node and the recorder.
The YAML a recording's stop writes holds the same events at the same times (one stamp: exact to the
6-decimal rounding, far inside one 2 ms tick) as the control node's own log of the session
(``P/control/session/log``); messages a recorder did not receive (here: sent while it was killed)
are reported on its stderr, asked again once and counted in the stop reply (``scenario_recovered``).
"""

from __future__ import annotations

import signal
import time

import pytest
from test_recording_crash import recording_stack, start_recording

from seiko_teleop.server.scenario import load_scenario

pytestmark = [pytest.mark.timeout(400), pytest.mark.live]
TICK_S = 0.002


def _move(bus, dz: float) -> int:
    """1, or 0 when this move replaced a queued one before the loop's next tick (``coalesced``: that
    one is never applied nor logged), so that the sum over the moves is the number the control node
    applied and logged."""
    r = bus.request(bus.keys.control_command, {"type": "move", "effector": "left_hand", "delta": [0.0, 0.0, dz]},
                    timeout=10)
    assert r and r["ok"], r
    return 0 if r["result"].get("coalesced") else 1


def _control_log(bus, session: int) -> list[dict]:
    """The control node's own record of the session: every message, seq 0 on, page by page."""
    out, first = [], 0
    while True:
        r = bus.request(bus.keys.control_session_log, {"session": session, "from": first, "to": first + 10_000},
                        timeout=10)
        assert r and r["ok"], r
        out += r["result"]["messages"]
        if not r["result"]["messages"] or out[-1]["seq"] >= r["result"]["last"]:
            return out
        first = out[-1]["seq"] + 1


def _same_events(yaml_path, log: list[dict], robot) -> int:
    scn = load_scenario(yaml_path, robot=robot.name)               # the loader's checks pass
    commands = [m for m in log if m["kind"] == "command"]
    assert len(scn.events) == len(commands) > 0
    for e, m in zip(scn.events, commands, strict=True):
        assert abs(e.at - m["at"]) <= 1e-6 < TICK_S, (e, m)
        assert e.model_dump(exclude={"at"}, exclude_none=True)[e.kind] == \
            type(e).model_validate({"at": 0.0, **m["event"]}).model_dump(exclude_none=True)[e.kind]
    assert scn.controller == log[0]["controller"]
    return len(commands)


def _stop(bus) -> dict:
    r = bus.request(bus.keys.recorder_request, {"action": "stop"}, timeout=30)
    assert r and r["ok"], r
    return r["result"]


def test_the_recorders_yaml_is_the_control_nodes_session_even_across_a_recorder_crash(tmp_path, robot):
    with recording_stack(tmp_path, "first") as (st, bus, _, recordings):
        applied = 0
        for k in range(4):
            applied += _move(bus, 0.01 * (-1) ** k)
            time.sleep(0.2)
        time.sleep(0.5)
        first = _stop(bus)
        session = st.wait_state(bus)["session"]
        log = _control_log(bus, session)
        n = _same_events(first["scenario"], log, robot)
        print("first recording:", {k: v for k, v in first.items() if k.startswith("scenario")}, n, "commands")
        assert first["scenario_missing"] == [] and n == applied >= 1

        st.stop("recorder", sig=signal.SIGKILL)                   # two commands it never receives
        lost = _move(bus, 0.01) + _move(bus, -0.01)
        st.start("recorder", "--recordings-dir", str(recordings), "--no-meshes", name="recorder2")
        st.wait_alive(bus, "recorder", timeout=90)
        start_recording(bus, "second")
        time.sleep(1.0)
        last = _move(bus, 0.01)
        time.sleep(0.5)
        second = _stop(bus)
        assert st.wait_state(bus)["session"] == session
        log = _control_log(bus, session)
        n = _same_events(second["scenario"], log, robot)           # the session since its start
        print("second recording:", {k: v for k, v in second.items() if k.startswith("scenario")}, n, "commands")
        assert n == applied + lost + last and second["scenario_missing"] == []
        assert second["scenario_recovered"] == 1 + applied + lost   # the start and every earlier command
        text = st.log("recorder2")
        assert "asked again from the control node" in text, text[-2000:]
