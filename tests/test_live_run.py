"""``seiko run``: every node as a child process, URLs printed, a crashed node restarted, clean stop,
the live state served to Rerun's bundled web viewer (``--rerun-serve``).

Also runs ``examples/bus_client.py`` against it (read the state, send a command, print the reply).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from conftest import RERUN_ONCE

from seiko_teleop.server import SEIKO_CLI
from seiko_teleop.server.nodes.harness import Deadline, LocalStack, api_health, free_port

pytestmark = [pytest.mark.timeout(300), pytest.mark.live, RERUN_ONCE]
ROOT = Path(__file__).resolve().parents[1]


health = api_health     # server/nodes/harness.py


def wait_health(port: int, predicate, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = health(port)
        if last and predicate(last):
            return last
        time.sleep(0.5)
    raise TimeoutError(f"health never matched: {last}")


@pytest.mark.slow
def test_seiko_run_starts_restarts_and_stops_everything(tmp_path):
    bus_port, api_port, web_port, grpc_port, viewer_port = (free_port() for _ in range(5))
    prefix = f"run{os.getpid()}"
    log = open(tmp_path / "run.log", "w+")               # noqa: SIM115 - read back below
    proc = subprocess.Popen([*SEIKO_CLI, "run", "--bus-port", str(bus_port), "--api-port",
                             str(api_port), "--web-port", str(web_port), "--prefix", prefix,
                             "--recordings-dir", str(tmp_path / "rec"), "--rerun-serve", "--rerun-grpc-port",
                             str(grpc_port), "--rerun-web-port", str(viewer_port), "--realtime", "off"], stdout=log,
                            stderr=subprocess.STDOUT, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    try:
        h = wait_health(api_port, lambda h: h["ok"] and {"robot", "control", "api", "recorder"} <= set(h["nodes"]))
        assert h["robot_link"] == "ok" and "bus" in h["nodes"]
        out = (tmp_path / "run.log").read_text()
        assert f"api     http://127.0.0.1:{api_port}/api" in out and f"bus     tcp/127.0.0.1:{bus_port}" in out
        assert re.search(r"web     (http://127\.0\.0\.1:\d+|not installed)", out)
        assert "realtime off for the hub, robot and control (--realtime off)" in out
        viewer = f"http://127.0.0.1:{viewer_port}/?url=rerun%2Bhttp://127.0.0.1:{grpc_port}/proxy"
        assert f"rerun   {viewer}" in out
        LocalStack.wait_port(viewer_port, 30)                       # the recorder is alive before it serves
        with urllib.request.urlopen(viewer, timeout=10) as page:     # the recorder serves the bundled viewer
            assert page.status == 200 and b"Rerun" in page.read()
        pids = dict(re.findall(r"(\w+) \(pid (\d+)\)", out))

        for _ in range(3):        # a stall of the shared machine can refuse the command (robot_link): retry
            client = subprocess.run([sys.executable, str(ROOT / "examples" / "bus_client.py"), "--connect",
                                     f"tcp/127.0.0.1:{bus_port}", "--prefix", prefix], capture_output=True,
                                    text=True, timeout=60)
            if client.returncode == 0:
                break
        assert client.returncode == 0, client.stdout + client.stderr
        assert "robot talos: 32 joints" in client.stdout and "reply   {'ok': True" in client.stdout
        assert re.search(r"sole normal forces \[\d+\.\d, \d+\.\d\] N", client.stdout)

        os.kill(int(pids["robot"]), signal.SIGKILL)       # a crash of one node: the others go on
        time.sleep(0.3)
        h = health(api_port)
        assert h is not None and h["control"] is True and h["robot_link"] == "lost"
        wait_health(api_port, lambda h: h["ok"] and "robot" in h["nodes"], timeout=90)
        assert "robot exited with code -9; restarting" in (tmp_path / "run.log").read_text()
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(30)
        log.close()
    assert code == 0
    out = (tmp_path / "run.log").read_text()
    assert "seiko run: stopped" in out
    for pid in (int(p) for p in pids.values()):
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_the_default_realtime_policy_follows_the_core_count():
    """``seiko run``'s default, ``auto``: ordinary priority on 2 cores or fewer (SCHED_FIFO, and nice
    −10 once it counted across sessions, starved a browser on the same machine: docs/benchmarks.md,
    Live service), SCHED_FIFO above; an explicit policy stays."""
    from seiko_teleop.server.live import choose_realtime
    assert [choose_realtime("auto", n)[0] for n in (1, 2, 3, 8)] == ["off", "off", "fifo", "fifo"]
    assert "2 CPU cores" in choose_realtime("auto", 2)[1]
    assert all(choose_realtime(p, 2) == (p, f"--realtime {p}") for p in ("fifo", "pinned", "nice", "off"))


NICE_PROBE = ("import sys; from server.live import realtime_process; print(realtime_process('nice'), flush=True); "
              "sys.stdin.read()")


def _autogroup(pid: int) -> str:
    return Path(f"/proc/{pid}/autogroup").read_text().strip()


@pytest.mark.skipif(not Path("/proc/sys/kernel/sched_autogroup_enabled").exists()
                    or Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() != "1"
                    or os.geteuid() != 0, reason="needs a kernel grouping the CPU by session (autogroup) and root")
def test_nice_counts_across_sessions_for_a_session_leader_only():
    """Under autogroup a process's nice counts only inside its session's group. ``--realtime nice``
    in a process that leads its own session (as ``seiko run`` starts the robot and control nodes)
    also sets that session's nice, so −10 holds against the rest of the machine; in a process
    inside someone else's session (a shell's) it leaves that session's nice alone and says so."""
    for leader in (True, False):
        child = subprocess.Popen([sys.executable, "-c", NICE_PROBE], cwd=ROOT, stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True, start_new_session=leader)
        try:
            line = child.stdout.readline().strip()
            assert os.getpriority(os.PRIO_PROCESS, child.pid) == -10, line
            if leader:
                assert line == "nice -10 and autogroup nice -10" and _autogroup(child.pid).endswith("nice -10")
            else:
                assert "not a session leader" in line, line
                assert _autogroup(child.pid) == _autogroup(os.getpid())      # the test's own group, untouched
        finally:
            child.stdin.close()
            child.wait(10)


