"""A live session becomes a scenario (issue 15, item 10): commands sent through the HTTP API of a
live stack of its own (real robot, control, recorder and API processes) are logged by the control node at
their control times; stopping the recording writes ``NAME.yaml`` beside ``NAME.rrd``; that file loads
with the scenario loader and, replayed in lockstep (:class:`server.runner.ScenarioRunner`, MuJoCo),
gives the live recording's desired wrenches within 1 N and targets within 1 mm at matching times.

Time alignment: the events are at the control node's pipeline time (``robot.dt`` × ticks run since
the epoch began: a loaded machine makes the live node skip frames, during which the desired motion
does not advance). A live state carries the pipeline time k·dt after k ticks (recorded as
``timing/pipeline_time``); the lockstep runner logs the state after its k-th tick at k·dt: the same
time. The session is paced on the pipeline time too, so it is the same session on any load.
A state sent right after a command (``P/control/state``) already shows it, before the tick at k·dt:
it is compared with the replay's states at k·dt and (k+1)·dt, the closer one. What remains is
physics: the live robot held its command over the frames the node skipped, the replay's did not
(measured here: ≤ 0.007 N on the desired wrenches, ≤ 0.33 mm on the hand target after the contact).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FEET, RERUN_ONCE, settled, start_stack
from test_api import http
from test_recording import column

from seiko_teleop.server.recording import RecordingReader
from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import load_scenario

pytestmark = [pytest.mark.timeout(300), pytest.mark.live, RERUN_ONCE]

WRENCH_TOL_N = 1.0      # N, desired contact forces, replay vs live
TARGET_TOL_M = 1e-3     # m, effector targets, replay vs live
PUSH_N = 480.0          # N on the left sole (of ≈ 854 N carried by both): a weight shift the feet can take


def _wait_pipeline_time(bus, stack, t: float) -> dict:
    """The first state whose pipeline has run ``t`` s of ticks (the same session on any load)."""
    return stack.wait_state(bus, lambda s: s.get("pipeline_time", 0.0) >= t, timeout=30)


@pytest.fixture(scope="module")
def replay_stack(tmp_path_factory):
    """Its own stack, not the shared one: a module after test_live that used the shared stack kept it
    running while test_live's node-killing tests started a second one, and on 2 cores the two
    stacks starved each other (test_live's robot-loss check failed in the suite, passed alone)."""
    st = start_stack(tmp_path_factory, "replay")
    yield st
    st.close()


def test_a_live_session_replays_in_lockstep_from_its_yaml(replay_stack, robot, tmp_path):
    st, port = replay_stack, replay_stack.api_port
    with st.client() as bus:
        epoch = st.wait_state(bus)["epoch"]          # a fresh epoch: the replay is as short as the session
        assert http(port, "POST", "/api/scenario", {})[0] == 200
        state = st.wait_state(bus, lambda s: s["epoch"] != epoch and s["time"] is not None and s["time"] > 0.3
                              and s["robot_link"] == "ok", timeout=60)
        status, reply = http(port, "POST", "/api/recording/start", {"name": "replay_me"})
        assert status == 200, reply
        t0 = state["pipeline_time"]
        steps = [("POST", "/api/targets/left_hand", {"delta": [0.04, 0.0, 0.03], "speed": 0.1}),   # reach
                 ("POST", "/api/contacts/left_hand", {"enabled": True, "normal": [-1.0, 0.0, 0.0]}),  # contact
                 ("POST", "/api/push/left_foot", {"normal_force": PUSH_N}),                           # push
                 ("POST", "/api/push/left_foot", {"normal_force": None}),                             # stop it
                 ("POST", "/api/contacts/left_hand", {"enabled": False})]                             # release
        at = (0.3, 1.0, 1.5, 2.0, 2.5)      # s after t0: the 5 cm reach (0.5 s at 0.1 m/s) ends before the contact
        for i, (method, path, body) in enumerate(steps):
            _wait_pipeline_time(bus, st, t0 + at[i])
            status, reply = http(port, method, path, body)
            assert status == 200, (path, reply)
        _wait_pipeline_time(bus, st, t0 + 3.0)
        status, reply = http(port, "POST", "/api/recording/stop")
        assert status == 200, reply
        assert settled(st.wait_state(bus)), "the live robot is not standing after the session"
    result = reply["result"]
    rrd, yaml_path = result["path"], result["scenario"]
    assert yaml_path == rrd.removesuffix(".rrd") + ".yaml", result

    scenario = load_scenario(yaml_path, robot=robot.name)       # the loader's checks pass
    kinds = [e.kind for e in scenario.events]
    assert kinds[-5:] == ["move", "contact", "push", "push", "contact"], kinds

    replay_rrd = tmp_path / "replay.rrd"
    ScenarioRunner(scenario, robot=robot, record_path=replay_rrd, meshes=False).run()
    with RecordingReader(rrd) as rec:
        live = rec.dataframe()
    with RecordingReader(replay_rrd) as rec:
        replay = rec.dataframe()

    t_pt, v_pt = column(live, "/timing/pipeline_time")
    assert np.all(np.diff(v_pt[:, 0]) >= 0)

    def pipeline_time(t):
        return v_pt[np.searchsorted(t_pt, t), 0]
    worst = {}
    for entity, tol in ([(f"/contacts/{n}/force/desired", WRENCH_TOL_N) for n in (*FEET, "left_hand")]
                        + [(f"/effectors/{n}/position/target", TARGET_TOL_M) for n in ("left_hand", "right_hand")]):
        t_live, v_live = column(live, entity)
        t_rep, v_rep = column(replay, entity)
        t_live = pipeline_time(t_live)                             # on the replay's timeline
        keep = t_live <= t_rep[-1] + 1e-9
        idx = np.clip(np.searchsorted(t_rep, t_live[keep] - 1e-6), 0, len(t_rep) - 1)
        assert np.all(np.abs(t_rep[idx] - t_live[keep]) < 1e-4), f"{entity}: times do not match"
        # a live state sent right after a command (P/control/state) shows it applied before the tick
        # at k·dt runs: it may match the replay's state after that tick, at (k+1)·dt, instead
        nxt = np.minimum(idx + 1, len(t_rep) - 1)
        err = np.minimum(np.abs(v_rep[idx] - v_live[keep]).max(axis=1), np.abs(v_rep[nxt] - v_live[keep]).max(axis=1))
        worst[entity] = (float(err.max()), tol, int(keep.sum()))
    print("max |replay − live| (value, tolerance, samples):", worst)
    assert all(diff < tol for diff, tol, _ in worst.values()), worst
    # the session did something: 0.5 s of the push raised the left sole's desired normal force (5.8 N measured)
    _, f_left = column(live, "/contacts/left_foot/force/desired")
    print(f"left_foot desired normal force range {np.ptp(f_left[:, 2]):.2f} N")
    assert np.ptp(f_left[:, 2]) > 4.0, np.ptp(f_left[:, 2])
