"""Run a grid on Dask distributed: one task per run, results appended as they finish.

``run_grid(grid, results)`` starts a :class:`distributed.LocalCluster` of one single-threaded worker
process per core (``OPENBLAS_NUM_THREADS=1``), or, with ``scheduler="tcp://HOST:PORT"``, submits to
a running cluster (``dask scheduler`` + ``dask worker`` on any machines, dask-jobqueue...): the
same code path, a :class:`distributed.Client` either way.

Failures: a task that raises is retried once (``Client.submit(retries=1)``); a task whose worker
dies is rescheduled by the scheduler until ``distributed.scheduler.allowed-failures`` deaths (set to
1 for the LocalCluster: one retry; a running scheduler uses its own setting, e.g.
``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=1``). A run that still fails is written with
``status: "error"`` and the exception, never as a success or a fall. ``attempts`` is the number
of times a worker started the run (worker events ``seiko-grid``).

Resume: runs whose key already has an ``ok`` / ``fell`` line in the results file are not submitted
(``fresh=True`` deletes the file first). Longest runs are submitted with the highest priority.
"""

from __future__ import annotations

import os
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from seiko_teleop.server.grid.generator import Run, effector_start, far_targets, planned_duration, runs
from seiko_teleop.server.grid.results import (
    FINISHED,
    ResultsFile,
    code_version,
    key_fields,
    key_string,
    latest,
    read_results,
)
from seiko_teleop.server.grid.spec import Grid
from seiko_teleop.server.grid.task import grid_payload, run_task

ASSUMED_RTF = 0.7     # simulated s per wall s of one worker, for the estimate before any run of this file finished
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class GridSummary:
    """What a :func:`run_grid` call did."""

    total: int                      # runs in the grid
    skipped: int                    # already in the results file (resume)
    submitted: int
    ok: int = 0
    fell: int = 0
    errors: int = 0
    retried: int = 0                # runs that needed more than one attempt
    workers: int = 0
    wall_time_s: float = 0.0
    estimate_s: float = 0.0
    error_list: list[dict] = field(default_factory=list)


def plan(grid: Grid, results: str | Path, fresh: bool = False) -> tuple[list[Run], int, dict[Run, float]]:
    """``(runs to do, runs skipped, planned simulated seconds per run)`` of ``grid`` against ``results``."""
    version = code_version()
    done = set()
    if not fresh:
        fields = key_fields(grid)
        done = {k for k, r in latest(read_results(results), fields).items() if r["status"] in FINISHED}
    all_runs = runs(grid)
    todo = [r for r in all_runs if key_string(r.key(grid, version)) not in done]
    robot = grid.load_robot()
    start = effector_start(robot, grid.sequence.effector)
    targets = far_targets(grid)
    cost = {r: planned_duration(grid, r, start, targets) for r in todo}
    return todo, len(all_runs) - len(todo), cost


def measured_rtf(records: list[dict]) -> dict[str, float]:
    """Median real-time factor per mode over the finished records of a results file."""
    by_mode: dict[str, list[float]] = {}
    for r in records:
        if r.get("status") in FINISHED and r.get("realtime_factor", 0) > 0:
            by_mode.setdefault(r["mode"], []).append(r["realtime_factor"])
    return {m: float(np.median(v)) for m, v in by_mode.items()}


def estimate_seconds(todo: list[Run], cost: dict[Run, float], rtf: dict[str, float], workers: int) -> float:
    """Wall seconds for ``todo`` on ``workers`` (no falls: an upper bound), longest-first packing."""
    loads = np.zeros(max(1, workers))
    for r in sorted(todo, key=lambda r: -cost[r]):
        loads[np.argmin(loads)] += cost[r] / rtf.get(r.mode, ASSUMED_RTF)
    return float(loads.max()) if todo else 0.0