def test_the_fifo_path_gives_the_hub_sched_fifo_10_when_permitted(tmp_path):
    """The one test that runs a real-time process (every other test passes ``--realtime off``): a hub
    alone (it idles, so it loads nobody), started with ``--realtime fifo``. Its log says what it got,
    and the kernel agrees: SCHED_FIFO priority 10 when permitted (root here), else nice −10."""
    with LocalStack(tmp_path, realtime="fifo") as stack:
        pid = stack.procs["bus"].pid
        deadline = Deadline(20.0)
        while "hub listening" not in stack.log("bus"):
            assert not deadline.expired(), f"no start line from the hub ({deadline}): {stack.log('bus')!r}"
            deadline.sleep(0.05)
        line = next(x for x in stack.log("bus").splitlines() if "hub listening" in x)
        if "SCHED_FIFO 10" in line:
            assert os.sched_getscheduler(pid) == os.SCHED_FIFO and os.sched_getparam(pid).sched_priority == 10
        else:
            assert os.geteuid() != 0, line               # root may always take SCHED_FIFO
            assert "nice -10" in line and os.getpriority(os.PRIO_PROCESS, pid) == -10, line


def test_a_local_stack_runs_its_hub_at_ordinary_priority_unless_asked(tmp_path):
    """``LocalStack``'s default is ``--realtime off``: the tests' stacks (test_access,
    test_api_contract, test_bus_junk, test_recording_crash) ran SCHED_FIFO hubs, robots and control
    nodes, and on a slow 2-core machine a FIFO control node that cannot hold 500 Hz took a whole
    core and starved the recorder beside it (kill -9 then lost more than one flush period)."""
    with LocalStack(tmp_path) as stack:
        pid = stack.procs["bus"].pid
        deadline = Deadline(20.0)
        while "hub listening" not in stack.log("bus"):
            assert not deadline.expired(), f"no start line from the hub ({deadline}): {stack.log('bus')!r}"
            deadline.sleep(0.05)
        assert os.sched_getscheduler(pid) == os.SCHED_OTHER
        assert os.getpriority(os.PRIO_PROCESS, pid) >= os.getpriority(os.PRIO_PROCESS, 0)


def test_the_leftover_process_guard_sees_a_running_child_and_not_a_reaped_one():
    """``conftest.live_children`` (the module guard's view): a running child is listed with its
    command line; once killed and reaped it is gone."""
    from conftest import live_children

    child = subprocess.Popen(["sleep", "60"])
    try:
        # the kernel's children list is read unfrozen, so a pass may miss the child; and its command line
        # reads empty until the exec has set it up (seen once, in a fresh clone's run: '' == 'sleep 60')
        deadline = time.monotonic() + 5.0
        while not (seen := live_children().get(child.pid)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert seen == "sleep 60"
    finally:
        child.kill()
        child.wait()
    assert child.pid not in live_children()
