"""A recorder killed mid-recording (``kill -9``) loses at most its last flush period (1 s).

Real processes on loopback: a hub, the robot (MuJoCo at 500 Hz), the control node and the recorder
node writing an ``.rrd`` of the live 50 Hz state. Issue 15, item 5: before, the file stayed at its
start size (the samples were buffered 2048 at a time, ~41 s), ``RecordingReader`` found 0 rows,
``rerun rrd verify`` reported a missing footer and the restarted recorder refused the same name
("exists").
"""

from __future__ import annotations

import signal
import subprocess
import time
from contextlib import contextmanager

import pytest
from conftest import rerun_cli, settled

from seiko_teleop.server import rrd_files
from seiko_teleop.server.nodes.harness import LocalStack
from seiko_teleop.server.recording import RecordingReader

pytestmark = pytest.mark.timeout(300)
RATE_HZ = 50.0                     # the state rate the recorder logs at
FLUSH_S = 1.0                      # s, the longest a sample waits in memory (server/rrd_files.py)
ENTITY = "/contacts/left_foot/force/desired"


def start_recording(bus, name: str) -> None:
    r = bus.request(bus.keys.recorder_request, {"action": "start", "name": name}, timeout=20)
    assert r and r["ok"], r


@contextmanager
def recording_stack(tmp_path, name: str):
    """A hub, robot, control node and recorder (writing to ``tmp_path/recordings``, no meshes), the
    robot standing and recording ``name``: yields ``(stack, bus client, recorder process, recordings dir)``."""
    recordings = tmp_path / "recordings"
    with LocalStack(tmp_path / "logs") as st:
        st.start("robot")
        st.start("control")
        proc = st.start("recorder", "--recordings-dir", str(recordings), "--no-meshes")
        with st.client() as bus:
            st.wait_state(bus, settled, timeout=90)
            st.wait_alive(bus, "recorder", timeout=90)
            start_recording(bus, name)
            yield st, bus, proc, recordings


def rows(path) -> int:
    with RecordingReader(path) as rec:
        try:
            df = rec.dataframe([ENTITY])
        except ValueError as exc:                                # no sample flushed: no sim_time timeline yet
            if "'sim_time' does not exist" not in str(exc):
                raise
            return 0
        return len(df.dropna(subset=[f"{ENTITY}:Scalars:scalars"]))


def verify(path) -> subprocess.CompletedProcess:
    return subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)


def test_a_killed_recorder_keeps_what_it_flushed_and_the_next_one_finishes_it(tmp_path):
    with recording_stack(tmp_path, "crash") as (st, bus, _, recordings):
        path = recordings / "crash.rrd"
        time.sleep(8.0)
        status = bus.request(bus.keys.recorder_request, {"action": "status"}, timeout=5)
        samples = status["result"]["samples"]
        st.stop("recorder", sig=signal.SIGKILL)
        assert samples >= 200, status                        # ≈ 8 s × 50 Hz on a quiet machine

        kept = rows(path)                                    # readable as the killed node left it
        lost_max = FLUSH_S * RATE_HZ + 10                    # one flush period, plus the status round trip
        print(f"samples logged {samples}, rows readable after kill -9: {kept}")
        assert samples - lost_max <= kept <= samples + 5
        assert "footer" in (lambda v: v.stdout + v.stderr)(verify(path)).lower()   # unfinished

        st.start("recorder", "--recordings-dir", str(recordings), "--no-meshes", name="recorder2")
        st.wait_alive(bus, "recorder", timeout=90)
        deadline = time.monotonic() + 60
        while (v := verify(path)).returncode != 0 and time.monotonic() < deadline:
            time.sleep(0.5)
        assert v.returncode == 0, v.stdout + v.stderr
        assert rows(path) == kept                            # the repair kept every chunk

        r = bus.request(bus.keys.recorder_request, {"action": "start", "name": "crash"}, timeout=20)
        assert r and r["ok"], r                              # a taken name: the next free one
        assert r["result"]["name"] == "crash-1" and r["result"]["path"].endswith("crash-1.rrd"), r
        time.sleep(2.0)
        assert not rrd_files.finished(recordings / "crash-1.rrd")   # open: written without Rerun's footer
        r = bus.request(bus.keys.recorder_request, {"action": "stop"}, timeout=20)
        assert r and r["ok"], r
        assert r["result"]["footer"] == "pending", r         # added after the reply
        new = recordings / "crash-1.rrd"
        deadline = time.monotonic() + 60
        while str(new) in bus.request(bus.keys.recorder_request, {"action": "status"}, timeout=5)["result"] \
                .get("finishing", [str(new)]) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert rrd_files.finished(new)
        assert rows(path) == kept                            # the old file untouched
        assert rows(new) >= 50
        assert verify(new).returncode == 0


def test_a_recorder_catching_up_on_a_backlog_still_flushes_every_period(tmp_path):
    """A recorder behind its inbox (here stopped 4 s with SIGSTOP, as a starved one on a loaded
    machine) logs the backlog faster than 50 Hz; killed while it catches up, it loses at most one
    flush period of the samples it logged. Before, it flushed only once its inbox was empty: the
    catch-up samples stayed in memory (the fresh clone's failure here: 82 of 400 lost, quiet machine)."""
    with recording_stack(tmp_path, "behind") as (st, bus, proc, recordings):
        time.sleep(2.0)
        before = bus.request(bus.keys.recorder_request, {"action": "status"}, timeout=5)["result"]["samples"]
        proc.send_signal(signal.SIGSTOP)
        time.sleep(4.0)                                      # ≈ 200 state messages queue up
        proc.send_signal(signal.SIGCONT)
        deadline, samples = time.monotonic() + 60, before
        while samples < before + 2.5 * FLUSH_S * RATE_HZ and time.monotonic() < deadline:
            time.sleep(0.1)
            samples = bus.request(bus.keys.recorder_request, {"action": "status"}, timeout=5)["result"]["samples"]
        st.stop("recorder", sig=signal.SIGKILL)
        assert samples >= before + 2.5 * FLUSH_S * RATE_HZ, (before, samples)   # killed while catching up
        kept = rows(recordings / "behind.rrd")
        print(f"samples logged {samples} ({before} before the stop), rows readable after kill -9: {kept}")
        assert samples - (FLUSH_S * RATE_HZ + 10) <= kept <= samples + 5
