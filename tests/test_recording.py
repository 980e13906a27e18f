"""Rerun recordings read back with rerun-sdk 0.41 (server/recording.py), to a file and served live."""

import socket
import subprocess
import time
import urllib.request

import numpy as np
import pytest
from conftest import RERUN_ONCE, rerun_cli

from seiko_teleop.server import rrd_files
from seiko_teleop.server.nodes.harness import free_port
from seiko_teleop.server.nodes.state import desired_state
from seiko_teleop.server.recording import Recorder, RecordingReader, Serve, contact_force_path, default_blueprint
from seiko_teleop.server.runner import ScenarioRunner

EFFECTORS = ("left_foot", "right_foot", "left_hand", "right_hand")
DURATION = 8.0          # covers the hand contact (6 s) and the start of the push (7 s)


def expected_entities():
    out = {"/robot/base/position", "/timing/retargeting_ms", "/scenario", "/events", "/world/env/0"}
    for n in EFFECTORS:
        out |= {f"/contacts/{n}/force/desired", f"/contacts/{n}/enabled", f"/effectors/{n}/position/target",
                f"/effectors/{n}/position/desired", f"/world/effectors/{n}/target", f"/world/contacts/{n}/force"}
    return out | {f"/contacts/{n}/torque/desired" for n in ("left_foot", "right_foot")}


