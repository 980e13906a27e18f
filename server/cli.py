"""The ``seiko`` command line.

    seiko scenario run FILE_OR_NAME [--robot NAME|PATH] [--controller kinematic] [--record OUT.rrd]
                                    [--metrics OUT.json] [--duration S] [--no-meshes]
    seiko scenario list
    seiko scenario validate FILE_OR_NAME
    seiko run [--robot NAME|PATH] [--scenario NAME|FILE] [--controller seiko|admittance|open_loop] [--host 127.0.0.1]
              [--record OUT.rrd] [--zenoh-config FILE] [--api-port 8000] [--web-port 8080] [--rerun-serve]
    seiko bus | robot | control | recorder | api | web     (one node of the live service, see server/live.py)
    seiko grid GRID [--robot NAME|PATH] [--results OUT.jsonl] [--scheduler tcp://HOST:PORT] [--workers N]
                    [--fresh] [--quiet]
    seiko grid report RESULTS [--grid GRID] [--out DIR] [--docs PAGE.md]

Exit codes: 0 success, 2 a bad scenario, argument or unavailable controller (one line per error,
no traceback), 1 an unexpected failure. New command groups register in :data:`COMMANDS`.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # tiny matrices: BLAS threads cost ~40 % of a tick

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2
NO_EXPERT_HELP = "refuse the expert commands override_force and disturbance (live use on a robot)"
ROBOT_HELP = ("robot: a shipped name (controller/robots/) or a config file (default: the scenario's robot, "
              "else controller.robots.DEFAULT_ROBOT)")


class UsageError(Exception):
    """A user error: printed as ``seiko: <message>`` and exit code 2."""


# --- seiko scenario ... --------------------------------------------------------------------------
def _add_scenario(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenario", help="run, list and validate scenario files")
    verbs = p.add_subparsers(dest="verb", required=True, metavar="{run,list,validate}")
    run = verbs.add_parser("run", help="run a scenario (a shipped name or a YAML file)")
    run.add_argument("scenario", metavar="FILE_OR_NAME")
    run.add_argument("--controller", choices=("kinematic", "open_loop", "admittance", "seiko"),
                     help="override the scenario's controller, its controller events included (a scenario "
                          "that switches mid-run keeps its start and switches to this mode)")
    run.add_argument("--robot", metavar="NAME|PATH",
                     help=ROBOT_HELP)
    run.add_argument("--plant", metavar="PRESET",
                     help="simulated-robot preset of the robot config (ideal, realistic): sets the scenario's "
                          "model_error.preset, its other model_error keys still apply (docs/scenarios.md)")
    run.add_argument("--record", metavar="OUT.rrd", type=Path, help="write a Rerun recording")
    run.add_argument("--metrics", metavar="OUT.json", type=Path, help="write the metrics as JSON")
    run.add_argument("--duration", metavar="S", type=float, help="simulated seconds (default: the scenario's)")
    run.add_argument("--window", metavar="S", type=float, default=2.0,
                     help="force-tracking metrics over the last S seconds (default 2)")
    run.add_argument("--no-meshes", action="store_true", help="leave the robot meshes out of the recording")
    run.set_defaults(func=cmd_scenario_run)
    lst = verbs.add_parser("list", help="list the shipped scenarios")
    lst.set_defaults(func=cmd_scenario_list)
    val = verbs.add_parser("validate", help="check a scenario file; exit 2 naming each bad field")
    val.add_argument("scenario", metavar="FILE_OR_NAME")
    val.set_defaults(func=cmd_scenario_validate)


def cmd_scenario_run(args) -> int:
    from seiko_teleop.server.pipeline import ControllerNotAvailable
    from seiko_teleop.server.runner import ScenarioRunner
    from seiko_teleop.server.scenario import load_scenario

    if args.duration is not None and not (args.duration > 0 and args.duration < float("inf")):
        raise UsageError(f"--duration: must be a finite number > 0 s, got {args.duration}")
    scenario = load_scenario(args.scenario, robot=args.robot)
    if args.controller is not None:   # replaces the file's mode and its controller events' modes
        scenario = scenario.with_controller(args.controller)
    if args.plant is not None:        # the preset; the file's other model_error keys stay
        from seiko_teleop.controller import load_robot
        from seiko_teleop.sim import ModelError
        from seiko_teleop.sim.plant import plant_presets
        presets, _ = plant_presets(load_robot(scenario.robot))
        if args.plant not in presets:
            raise UsageError(f"--plant: unknown preset {args.plant!r}; known: {', '.join(presets)}")
        keys = scenario.model_error.model_dump(exclude_unset=True) if scenario.model_error else {}
        error = ModelError.model_validate({**keys, "preset": args.plant})
        scenario = scenario.model_copy(update={"model_error": error})
    try:
        runner = ScenarioRunner(scenario, record_path=args.record,
                                meshes=not args.no_meshes)
    except ControllerNotAvailable as exc:
        raise UsageError(str(exc)) from None
    if not (args.window > 0 and args.window < float("inf")):
        raise UsageError(f"--window: must be a finite number > 0 s, got {args.window}")
    runner.window = args.window
    metrics = runner.run(duration=args.duration)
    if args.metrics is not None:
        args.metrics.parent.mkdir(parents=True, exist_ok=True)
        args.metrics.write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    print(summary(metrics))
    refused = {r["event"] for r in metrics["rejected_commands"]}
    switches = [f"{e.action.mode} at {e.at:.3f} s" for i, e in scenario.timeline()
                if e.kind == "controller" and e.at <= metrics["sim_time_s"] + 1e-9 and i not in refused]
    if switches:   # metrics["controller"] is the mode the run started in
        print(f"controller switches: {', '.join(switches)}")
    if args.record is not None:
        print(f"recording: {args.record}")
    if args.metrics is not None:
        print(f"metrics:   {args.metrics}")
    return EXIT_OK


def summary(m: dict) -> str:
    """A short human summary of a run's metrics."""
    t = m["timing_ms"]["retargeting"]
    lines = [f"scenario {m['scenario']} ({m['controller']}): sim {m['sim_time_s']:.3f} s, wall "
             f"{m['wall_time_s']:.2f} s, RTF {m['realtime_factor']:.2f}",
             f"retargeting: median {t['median']:.3f} ms, p99 {t['p99']:.3f} ms, max {t['max']:.2f} ms",
             f"solver failures: {m['solver_failures']}, rejected commands: {len(m['rejected_commands'])}, "
             f"fell: {m['fell']}"]
    if m.get("fall_time_s") is not None:
        lines[-1] += f" at {m['fall_time_s']:.3f} s"
    if "controller" in m["timing_ms"] and m["controller"] != "kinematic":
        c, k = m["timing_ms"]["controller"], m["timing_ms"]["tick"]
        lines.append(f"controller: median {c['median']:.3f} ms, p99 {c['p99']:.3f} ms; "
                     f"tick median {k['median']:.3f} ms, p99 {k['p99']:.3f} ms")
    for name, c in m["contacts"].items():
        f = ", ".join(f"{x:8.2f}" for x in c["final_desired_force"])
        line = f"  {name:<11} {c['phase']:<9} force [{f}] N"
        if "final_measured_force" in c:
            fm = ", ".join(f"{x:8.2f}" for x in c["final_measured_force"])
            line += f", measured [{fm}] N, normal RMS error {c['normal_force_error_rms']:.2f} N"
        lines.append(line)
    for r in m["rejected_commands"]:
        lines.append(f"  rejected at {r['time']:.3f} s, events[{r['event']}]: {r['message']}")
    lines += [f"  note: {n}" for n in m["notes"]]
    return "\n".join(lines)


