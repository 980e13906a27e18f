"""The live service's processes: ``seiko run`` (all of them on one machine) and one entry per node.

``seiko run`` opens the bus hub itself (a Zenoh peer listening on ``tcp/127.0.0.1:<bus-port>``)
and starts every node as a child process, a client of that hub: ``robot`` (the simulator at
500 Hz), ``control`` (``ControlPipeline`` at 500 Hz on the sensor stream), ``recorder``, ``api``
(HTTP, FastAPI) and ``web`` (when the ``web`` package provides ``web.app.main``). A child that dies
is reported and restarted after 1 s (``--no-restart`` to keep it down); the others keep running.
Ctrl-C or SIGTERM stops every child (SIGTERM, then SIGKILL after 5 s).
"""

from __future__ import annotations

import gc
import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from seiko_teleop.server import SEIKO_CLI
from seiko_teleop.server.access import loopback

WEB_HOOK = "seiko_teleop.web.app"   # the browser UI: ``main(argv) -> int``
RESTART_DELAY_S, MAX_RESTARTS = 1.0, 20
RECORDER_STOP_S = 5.0     # s given to the recorder to finish its recording before the other nodes stop


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (the nodes' shutdown path)."""
    stop = threading.Event()

    def handler(signum, frame):
        stop.set()
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def say(node: str, text: str) -> None:
    print(f"seiko {node}: {text}", file=sys.stderr, flush=True)


RT_PRIORITY, NICE = 10, -10


def realtime_process(policy: str = "fifo") -> str:
    """Make a 500 Hz node's process (and the Zenoh threads it starts later) preempt ordinary jobs.

    ``fifo``: ``SCHED_FIFO`` priority 10 (the node sleeps between periods, so it cannot starve the
    machine; Linux's RT throttling keeps 5 % for others anyway), falling back to ``nice`` −10, then
    to nothing when not permitted; ``pinned``: the same on the last CPU core only (the process's
    affinity; its children get every core back, :func:`child_setup`); ``nice``; ``off``. Also a
    0.5 ms GIL switch interval so a waking loop thread waits less for the GIL. Returns what was
    obtained.
    """
    sys.setswitchinterval(0.0005)
    pinned = ""
    if policy == "pinned":          # SCHED_FIFO on the last core only: the other cores stay for the rest
        cores = sorted(os.sched_getaffinity(0))
        if len(cores) > 1:
            os.sched_setaffinity(0, {cores[-1]})
            pinned = f" on core {cores[-1]}"
        policy = "fifo"
    if policy == "fifo":
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
            return f"SCHED_FIFO {RT_PRIORITY}{pinned}"
        except (OSError, AttributeError):
            policy = "nice"
    if policy == "nice":
        try:
            os.setpriority(os.PRIO_PROCESS, 0, NICE)
            return f"nice {NICE}" + _autogroup_nice(NICE)
        except OSError:
            pass
    return "normal priority"


AUTOGROUP = Path("/proc/sys/kernel/sched_autogroup_enabled")


def _autogroup_nice(nice: int) -> str:
    """Where Linux groups the CPU by session (``sched_autogroup_enabled``, the default of many
    kernels, this machine's among them), a process's nice counts only against the processes of its
    own session: every session's group gets an equal share first. A node that ``seiko run`` started
    leads a session of its own, so its session's nice (``/proc/self/autogroup``) is its own nice
    against the rest of the machine: set it too. Returns what was done, for the policy line."""
    try:
        enabled = AUTOGROUP.read_text().strip() == "1"
    except OSError:
        return ""
    if not enabled:
        return ""
    if os.getsid(0) != os.getpid():         # a shell's session: its nice is not ours to change
        return " (autogroup: not a session leader, the nice counts only inside this session)"
    try:
        Path("/proc/self/autogroup").write_text(f"{nice}\n")
    except OSError:
        return " (autogroup: the session's nice could not be set, the nice counts only inside it)"
    return f" and autogroup nice {nice}"


#: ``seiko run --realtime auto`` (the default) on a machine of at most this many cores: ``off``
SMALL_MACHINE_CORES = 2
AUTO_REASONS = {
    "off": ("{cores} CPU cores: ordinary priority; a loop given priority (SCHED_FIFO, or a nice -10 that counts "
            "across sessions) kept a browser on a 2-core machine from loading the page for minutes "
            "(docs/benchmarks.md, Live service)"),
    "fifo": "{cores} CPU cores: SCHED_FIFO 10 leaves the others a core at least",
}


def choose_realtime(requested: str, cores: int | None = None) -> tuple[str, str]:
    """The policy ``seiko run`` gives the hub, robot and control nodes, and why.

    ``auto``: ``off`` on machines of ``SMALL_MACHINE_CORES`` cores or fewer — there SCHED_FIFO loop
    processes left a browser on the same machine without a CPU for minutes, and so did nice −10
    once it counted across sessions (autogroup, :func:`_autogroup_nice`; the earlier "nice" default
    had counted only inside each node's own session, so it was ordinary priority in effect) — else
    ``fifo`` (the earlier default, kept where it was not measured). ``fifo``, ``nice``, ``off``: as asked.
    """
    if requested != "auto":
        return requested, f"--realtime {requested}"
    cores = cores or len(os.sched_getaffinity(0))
    policy = "off" if cores <= SMALL_MACHINE_CORES else "fifo"
    return policy, "auto: " + AUTO_REASONS[policy].format(cores=cores)


def _scenario(name, robot=None):
    if name is None:
        return None
    from seiko_teleop.server.scenario import load_scenario
    return load_scenario(name, robot=robot)


def robot_name(args) -> str:
    """The robot of a node or of ``seiko run``: ``--robot``, else the ``--scenario``'s, else the default."""
    from seiko_teleop.controller.robots import DEFAULT_ROBOT
    if getattr(args, "robot", None):
        return args.robot
    scenario = _scenario(getattr(args, "scenario", None))
    return scenario.robot if scenario is not None else DEFAULT_ROBOT


# --- one node per process ------------------------------------------------------------------------
def cmd_bus(args) -> int:
    from seiko_teleop.server.bus import Bus
    priority = realtime_process(args.realtime)     # the hub routes the 500 Hz streams
    stop = stop_on_signals()
    endpoint = f"tcp/{args.host}:{args.port}"
    bus = Bus("bus", args.prefix, listen=[endpoint])
    say("bus", f"hub listening on {endpoint} (prefix {args.prefix}, {priority})")
    stop.wait()
    bus.close()
    return 0


def _loop_node(name: str, args):
    """The start of the 500 Hz nodes (robot, control): real-time scheduling, the stop event, the
    robot, the scenario (None without ``--scenario``) and the bus."""
    from seiko_teleop.controller import load_robot
    from seiko_teleop.server.bus import bus_from_args
    priority = realtime_process(args.realtime)
    stop = stop_on_signals()
    robot_config = robot_name(args)
    robot, scenario = load_robot(robot_config), _scenario(args.scenario, robot=robot_config)
    return priority, stop, robot, scenario, bus_from_args(name, args)


def cmd_robot(args) -> int:
    from seiko_teleop.server.nodes.robot import RobotNode
    priority, stop, robot, scenario, bus = _loop_node("robot", args)
    node = RobotNode(bus, robot, scenario, command_wait=args.command_wait * 1e-3)
    node.expert = not args.no_expert
    bus.announce()
    say("robot", f"simulating {robot.name} at {1 / robot.dt:.0f} Hz (epoch {node.epoch}, "
                 f"scenario {scenario.name if scenario else None}, {priority})")
    try:
        status = node.run(stop)
    finally:
        node.close()
        gc.unfreeze()                               # let the start-up objects be freed at exit
    say("robot", f"stopped: {status['ticks']} ticks, {status['deadline_misses']} deadline misses, "
                 f"{status['late_commands']} late commands")
    return 0


def cmd_control(args) -> int:
    from seiko_teleop.server.nodes.control import ControlNode
    priority, stop, robot, scenario, bus = _loop_node("control", args)
    node = ControlNode(bus, robot, mode=args.controller, scenario=scenario)
    node.expert = not args.no_expert
    bus.announce()
    say("control", f"{args.controller} controller waiting for {bus.keys.robot_sensors} ({priority})")
    try:
        node.run(stop)                              # closes the bus
    finally:
        bus.close()
        gc.unfreeze()
    say("control", f"stopped after {node.timing.n} ticks ({node.timing.misses} over 2 ms)")
    return 0


def cmd_recorder(args) -> int:
    from seiko_teleop.controller import load_robot
    from seiko_teleop.server.bus import bus_from_args
    from seiko_teleop.server.cli import UsageError
    from seiko_teleop.server.nodes.recorder import RecorderNode, warm_up
    from seiko_teleop.server.recording import Serve
    stop = stop_on_signals()
    robot = load_robot(robot_name(args))
    warm = warm_up(robot, not args.no_meshes)
    bus = bus_from_args("recorder", args)
    serve = Serve(args.rerun_grpc_port, args.rerun_web_port) if args.rerun_serve else None
    try:
        node = RecorderNode(bus, robot, args.recordings_dir, meshes=not args.no_meshes, serve=serve)
    except (OSError, RuntimeError) as exc:           # a Rerun port taken
        bus.close()
        raise UsageError(f"--rerun-serve: {exc}") from None
    if node.live is not None:
        rec = node.live.recorder
        say("recorder", f"Rerun web viewer {rec.viewer_url} (gRPC {rec.grpc_url})")
    node.recover()                                   # recordings a killed recorder left unfinished
    if args.record is not None:                      # after a restart: <stem>-<k>.rrd, never over the old file
        node.active = node.open_file(args.record)
    bus.announce()
    say("recorder", f"recordings in {args.recordings_dir}/ (warm-up {warm:.1f} s)"
        + (f", recording to {node.active.path}" if node.active else ""))
    try:
        node.run(stop)
    finally:
        bus.close()
    return 0


def api_token(args) -> str | None:
    """The token of ``--api-token-file`` or ``SEIKO_API_TOKEN`` (server/access.py); ``--api-token``
    on the command line is refused."""
    from seiko_teleop.server.access import ARGV_REFUSAL, TokenError, read_token
    from seiko_teleop.server.cli import UsageError
    if getattr(args, "api_token", None) is not None:
        raise UsageError(ARGV_REFUSAL)
    try:
        return read_token(getattr(args, "api_token_file", None))
    except TokenError as exc:
        raise UsageError(str(exc)) from None


def cmd_api(args) -> int:
    from seiko_teleop.server.cli import UsageError
    token = api_token(args)
    if not loopback(args.host) and not token:
        raise UsageError(f"--host {args.host} is not a loopback address: the API would be open to the network; "
                         f"give --api-token-file FILE or set SEIKO_API_TOKEN")
    import uvicorn

    from seiko_teleop.server.access import ExactHeaderProtocol
    from seiko_teleop.server.api import Bridge, create_app
    from seiko_teleop.server.bus import bus_from_args
    from seiko_teleop.server.scenario import RobotInfo
    bus = bus_from_args("api", args)
    app = create_app(Bridge(bus), robot=RobotInfo.from_config(robot_name(args)), token=token,
                     recordings_dir=args.recordings_dir)
    bus.announce()
    say("api", f"http://{args.host}:{args.port}/api (OpenAPI: http://{args.host}:{args.port}/docs)"
               + (", every request needs the token" if token else ""))
    try:
        uvicorn.run(app, host=args.host, port=args.port, log_level="warning", http=ExactHeaderProtocol)
    finally:
        bus.close()
    return 0


def web_available() -> bool:
    try:
        return importlib.util.find_spec(WEB_HOOK) is not None
    except ModuleNotFoundError:
        return False


def web_argv(args) -> list[str]:
    """The arguments ``web.app.main`` receives (see docs/protocol.md, *Nodes*)."""
    out = ["--host", args.host, "--port", str(args.port), "--prefix", args.prefix]
    if getattr(args, "api_token_file", None) is not None:
        out += ["--api-token-file", str(args.api_token_file)]
    if args.zenoh_config is not None:
        return out + ["--zenoh-config", str(args.zenoh_config)]
    for ep in args.connect or []:
        out += ["--connect", ep]
    return out


def cmd_web(args) -> int:
    from seiko_teleop.server.cli import EXIT_USAGE
    if getattr(args, "api_token", None) is not None:
        from seiko_teleop.server.access import ARGV_REFUSAL
        from seiko_teleop.server.cli import UsageError
        raise UsageError(ARGV_REFUSAL)
    if not web_available():
        say("web", f"the browser UI is not installed ({WEB_HOOK} is not importable)")
        return EXIT_USAGE
    module = importlib.import_module(WEB_HOOK)
    return int(module.main(web_argv(args)) or 0)


# --- seiko run -----------------------------------------------------------------------------------
def child_setup() -> None:
    """In the child, before exec: ordinary scheduling (the hub in this process may be real-time; the
    robot and control nodes raise their own), and SIGTERM when the supervisor dies (Linux
    ``prctl(PR_SET_PDEATHSIG)``)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, 0, 0)
        os.sched_setaffinity(0, range(os.cpu_count() or 1))     # a pinned hub's core is not theirs
    except (OSError, AttributeError):
        pass
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


class Child:
    def __init__(self, name: str, argv: list[str]):
        self.name, self.argv = name, argv
        self.proc: subprocess.Popen | None = None
        self.restarts = 0
        self.down_since: float | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen([*SEIKO_CLI, *self.argv], start_new_session=True,
                                     preexec_fn=child_setup)   # noqa: PLW1509 - only prctl, async-signal-safe
        self.down_since = None


def children(args, endpoint: str, token_file=None) -> list[Child]:
    web_bus = ["--prefix", args.prefix, "--connect", endpoint]     # the UI takes the robot from the bus
    bus = [*web_bus, "--robot", robot_name(args)]
    scn = ["--scenario", args.scenario] if args.scenario else []
    rt = ["--realtime", args.realtime] + (["--no-expert"] if getattr(args, "no_expert", False) else [])
    out = [Child("robot", ["robot", *bus, *scn, *rt]),
           Child("control", ["control", *bus, *scn, "--controller", args.controller, *rt]),
           Child("recorder", ["recorder", *bus, "--recordings-dir", str(args.recordings_dir)]
                 + (["--record", str(args.record)] if args.record else [])
                 + (["--rerun-serve", "--rerun-grpc-port", str(args.rerun_grpc_port), "--rerun-web-port",
                     str(args.rerun_web_port)] if args.rerun_serve else [])),
           Child("api", ["api", *bus, "--host", args.host, "--port", str(args.api_port),
                         "--recordings-dir", str(args.recordings_dir)]
                 + (["--api-token-file", str(token_file)] if token_file else []))]
    if web_available():                  # with a token, behind its login (web/gate.py)
        out.append(Child("web", ["web", *web_bus, "--host", args.host, "--port", str(args.web_port)]
                         + (["--api-token-file", str(token_file)] if token_file else [])))
    return out


def cmd_run(args) -> int:
    from seiko_teleop.server.access import TOKEN_ENV, remove_token_file, write_token_file
    from seiko_teleop.server.cli import UsageError
    token = api_token(args)
    if not loopback(args.host) and not token:
        raise UsageError(f"--host {args.host} is not a loopback address: give --api-token-file FILE or set "
                         f"{TOKEN_ENV}")
    if args.scenario:
        _scenario(args.scenario, robot=args.robot)  # refuse a bad scenario before starting anything
    os.environ.pop(TOKEN_ENV, None)                 # no child sees it in its environment...
    token_file = write_token_file(token) if token else None   # ...the api and web read it from a 0600 file
    try:
        return _supervise(args, token_file)
    finally:
        remove_token_file(token_file)


def _supervise(args, token_file) -> int:
    from seiko_teleop.server.bus import Bus
    stop = stop_on_signals()
    endpoint = f"tcp/127.0.0.1:{args.bus_port}"
    args.realtime, reason = choose_realtime(args.realtime)
    priority = realtime_process(args.realtime) if args.zenoh_config is None else None
    hub = Bus("bus", args.prefix, listen=[endpoint]) if args.zenoh_config is None else None
    if args.zenoh_config is not None:
        endpoint = None
    kids = children(args, endpoint or "", token_file)
    if endpoint is None:                            # every child uses the configuration file instead
        for c in kids:
            i = c.argv.index("--connect")
            c.argv[i:i + 2] = ["--zenoh-config", str(args.zenoh_config)]
    for c in kids:
        c.start()
    host = args.host
    print(f"SEIKO Teleop live service ({args.controller} controller"
          + (f", scenario {args.scenario}" if args.scenario else "") + ")", flush=True)
    print(f"  bus     {endpoint or args.zenoh_config} (prefix {args.prefix}"
          + (f", hub {priority}" if priority else "") + ")", flush=True)
    print(f"  realtime {args.realtime} for the hub, robot and control ({reason})", flush=True)
    print(f"  api     http://{host}:{args.api_port}/api   (OpenAPI: http://{host}:{args.api_port}/docs)", flush=True)
    if web_available():
        print(f"  web     http://{host}:{args.web_port}" + ("   (behind a login: the token)" if token_file else ""),
              flush=True)
    else:
        print(f"  web     not installed ({WEB_HOOK} not importable)", flush=True)
    if args.rerun_serve:
        from seiko_teleop.server.protocol import rerun_urls
        print(f"  rerun   {rerun_urls(args.rerun_grpc_port, args.rerun_web_port)[1]}", flush=True)
    print(f"  nodes   {', '.join(f'{c.name} (pid {c.proc.pid})' for c in kids)}; Ctrl-C stops all", flush=True)
    try:
        while not stop.wait(0.2):
            for c in kids:
                code = c.proc.poll()
                if code is None:
                    continue
                if c.down_since is None:
                    c.down_since = time.monotonic()
                    say("run", f"{c.name} exited with code {code}"
                        + ("" if args.no_restart or c.restarts >= MAX_RESTARTS else "; restarting"))
                if not args.no_restart and c.restarts < MAX_RESTARTS \
                        and time.monotonic() - c.down_since >= RESTART_DELAY_S:
                    c.restarts += 1
                    c.start()
    finally:
        # the recorder first: its last recording asks the control node for the session scenario
        # (<name>.yaml) as it stops, so the control node must still be there to answer
        first = [c for c in kids if c.name == "recorder" and c.proc.poll() is None]
        for c in first:
            c.proc.send_signal(signal.SIGTERM)
        for c in first:
            try:
                c.proc.wait(RECORDER_STOP_S)
            except subprocess.TimeoutExpired:
                pass                                 # stopped with the others below
        for c in kids:
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for c in kids:
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()
        if hub is not None:
            hub.close()
    say("run", "stopped")
    return 0


