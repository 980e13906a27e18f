"""Shared fixtures: one robot model per test session (loading Talos costs ~0.1 s) and one live stack.

``shared_stack`` (module scope) is a :class:`server.nodes.harness.LocalStack` of real processes —
hub, robot, control, recorder (``--no-meshes --rerun-serve``) and API — started once per session
and handed to every module that only reads and commands it (``tests/test_api.py``,
``tests/test_live.py``). Each module gets it reset: a new robot epoch at the default posture, the
``seiko`` controller, no recording, standing and settled. A module that kills or restarts nodes
asks for ``own_stack``: the shared processes handed over when no later test needs them (so two
stacks never run side by side on the 2 shared cores), else a new stack; either way nobody uses it
after that module.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from seiko_teleop.controller import load_robot
from seiko_teleop.server.nodes.harness import LocalStack, free_port

FEET = ("left_foot", "right_foot")
#: the one rerun a test of real processes, sockets or the browser gets (pytest-rerunfailures; on the
#: ``live`` modules only, never on a simulation's outcome): a second failure is a real one
RERUN_ONCE = pytest.mark.flaky(reruns=1, reruns_delay=2)
#: s, the hang guard of a test's subprocess: `make test` runs the CPU-bound phase at idle priority beside
#: the live one (scripts/run_tests.sh), where a process may wait minutes for a CPU while the browser
#: test keeps both cores busy; a hang is still caught (and the test's own pytest timeout)
SUBPROCESS_HANG_S = 900
WEIGHT_ABOVE_SENSORS = 854.09       # N: 9.81 × (90.272 − 2 × 1.605), the robot minus the feet (sim/README.md)


@pytest.fixture(scope="session")
def robot():
    return load_robot()


def rerun_cli() -> str:
    """The ``rerun`` binary of the rerun-sdk wheel (not its Python wrapper, which a kill would orphan it
    from): ``rerun download -o DIR URL`` is a real gRPC client of a Rerun server."""
    import rerun_cli as cli

    return str(Path(cli.__file__).parent / "rerun")


def feet_force(state: dict) -> float:
    """N, sum of the measured normal forces of the soles."""
    return sum(state["contacts"][n]["force_measured"][2] for n in FEET)


def standing(state: dict) -> bool:
    return (state["robot_link"] == "ok" and all(state["contacts"][n]["enabled"] for n in FEET)
            and state["contacts"]["left_foot"]["force_measured"] is not None
            and abs(feet_force(state) - WEIGHT_ABOVE_SENSORS) < 0.02 * WEIGHT_ABOVE_SENSORS)


def settled(state: dict) -> bool:
    """Standing, 1.5 s after the robot's (re)start (the first 0.1 s are the drop onto the soles)."""
    return state["time"] is not None and state["time"] > 1.5 and standing(state)


def start_stack(tmp_path_factory, name: str) -> LocalStack:
    """Hub, robot, control, recorder (serving Rerun on free ports) and API, standing and all alive."""
    st = LocalStack(tmp_path_factory.mktemp(name), realtime="off")      # no SCHED_FIFO node in the tests
    try:
        st.api_port, st.rerun_grpc_port, st.rerun_web_port = free_port(), free_port(), free_port()
        st.recordings = tmp_path_factory.mktemp(f"{name}_recordings")
        st.start("robot")
        st.start("control")
        st.start("recorder", "--recordings-dir", str(st.recordings), "--no-meshes", "--rerun-serve",
                 "--rerun-grpc-port", str(st.rerun_grpc_port), "--rerun-web-port", str(st.rerun_web_port))
        st.start("api", "--port", str(st.api_port), "--recordings-dir", str(st.recordings))
        LocalStack.wait_port(st.api_port, 60)
        LocalStack.wait_port(st.rerun_web_port, 60)          # the recorder serves once its node is built
        with st.client() as bus:
            st.wait_state(bus, settled, timeout=60)
            st.wait_alive(bus, "robot", "control", "recorder", "api")
    except BaseException:
        st.close()
        raise
    return st


def refresh(st: LocalStack) -> None:
    """Undo what earlier tests did: stop any recording, reset the robot and the control node (a new
    epoch at the default posture), the ``seiko`` controller; returns once standing and settled."""
    with st.client() as bus:
        bus.request(bus.keys.recorder_request, {"action": "stop"}, timeout=10.0)
        epoch = st.wait_state(bus)["epoch"]
        reply = bus.request(bus.keys.control_command, {"type": "reset"}, timeout=15.0)
        assert reply and reply["ok"], reply
        st.wait_state(bus, lambda s: s["epoch"] != epoch and settled(s), timeout=60)
        reply = bus.request(bus.keys.control_command, {"type": "controller", "mode": "seiko"}, timeout=5.0)
        assert reply and reply["ok"], reply