def cmd_scenario_list(args) -> int:
    from seiko_teleop.server.scenario import list_scenarios

    items = list_scenarios()
    width = max((len(s.name) for s in items), default=0)
    for s in items:
        print(f"{s.name:<{width}}  {s.description}")
    return EXIT_OK


def cmd_scenario_validate(args) -> int:
    from seiko_teleop.server.scenario import load_scenario

    scn = load_scenario(args.scenario)
    print(f"{scn.source}: ok ({scn.name}, {scn.duration} s, {len(scn.events)} events, controller {scn.controller})")
    return EXIT_OK


# --- the live service: seiko run, bus, robot, control, recorder, api, web -------------------------
LIVE_MODES = ("seiko", "admittance", "open_loop")


def _live(name: str):
    def run(args) -> int:
        from seiko_teleop.server import live
        from seiko_teleop.server.bus import BusUnavailable
        try:
            return getattr(live, f"cmd_{name}")(args)
        except BusUnavailable as exc:
            raise UsageError(str(exc)) from None
    return run


def add_rerun_arguments(p: argparse.ArgumentParser, grpc_port: int, web_port: int) -> None:
    p.add_argument("--rerun-serve", action="store_true",
                   help="also stream the live state to Rerun's web viewer (bundled in rerun-sdk; on 127.0.0.1)")
    p.add_argument("--rerun-grpc-port", type=int, default=grpc_port,
                   help="port of the Rerun gRPC server, for `rerun rerun+http://127.0.0.1:PORT/proxy` "
                        "(default: %(default)s)")
    p.add_argument("--rerun-web-port", type=int, default=web_port, help="Rerun web viewer port (default: %(default)s)")