def _client(scheduler: str | None, workers: int | None):
    """``(client, cluster or None)``: a LocalCluster of single-threaded worker processes, or a
    client of the running scheduler at ``scheduler``."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    os.environ.update(WORKER_ENV)
    n = workers or os.cpu_count() or 1
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               env=dict(WORKER_ENV), silence_logs=40)
    return Client(cluster), cluster


def _progress(total: int, quiet: bool):
    if quiet or total == 0:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="run", dynamic_ncols=True, file=sys.stderr,
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} runs [{elapsed}{postfix}]")


def _attempts(client, key: str) -> int:
    try:
        return sum(1 for _, msg in client.get_events("seiko-grid") if msg.get("key") == key)
    except Exception:      # noqa: BLE001 - events are a report, not a result
        return 0


def run_grid(grid: Grid, results: str | Path, *, scheduler: str | None = None, workers: int | None = None,
             fresh: bool = False, quiet: bool = False, log=print) -> GridSummary:
    """Run every run of ``grid`` not yet in ``results``; returns a :class:`GridSummary`."""
    from distributed import as_completed

    todo, skipped, cost = plan(grid, results, fresh)
    out = ResultsFile(results, fresh=fresh)
    summary = GridSummary(total=len(todo) + skipped, skipped=skipped, submitted=len(todo))
    if not todo:
        log(f"grid {grid.name}: {summary.total} runs, all in {results}: 0 new tasks")
        return summary
    version = code_version()
    client, cluster = _client(scheduler, workers)
    try:
        summary.workers = len(client.scheduler_info(n_workers=-1)["workers"])
        rtf = measured_rtf(read_results(results)) if not fresh else {}
        summary.estimate_s = estimate_seconds(todo, cost, rtf, summary.workers)
        log(f"grid {grid.name}: {summary.total} runs, {skipped} already in {results}, {len(todo)} to run "
            f"({sum(cost.values()):.0f} s simulated at most) on {summary.workers} worker(s) "
            f"({client.scheduler.address}); estimated {summary.estimate_s / 3600:.2f} h at RTF "
            f"{', '.join(f'{m} {rtf.get(m, ASSUMED_RTF):.2f}' for m in sorted({r.mode for r in todo}))} per worker")
        payload = grid_payload(grid)
        futures, runs_of = [], {}
        token = uuid.uuid4().hex[:8]           # this invocation: its tasks' keys and events are its own
        for r in sorted(todo, key=lambda r: -cost[r]):
            key = f"seiko-grid-{grid.name}-{r.mode}-{r.row:g}-{r.column:g}-{r.trial}-{grid.seed}-{version}-{token}"
            f = client.submit(run_task, payload, r.__dict__, version, key, key=key, pure=False, retries=1,
                              priority=int(cost[r] * 10))
            futures.append(f)
            runs_of[f.key] = r
        bar = _progress(len(todo), quiet)
        t0, sim_done, sim_left = time.perf_counter(), 0.0, sum(cost.values())
        for f in as_completed(futures):
            r = runs_of[f.key]
            record = r.key(grid, version)
            record["attempts"] = _attempts(client, f.key)
            if f.status == "finished":
                record.update(f.result())
                summary.ok += record["status"] == "ok"
                summary.fell += record["status"] == "fell"
                sim_done += record["sim_time_s"]
            else:
                exc = f.exception()
                record.update(status="error", error=f"{type(exc).__name__}: {exc}")
                summary.errors += 1
                summary.error_list.append(record)
            summary.retried += record["attempts"] > 1
            record["engine"] = {"workers": summary.workers, "scheduler": "local" if scheduler is None else scheduler}
            out.append(record)
            sim_left -= cost[r]
            f.release()
            if bar is not None:
                elapsed = time.perf_counter() - t0
                rate = sim_done / elapsed if sim_done > 0 else 0.0
                left = f", left≈{sim_left / rate / 60:.1f} min" if rate > 0 else ""
                bar.set_postfix_str(f"fell {summary.fell}, errors {summary.errors}{left}", refresh=False)
                bar.update(1)
        if bar is not None:
            bar.close()
        summary.wall_time_s = time.perf_counter() - t0
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    log(f"grid {grid.name}: {summary.submitted} runs in {summary.wall_time_s:.1f} s: {summary.ok} ok, "
        f"{summary.fell} fell, {summary.errors} error(s), {summary.retried} retried; results: {results}")
    for e in summary.error_list[:10]:
        log(f"  error: {e['mode']} {grid.rows.name}={e[grid.rows.name]:g} {grid.columns.name}="
            f"{e[grid.columns.name]:g} trial {e['trial']}: {e['error']}")
    return summary