class StackPool:
    """At most one shared stack, started on first use, reset for each new module that uses it."""

    def __init__(self, tmp_path_factory):
        self.factory, self.stack, self.user = tmp_path_factory, None, None

    def get(self, module) -> LocalStack:
        if self.stack is None:
            self.stack = start_stack(self.factory, "shared")
        elif self.user is not module:
            refresh(self.stack)
        self.user = module
        return self.stack

    def take(self, module) -> LocalStack | None:
        """The running shared stack (reset unless this module used it last); the pool forgets it."""
        st, self.stack = self.stack, None
        if st is not None and self.user is not module:
            refresh(st)
        return st

    def close(self) -> None:
        if self.stack is not None:
            self.stack.close()
            self.stack = None

    def pids(self) -> set[int]:
        """The processes of the shared stack while it is kept for a later module."""
        return {p.pid for p in self.stack.procs.values()} if self.stack is not None else set()


def _needed_later(request, fixture: str, after) -> bool:
    """Whether a test after ``after`` (an item) in this session's order uses ``fixture``."""
    items = request.session.items
    return any(fixture in it.fixturenames for it in items[items.index(after) + 1:])


def _module_items(request) -> list:
    return [it for it in request.session.items if it.getparent(pytest.Module) is request.node]


@pytest.fixture(scope="session")
def stack_pool(tmp_path_factory):
    pool = StackPool(tmp_path_factory)
    yield pool
    pool.close()


# multiprocessing's helpers live as long as the interpreter that started them (Dask, numba): not a test's
INTERPRETER_HELPERS = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")


def live_children() -> dict[int, str]:
    """pid → command line of this process's children that are not zombies (Linux /proc)."""
    out = {}
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        try:
            pids = [int(p) for p in (task / "children").read_text().split()]
        except OSError:
            continue
        for pid in pids:
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except (OSError, IndexError):
                continue
            if state != "Z" and not any(h in cmd for h in INTERPRETER_HELPERS):
                out[pid] = cmd.strip()
    return out


@pytest.fixture(scope="module", autouse=True)
def no_process_outlives_its_module(stack_pool):
    """After each module (its own fixtures closed first): no child process of the test run is left,
    except the shared stack kept for a later module. A leftover is killed and the module errors."""
    before = set(live_children())
    yield
    left = {pid: cmd for pid, cmd in live_children().items() if pid not in before and pid not in stack_pool.pids()}
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not left, f"processes left running after the module: {left}"


@pytest.fixture(scope="module")
def shared_stack(request, stack_pool) -> LocalStack:
    """The session's stack, reset for this module; closed after the last module that uses it."""
    yield stack_pool.get(request.node)
    items = _module_items(request)
    if items and not _needed_later(request, "shared_stack", items[-1]):
        stack_pool.close()


@pytest.fixture(scope="module")
def own_stack(request, stack_pool, tmp_path_factory) -> LocalStack:
    """A stack this module may kill nodes of: the shared one if no later test needs it, else new."""
    users = [it for it in _module_items(request) if "own_stack" in it.fixturenames]
    st = None if _needed_later(request, "shared_stack", users[0]) else stack_pool.take(request.node)
    st = st or start_stack(tmp_path_factory, "own")
    yield st
    st.close()


# --- how `make test` runs the suite (Makefile, scripts/run_tests.sh) --------------------------------
# Two phases at once. ``-m live`` in the foreground: the tests of real processes, sockets, the
# browser, a Dask cluster or threads against wall-clock deadlines, one at a time, at ordinary
# priority. Beside it, at idle priority (a session of its own at autogroup nice 19: it gets only the
# CPU the live phase leaves), ``-m "not live"``: the CPU-bound tests (lockstep simulations, QPs,
# files: no clock in their assertions) on 2 xdist workers, ``--dist loadgroup``: each module that
# shares runs through module-scoped fixtures or ``tests/paper_runs.py`` is one group (one worker,
# each run once), the tests of SPREAD modules go one by one; the longest groups are sent first
# (HEAVY_FIRST, from the measured durations in docs/benchmarks.md "Test suite"), modules not listed
# anywhere next (they may be long), the LIGHT ones last. A module is ``live`` when marked so or when
# its source uses one of LIVE_SIGNS. Plain ``pytest`` runs everything in one process.
LIVE_SIGNS = ("import zenoh", "server.nodes.harness", "shared_stack", "own_stack", "playwright", "import socket",
              "dask", "LocalCluster")