def add_token_arguments(p: argparse.ArgumentParser) -> None:
    """``--api-token-file``; ``--api-token`` is kept only to refuse it (server/access.py)."""
    p.add_argument("--api-token-file", metavar="FILE", type=Path,
                   help="file whose first line is the token every HTTP request needs (else env SEIKO_API_TOKEN); "
                        "required off loopback")
    p.add_argument("--api-token", help=argparse.SUPPRESS)


def _add_live(sub: argparse._SubParsersAction) -> None:
    from seiko_teleop.server.bus import add_bus_arguments
    from seiko_teleop.server.protocol import DEFAULT_PORT, DEFAULT_PREFIX, RERUN_GRPC_PORT, RERUN_WEB_PORT

    rec_dir = Path("out/recordings")
    run = sub.add_parser("run", help="the live service on this machine: robot, control, recorder, API, web UI")
    run.add_argument("--scenario", metavar="NAME|FILE", help="world, initial contacts and events of a scenario")
    run.add_argument("--controller", choices=LIVE_MODES, default="seiko", help="controller mode (default: %(default)s)")
    run.add_argument("--robot", metavar="NAME|PATH",
                     help=ROBOT_HELP)
    run.add_argument("--host", default="127.0.0.1", help="address of the API and web UI (default: %(default)s)")
    run.add_argument("--record", metavar="OUT.rrd", type=Path, help="record the live state from the start")
    run.add_argument("--zenoh-config", metavar="FILE", type=Path, help="Zenoh JSON5 config for every node (no hub)")
    run.add_argument("--api-port", type=int, default=8000, help="HTTP API port (default: %(default)s)")
    run.add_argument("--web-port", type=int, default=8080, help="web UI port (default: %(default)s)")
    run.add_argument("--bus-port", type=int, default=DEFAULT_PORT,
                     help="loopback port of the bus hub (default: %(default)s)")
    run.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix (default: %(default)s)")
    run.add_argument("--recordings-dir", type=Path, default=rec_dir, help="where recordings go (default: %(default)s)")
    add_token_arguments(run)
    add_rerun_arguments(run, RERUN_GRPC_PORT, RERUN_WEB_PORT)
    run.add_argument("--no-restart", action="store_true", help="do not restart a node that dies")
    run.add_argument("--no-expert", action="store_true", help=NO_EXPERT_HELP)
    run.add_argument("--realtime", choices=("auto", "fifo", "pinned", "nice", "off"), default="auto",
                     help="scheduling of the hub, robot and control: auto (default) is ordinary priority on 2 "
                          "cores or fewer, else SCHED_FIFO 10 (printed at start with its reason)")
    run.set_defaults(func=_live("run"))

    bus = sub.add_parser("bus", help="the bus hub alone: a Zenoh peer listening on loopback")
    bus.add_argument("--host", default="127.0.0.1")
    bus.add_argument("--port", type=int, default=DEFAULT_PORT)
    bus.add_argument("--prefix", default=DEFAULT_PREFIX)
    bus.add_argument("--realtime", choices=("fifo", "pinned", "nice", "off"), default="fifo",
                     help="scheduling of the hub (it routes the 500 Hz streams; default SCHED_FIFO 10)")
    bus.set_defaults(func=_live("bus"))

    def node(name: str, help: str, scenario: bool = True, robot: bool = True):
        p = sub.add_parser(name, help=help)
        add_bus_arguments(p)
        if robot:                          # the web UI takes the robot from the bus (P/robot/info)
            p.add_argument("--robot", metavar="NAME|PATH", help=ROBOT_HELP)
        if scenario:
            p.add_argument("--scenario", metavar="NAME|FILE", help="world, model error, initial contacts and events")
        p.set_defaults(func=_live(name))
        return p

    robot = node("robot", "the simulated robot node (500 Hz, real time)")
    control = node("control", "the control node (ControlPipeline on the robot's sensor stream)")
    control.add_argument("--controller", choices=LIVE_MODES, default="seiko")
    robot.add_argument("--command-wait", type=float, default=0.3, metavar="MS",
                       help="wait up to MS ms into a period for the command answering the previous frame "
                            "(default 0.3)")
    for p in (robot, control):
        p.add_argument("--realtime", choices=("fifo", "pinned", "nice", "off"), default="fifo",
                       help="scheduling of the 500 Hz loop: SCHED_FIFO 10 (default; falls back to nice -10), "
                            "nice -10, or unchanged")
        p.add_argument("--no-expert", action="store_true", help=NO_EXPERT_HELP)
    recorder = node("recorder", "the recorder node (control state → .rrd)", scenario=False)
    recorder.add_argument("--recordings-dir", type=Path, default=rec_dir)
    recorder.add_argument("--record", metavar="OUT.rrd", type=Path, help="start recording to this file at once")
    recorder.add_argument("--no-meshes", action="store_true", help="leave the robot meshes out of recordings")
    add_rerun_arguments(recorder, RERUN_GRPC_PORT, RERUN_WEB_PORT)
    api = node("api", "the HTTP API (FastAPI, OpenAPI at /docs)", scenario=False)
    api.add_argument("--host", default="127.0.0.1", help="bind address (non-loopback needs a token)")
    api.add_argument("--port", type=int, default=8000)
    add_token_arguments(api)
    api.add_argument("--recordings-dir", type=Path, default=rec_dir)
    web = node("web", "the browser UI (the web package), if installed", scenario=False, robot=False)
    web.add_argument("--host", default="127.0.0.1")
    web.add_argument("--port", type=int, default=8080)
    add_token_arguments(web)      # with a token the page needs a login (web/gate.py); off loopback it must