@pytest.fixture(scope="module")
def recorded(robot, tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "hand_push.rrd"
    runner = ScenarioRunner("hand_push", robot=robot, record_path=path)
    final = {}
    metrics = runner.run(duration=DURATION)
    for n in EFFECTORS:
        final[n] = (runner.retargeter.desired_wrench(n).copy(), runner.retargeter.target_pose(n).translation.copy(),
                    runner.retargeter.effector_pose(n).translation.copy())
    with RecordingReader(path) as rec:
        data = {"df": rec.dataframe(), "entities": rec.entities(), "columns": rec.columns(),
                "text": rec.dataframe(["/scenario", "/events"])}
    return runner, metrics, final, data


def column(df, entity, field="Scalars:scalars"):
    """(times s, values (k, w)) of one series, rows where it has a sample."""
    name = f"{entity}:{field}"
    rows = df[["sim_time", name]].dropna()
    return rows["sim_time"].dt.total_seconds().to_numpy(), np.array([np.asarray(v, float) for v in rows[name]])


def texts(df, entity, field):
    """(times s, first string of each row) of a text column."""
    name = f"{entity}:{field}"
    rows = df[["sim_time", name]].dropna()
    return rows["sim_time"].dt.total_seconds().to_numpy(), [str(v[0]) for v in rows[name]]


def test_recording_holds_every_listed_entity(recorded):
    _, _, _, data = recorded
    missing = expected_entities() - data["entities"]
    assert not missing
    geometry = [c for c in data["columns"] if c.startswith("/world/robot/") and c.endswith(":Asset3D:blob")]
    moving = [c for c in data["columns"] if c.startswith("/world/robot/") and c.endswith(":Transform3D:translation")]
    assert len(geometry) >= 40 and len(moving) >= 45                  # Talos: 47 meshes, 52 visual geometries


def test_last_desired_force_sample_equals_the_runner(recorded):
    _, _, final, data = recorded
    for n in EFFECTORS:
        t, f = column(data["df"], f"/contacts/{n}/force/desired")
        assert t[-1] == pytest.approx(DURATION) and f.shape[1] == 3
        assert np.abs(f[-1] - final[n][0][:3]).max() < 1e-6, n
    t, tau = column(data["df"], "/contacts/left_foot/torque/desired")
    assert np.abs(tau[-1] - final["left_foot"][0][3:6]).max() < 1e-6


def test_series_have_one_sample_per_tick_on_sim_time(recorded):
    _, metrics, _, data = recorded
    t, f = column(data["df"], "/contacts/left_foot/force/desired")
    assert len(t) == metrics["ticks"] + 1 == 4001                     # initial state + one per tick
    assert np.allclose(np.diff(t), 0.002, atol=1e-9) and t[0] == 0.0
    assert f[0, 2] > 400 and f[:, 2].min() > 400                     # the foot carries about half the weight (N)
    tt, ms = column(data["df"], "/timing/retargeting_ms")
    assert len(tt) == metrics["ticks"] and np.median(ms) == pytest.approx(metrics["timing_ms"]["retargeting"]["median"])


def test_enabled_flag_and_positions(recorded):
    _, _, final, data = recorded
    t, en = column(data["df"], "/contacts/left_hand/enabled")
    assert en[0, 0] == 0.0 and en[-1, 0] == 1.0
    assert t[np.argmax(en[:, 0] > 0.5)] == pytest.approx(6.002)       # enabled on the tick after the event
    _, lf = column(data["df"], "/contacts/left_foot/enabled")
    assert set(lf[:, 0]) == {1.0}
    _, target = column(data["df"], "/effectors/left_hand/position/target")
    _, desired = column(data["df"], "/effectors/left_hand/position/desired")
    assert np.abs(target[-1] - final["left_hand"][1]).max() < 1e-9
    assert np.abs(desired[-1] - final["left_hand"][2]).max() < 1e-9
    assert desired[-1][0] == pytest.approx(0.57, abs=0.01)
    _, base = column(data["df"], "/robot/base/position")
    assert base.shape[1] == 3 and 0.9 < base[0][2] < 1.2


def test_scenario_text_and_event_log(recorded):
    runner, _, _, data = recorded
    _, doc = texts(data["text"], "/scenario", "TextDocument:text")
    assert doc[0] == runner.scenario.to_yaml() and "normal_force: 75.0" in doc[0]
    times, text = texts(data["text"], "/events", "TextLog:text")
    assert text[0].startswith("events[0]: move effector=left_hand") and times[0] == pytest.approx(1.0)
    assert "left_hand: disabled → enabling" in text and "left_hand: enabling → enabled" in text


def test_measured_series_is_a_one_liner_beside_desired(robot, tmp_path):
    path = tmp_path / "measured.rrd"
    with Recorder(path, robot, meshes=False) as rec:
        for k in range(10):
            rec.scalars(contact_force_path("left_foot", "measured"), 0.002 * k, [0.0, 0.0, 400.0 + k])
    with RecordingReader(path) as reader:
        t, f = column(reader.dataframe("/contacts/**"), "/contacts/left_foot/force/measured")
    assert np.allclose(t, 0.002 * np.arange(10)) and np.allclose(f[:, 2], 400.0 + np.arange(10))


def test_chunked_writes_keep_every_sample(robot, tmp_path):
    path = tmp_path / "chunks.rrd"
    with Recorder(path, robot, meshes=False, chunk=7) as rec:
        for k in range(50):
            rec.scalars("timing/retargeting_ms", 0.002 * k, float(k))
    with RecordingReader(path) as reader:
        _, v = column(reader.dataframe("/timing/**"), "/timing/retargeting_ms")
    assert np.array_equal(v[:, 0], np.arange(50.0))


def test_a_recording_written_without_footer_is_readable_and_repair_finishes_it(robot, tmp_path):
    """The recorder node's files are written without Rerun's footer (its per-chunk index stays in
    memory until the end, growing with the recording): every flushed sample is readable as written,
    and ``rrd_files.repair`` (at the stop) adds the footer, keeping every sample and the static data."""
    path = tmp_path / "live.rrd"
    rec = Recorder(path, robot, meshes=False, footer=False, recording_name="live")
    for k in range(300):
        rec.scalars("timing/retargeting_ms", 0.02 * k, float(k))
        if k % 50 == 49:
            rec.flush()
    rec.close()
    assert not rrd_files.finished(path)
    with RecordingReader(path) as reader:
        _, v = column(reader.dataframe("/timing/**"), "/timing/retargeting_ms")
    assert np.array_equal(v[:, 0], np.arange(300.0))
    assert rrd_files.repair(path) and rrd_files.finished(path)
    done = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    with RecordingReader(path) as reader:
        _, v = column(reader.dataframe("/timing/**"), "/timing/retargeting_ms")
        entities = reader.entities()
    assert np.array_equal(v[:, 0], np.arange(300.0))
    assert {f"/world/effectors/{n}/target" for n in EFFECTORS} <= entities       # static, logged at the start


def test_default_blueprint_builds():
    bp = default_blueprint(list(EFFECTORS))
    assert type(bp).__name__ == "Blueprint"


def refused(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


@pytest.mark.live          # a gRPC server and a `rerun download` process
@RERUN_ONCE
def test_a_served_recorder_streams_the_file_entities_to_a_grpc_client_and_serves_the_viewer(robot, tmp_path):
    """A Recorder writing a file and serving at once (``seiko recorder --rerun-serve``): a real gRPC
    client (``rerun download`` of the wheel) receives what the file holds, the runner's entity paths
    and the last sample; the bundled web viewer's page is served on its port. Nothing is mocked."""
    grpc_port, web_port = free_port(), free_port()
    path = tmp_path / "served.rrd"
    runner = ScenarioRunner("hand_push", robot=robot, controller="kinematic")
    rec = Recorder(path, robot, meshes=False, world=runner.scenario.world, recording_name="live",
                   serve=Serve(grpc_port, web_port))
    assert rec.grpc_url == f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    assert rec.viewer_url == f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp://127.0.0.1:{grpc_port}/proxy"
    runner.run(duration=0.1, on_tick=lambda r: rec.log_state(r.time, desired_state(r.pipeline.control), 0.5))
    rec.flush()
    final = runner.retargeter.desired_wrench("left_foot")[:3].copy()
    with urllib.request.urlopen(rec.viewer_url, timeout=10) as page:
        assert page.status == 200 and b"Rerun" in page.read()
    with pytest.raises(OSError, match=f"127.0.0.1:{grpc_port}"):      # the port is taken: said, not logged
        Recorder(None, robot, meshes=False, serve=Serve(grpc_port, None))
    out = tmp_path / "download"
    client = subprocess.Popen([rerun_cli(), "download", "-o", str(out), rec.grpc_url],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        got, size, stable = out / "output.rrd", -1, time.monotonic()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (size > 0 and time.monotonic() - stable > 1.0):
            now = got.stat().st_size if got.exists() else 0
            if now != size:
                size, stable = now, time.monotonic()
            time.sleep(0.05)
    finally:
        client.terminate()
        client.wait(10)
    rec.close()
    deadline = time.monotonic() + 10                                 # closing the Recorder stops the server
    while not refused(grpc_port) and time.monotonic() < deadline:    # (Rerun's server thread, shortly after)
        time.sleep(0.05)
    assert refused(grpc_port)
    with RecordingReader(path) as f, RecordingReader(got) as g:
        assert g.entities() == f.entities() and expected_entities() - {"/scenario", "/events"} <= g.entities()
        t, force = column(g.dataframe(), "/contacts/left_foot/force/desired")
        t_file, force_file = column(f.dataframe(), "/contacts/left_foot/force/desired")
    assert len(t) == 50 and t[0] == pytest.approx(0.002) and t[-1] == pytest.approx(0.1)   # one sample per tick
    assert np.array_equal(t, t_file) and np.array_equal(force, force_file) and np.abs(force[-1] - final).max() < 1e-6


def test_a_recorder_needs_a_sink(robot):
    with pytest.raises(ValueError, match="path"):
        Recorder(None, robot, meshes=False)
