"""A live session becomes a scenario (issue 15, item 10): commands sent through the HTTP API of the
shared live stack (real robot, control, recorder and API processes) are logged by the control node at
their control times; stopping the recording writes ``NAME.yaml`` beside ``NAME.rrd``; that file loads
with the scenario loader and, replayed in lockstep (:class:`server.runner.ScenarioRunner`, MuJoCo),
gives the live recording's desired wrenches within 1 N and targets within 1 mm at matching times.

Time alignment: the live recording's ``sim_time`` is robot time; control time = robot time −
``time_offset`` (the robot time of the epoch's first frame, in the scenario reply). A live state is
the one after the tick at control time t; the lockstep runner logs the state after its tick at t
with time t + dt. So replay time = live time − time_offset + dt.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FEET, RERUN_ONCE, settled
from test_api import http
from test_recording import column

from server.recording import RecordingReader
from server.runner import ScenarioRunner
from server.scenario import load_scenario

pytestmark = [pytest.mark.timeout(300), pytest.mark.live, RERUN_ONCE]

WRENCH_TOL_N = 1.0      # N, desired contact forces, replay vs live
TARGET_TOL_M = 1e-3     # m, effector targets, replay vs live
PUSH_N = 480.0          # N on the left sole (of ≈ 854 N carried by both): a weight shift the feet can take


def _wait_control_time(bus, stack, t: float) -> dict:
    return stack.wait_state(bus, lambda s: (s.get("control_time") or 0.0) >= t, timeout=30)


def test_a_live_session_replays_in_lockstep_from_its_yaml(shared_stack, robot, tmp_path):
    st, port = shared_stack, shared_stack.api_port
    with st.client() as bus:
        epoch = st.wait_state(bus)["epoch"]          # a fresh epoch: the replay is as short as the session
        assert http(port, "POST", "/api/scenario", {})[0] == 200
        state = st.wait_state(bus, lambda s: s["epoch"] != epoch and s["time"] is not None and s["time"] > 0.3
                              and s["robot_link"] == "ok", timeout=60)
        status, reply = http(port, "POST", "/api/recording/start", {"name": "replay_me"})
        assert status == 200, reply
        t0 = state["control_time"]
        steps = [("POST", "/api/targets/left_hand", {"delta": [0.04, 0.0, 0.03], "speed": 0.1}),   # reach
                 ("POST", "/api/contacts/left_hand", {"enabled": True, "normal": [-1.0, 0.0, 0.0]}),  # contact
                 ("POST", "/api/push/left_foot", {"normal_force": PUSH_N}),                           # push
                 ("POST", "/api/push/left_foot", {"normal_force": None}),                             # stop it
                 ("POST", "/api/contacts/left_hand", {"enabled": False})]                             # release
        for i, (method, path, body) in enumerate(steps):
            _wait_control_time(bus, st, t0 + 0.5 * (i + 1))
            status, reply = http(port, method, path, body)
            assert status == 200, (path, reply)
        _wait_control_time(bus, st, t0 + 3.5)
        status, reply = http(port, "POST", "/api/recording/stop")
        assert status == 200, reply
        assert settled(st.wait_state(bus)), "the live robot is not standing after the session"
    result = reply["result"]
    rrd, yaml_path = result["path"], result["scenario"]
    assert yaml_path == rrd.removesuffix(".rrd") + ".yaml", result

    scenario = load_scenario(yaml_path, robot=robot.name)       # the loader's checks pass
    kinds = [e.kind for e in scenario.events]
    assert kinds[-5:] == ["move", "contact", "push", "push", "contact"], kinds
    with st.client() as bus:
        offset = bus.request(bus.keys.control_scenario, {"name": "x"}, timeout=5)["result"]["time_offset"]

    replay_rrd = tmp_path / "replay.rrd"
    ScenarioRunner(scenario, robot=robot, record_path=replay_rrd, meshes=False).run()
    with RecordingReader(rrd) as rec:
        live = rec.dataframe()
    with RecordingReader(replay_rrd) as rec:
        replay = rec.dataframe()

    dt = robot.dt
    worst = {}
    for entity, tol in ([(f"/contacts/{n}/force/desired", WRENCH_TOL_N) for n in (*FEET, "left_hand")]
                        + [("/effectors/left_hand/position/target", TARGET_TOL_M),
                           ("/effectors/right_hand/position/target", TARGET_TOL_M)]):
        t_live, v_live = column(live, entity)
        t_rep, v_rep = column(replay, entity)
        t_live = t_live - offset + dt                              # on the replay's timeline
        keep = t_live <= t_rep[-1] + 1e-9
        idx = np.clip(np.searchsorted(t_rep, t_live[keep] - 1e-6), 0, len(t_rep) - 1)
        assert np.all(np.abs(t_rep[idx] - t_live[keep]) < 1e-4), f"{entity}: times do not match"
        diff = np.abs(v_rep[idx] - v_live[keep]).max()
        worst[entity] = diff
        print(f"{entity}: {keep.sum()} samples, max |replay − live| = {diff:.4g}")
        assert diff < tol, (entity, diff, tol)
    # the session did something: the push moved the left sole's desired force by > 50 N
    _, f_left = column(live, "/contacts/left_foot/force/desired")
    assert np.ptp(f_left[:, 2]) > 50.0, np.ptp(f_left[:, 2])