# --- seiko grid ... ------------------------------------------------------------------------------
def _add_grid(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("grid", help="run a batch grid of scenarios on Dask (e.g. Fig. 7), or `grid report RESULTS`",
                       description="seiko grid GRID [options]: run the grid (resumes by default); "
                                   "seiko grid report RESULTS [--grid GRID]: the figure, the table, the docs section")
    p.add_argument("grid", metavar="GRID|report", help="a grid file or shipped grid name (fig7), or `report`")
    p.add_argument("results_arg", metavar="RESULTS", nargs="?", help="(report) the results file")
    p.add_argument("--results", metavar="OUT.jsonl", type=Path,
                   help="results file (default: out/grids/<grid>.jsonl; out/grids/<grid>_<robot>.jsonl with --robot)")
    p.add_argument("--robot", metavar="NAME|PATH", help="run the grid's scenario on this robot (default: the grid's)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="submit to a running Dask scheduler "
                   "(default: a LocalCluster of one single-threaded worker process per core)")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: the number of cores)")
    p.add_argument("--fresh", action="store_true", help="delete the results file first (default: resume)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--rows", metavar="V,V", help="run only these row values (e.g. 2,40): same grid, same targets")
    p.add_argument("--columns", metavar="V,V", help="run only these column values")
    p.add_argument("--modes", metavar="M,M", help="run only these modes")
    p.add_argument("--trials", type=int, help="run only the first N trials of each cell")
    p.add_argument("--estimate", action="store_true", help="print the plan and its estimated time, run nothing")
    p.add_argument("--grid", dest="grid_file", metavar="GRID",
                   help="(report) the grid file of the results (default: the shipped grid of the results' name)")
    p.add_argument("--out", metavar="DIR", type=Path, help="(report) output directory (default: the results')")
    p.add_argument("--docs", metavar="PAGE.md", type=Path, action="append",
                   help="(report) also write the generated section into this docs page (repeatable)")
    p.set_defaults(func=cmd_grid)