SPREAD = {"test_shipped_scenarios.py", "test_cli.py", "test_scenario.py", "test_protocol.py", "test_robot.py",
          "test_sim_model.py", "test_contacts.py", "test_commands.py", "test_dense_qp.py", "test_equilibrium.py",
          "test_torque_limits.py", "test_runner.py", "test_closed_loop_faults.py", "test_mode_switch.py"}
# longest first (groups of 45-100 s, then the sweep's tests of 3-48 s each), so no long group starts
# last while the other worker idles (module sums of 2026-12-23's fresh clone, docs/benchmarks.md)
HEAVY_FIRST = ("test_paper_hand_support.py", "test_paper_wall_push.py", "test_g1.py", "test_paper_step_up.py",
               "test_paper_contact_switch.py", "test_paper_inconsistent_reference.py", "test_shipped_scenarios.py",
               "test_paper_far_reach.py", "test_switching.py", "test_paper_torso_pushes.py", "test_retargeting.py",
               "test_runner.py", "test_cli.py", "test_sim_physics.py", "test_flexible_model.py")
LIGHT = ("test_closed_loop_faults.py", "test_mode_switch.py", "test_equilibrium.py", "test_commands.py",
         "test_contacts.py", "test_dense_qp.py", "test_retargeting_fallback.py", "test_robot.py", "test_sim_model.py",
         "test_scenario.py", "test_protocol.py", "test_torque_limits.py")


def _is_live(path: Path, cache: dict) -> bool:
    if path not in cache:
        text = path.read_text(encoding="utf-8", errors="replace")
        cache[path] = any(sign in text for sign in LIVE_SIGNS)
    return cache[path]


def _rank(name: str) -> int:
    if name in HEAVY_FIRST:
        return HEAVY_FIRST.index(name)
    return len(HEAVY_FIRST) + (1 + LIGHT.index(name) if name in LIGHT else 0)


def pytest_collection_modifyitems(config, items):
    """``live`` on the modules that show LIVE_SIGNS; the modules of the live stack (``shared_stack``,
    ``own_stack``) back to back, so the stack never idles beside another module's tests; under
    xdist (in each worker, which collects for the controller) the groups above and the heavy-first
    order (stable within a module)."""
    cache: dict = {}
    for it in items:
        if it.get_closest_marker("live") is None and _is_live(it.path, cache):
            it.add_marker(pytest.mark.live)
    on_stack = {it.path for it in items if {"shared_stack", "own_stack"} & set(it.fixturenames)}
    if on_stack:
        first = next(i for i, it in enumerate(items) if it.path in on_stack)
        block = [it for it in items if it.path in on_stack]
        # the modules that kill nodes (``own_stack``) after every other user of the shared stack, so
        # that ``own_stack`` takes the shared one instead of starting a second stack beside it (two
        # stacks on 2 cores starved each other: test_live's robot-loss check saw 546 of 1500 commands)
        killers = {it.path for it in block if "own_stack" in it.fixturenames}
        block.sort(key=lambda it: it.path in killers)
        rest = [it for it in items if it.path not in on_stack]
        items[:] = rest[:first] + block + rest[first:]
    if not hasattr(config, "workerinput"):           # only in an xdist worker (where -n reads as None)
        return
    for it in items:
        module = it.path.name
        if module not in SPREAD and it.get_closest_marker("xdist_group") is None:
            it.add_marker(pytest.mark.xdist_group(module.removesuffix(".py")))
    items.sort(key=lambda it: _rank(it.path.name))


# --- every failed attempt on record ---------------------------------------------------------------
#: each failed attempt of a test (a failure, an error, or a failure pytest-rerunfailures then reran),
#: its phase, duration and traceback appended here: a rerun that passes leaves no other trace of what
#: failed (its report says only RERUN), and CI keeps the folder of a failed run
FAILED_ATTEMPTS = Path(__file__).resolve().parents[1] / "test-artifacts" / "failed_attempts.log"


def pytest_runtest_logreport(report):
    # in an xdist worker (PYTEST_XDIST_WORKER set) not: the controller writes the same report
    if report.outcome not in ("failed", "rerun") or os.environ.get("PYTEST_XDIST_WORKER"):
        return
    FAILED_ATTEMPTS.parent.mkdir(exist_ok=True)
    head = f"=== {report.nodeid} [{report.when}] {report.outcome} after {report.duration:.1f} s"
    with FAILED_ATTEMPTS.open("a", encoding="utf-8") as f:
        f.write(f"{head}\n{report.longreprtext}\n\n")