def cmd_grid(args) -> int:
    from seiko_teleop.server.grid.spec import load_grid

    if args.grid == "report":
        return _grid_report(args)
    if args.results_arg is not None:
        raise UsageError(f"unexpected argument {args.results_arg!r} (the results file is --results)")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: must be ≥ 1, got {args.workers}")
    grid = load_grid(args.grid)
    stem = grid.name
    if args.robot is not None:
        # the grid's robot_config names its own robot's joints: another robot runs with its own config
        keep = grid.robot_config if args.robot == grid.robot else {}
        grid = grid.model_copy(update={"scenario": {**grid.scenario, "robot": args.robot}, "robot_config": keep})
        stem = f"{grid.name}_{Path(args.robot).stem}"
    results = args.results or Path("out/grids") / f"{stem}.jsonl"

    def values(text: str | None, what: str):
        if text is None:
            return None
        try:
            return [float(v) for v in text.split(",")]
        except ValueError:
            raise UsageError(f"--{what}: comma-separated numbers, got {text!r}") from None
    try:
        grid = grid.subset(values(args.rows, "rows"), values(args.columns, "columns"), args.trials,
                           args.modes.split(",") if args.modes else None)
    except KeyError as exc:
        raise UsageError(f"--modes: {exc.args[0]}") from None
    if args.estimate:
        from seiko_teleop.server.grid.engine import estimate_seconds, measured_rtf, plan
        from seiko_teleop.server.grid.results import read_results
        todo, skipped, cost = plan(grid, results, args.fresh)
        n = args.workers or os.cpu_count() or 1
        est = estimate_seconds(todo, cost, {} if args.fresh else measured_rtf(read_results(results)), n)
        print(f"grid {grid.name}: {len(todo) + skipped} runs, {skipped} in {results}, {len(todo)} to run, "
              f"{sum(cost.values()):.0f} s simulated at most; estimated {est / 3600:.2f} h on {n} worker(s)")
        return EXIT_OK
    from seiko_teleop.server.grid.engine import run_grid
    summary = run_grid(grid, results, scheduler=args.scheduler, workers=args.workers, fresh=args.fresh,
                       quiet=args.quiet)
    return EXIT_OK if summary.errors == 0 else EXIT_FAILURE


def _grid_report(args) -> int:
    from seiko_teleop.server.grid.report import update_docs, write_report
    from seiko_teleop.server.grid.results import read_results
    from seiko_teleop.server.grid.spec import load_grid

    if args.results_arg is None:
        raise UsageError("grid report: give the results file (seiko grid report RESULTS)")
    records = read_results(args.results_arg)
    if not records:
        raise UsageError(f"grid report: no results in {args.results_arg}")
    grid = load_grid(args.grid_file or records[-1]["grid"])   # the shipped grid of that name by default
    png, md, text = write_report(grid, args.results_arg, args.out)
    print(f"figure: {png}\ntable:  {md}")
    for page in args.docs or []:
        update_docs(page, grid, text, png)
        print(f"docs:   {page}")
    return EXIT_OK


# --- entry ---------------------------------------------------------------------------------------
COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_scenario, _add_live, _add_grid]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="seiko", description="SEIKO Teleop: multi-contact humanoid teleoperation")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``seiko`` console script; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:           # argparse: 2 on a usage error, 0 on --help
        return int(exc.code or 0)
    from seiko_teleop.server.scenario import ScenarioError

    try:
        return args.func(args)
    except ScenarioError as exc:
        where = f"{exc.source}: " if exc.source else ""
        for line in str(exc).splitlines():
            print(f"seiko: {where}{line}", file=sys.stderr)
        return EXIT_USAGE
    except UsageError as exc:
        print(f"seiko: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("seiko: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":            # python -m server.cli: run the module's twin so errors match
    from seiko_teleop.server.cli import main as _main

    sys.exit(_main())
