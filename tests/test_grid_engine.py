"""`seiko grid` on a real Dask LocalCluster (2 single-threaded worker processes): a 2 × 2 × 1 grid in
the three modes with short reaching sequences (MuJoCo runs of 2-4 s): results file, resume, report
counts; a worker killed (SIGKILL) in the middle of a run: the run is retried and reported."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from seiko_teleop.server.grid.results import cell_counts, read_results
from seiko_teleop.server.grid.spec import load_grid

SMALL = {
    "name": "small", "seed": 3, "trials": 1,
    "rows": {"name": "speed", "label": "hand speed", "key": "sequence.speed", "unit": "cm/s", "scale": 0.01,
             "values": [10, 20]},
    "columns": {"name": "mass", "label": "extra hand mass", "key": "scenario.model_error.payload.mass",
                "unit": "kg", "values": [0, 12]},
    "modes": [{"name": "open_loop", "label": "open loop", "controller": "open_loop"},
              {"name": "no_torque_limits", "label": "no torque limits", "controller": "seiko", "torque_limits": False},
              {"name": "full", "label": "full", "controller": "seiko"}],
    "sequence": {"effector": "left_hand", "start": 0.3, "hold": 0.2, "settle": 1.6,   # runs of 3.2-4.6 s
                 "targets": {"x": [0.60, 0.65], "y": [0.35, 0.40], "z": [0.90, 0.95]}},
    "scenario": {"controller_gains": {"gain_d": 0.02},
                 "model_error": {"payload": {"effector": "left_hand", "mass": 0.0}}},
}
SEIKO = [str(Path(sys.executable).with_name("seiko"))]


def small_grid(tmp_path: Path, **changes) -> Path:
    data = json.loads(json.dumps(SMALL))
    data.update(changes)
    path = tmp_path / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def seiko(*args, cwd: Path, timeout: float = 1200) -> subprocess.CompletedProcess:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    return subprocess.run([*SEIKO, *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def check_results(records: list[dict], grid) -> None:
    assert len(records) == 4 * len(grid.modes)           # 2 speeds x 2 masses per mode
    assert {(r["mode"], r["speed"], r["mass"]) for r in records} == \
        {(m.name, float(s), float(k)) for m in grid.modes for s in (10, 20) for k in (0, 12)}
    for r in records:
        assert r["status"] in ("ok", "fell") and r["attempts"] == 1, r
        assert r["fell"] == (r["status"] == "fell")
        if r["fell"]:           # stopped at the fall, within two control periods
            assert abs(r["sim_time_s"] - r["fall_time_s"]) <= 0.004 + 1e-9
        else:
            assert r["sim_time_s"] == pytest.approx(r["duration_s"], abs=0.002)
            assert r["min_base_height_m"] > 0.9                              # m, standing (1.05 m nominal)
        assert r["realtime_factor"] > 0 and r["wall_time_s"] > 0
    # 0 kg: every mode stands; 12 kg at the hand's contact point (0.22 m below the wrist joint,
    # ≈ 2.2 N·m/kg) saturates the wrist and elbow and every mode falls, 2.7-3.0 s in (measured after
    # the payload-offset fix of sim/model.py; 2.3-2.4 s when it hung at twice its offset)
    for r in records:
        assert r["fell"] == (r["mass"] == 12.0), r
        if r["fell"]:
            assert 2.6 < r["fall_time_s"] < 3.1, r                 # s, measured 2.69-2.98
    # the unloaded hand reaches the commanded 0.2 m/s (measured 0.202-0.204 m/s); on this 0.25 m
    # move (the 0.1 m/s row is not asserted)
    for r in records:
        if r["mass"] == 0.0 and r["speed"] == 20.0:
            assert r["hand_speed_peak_mps"] == pytest.approx(0.2, rel=0.03), r


@pytest.mark.timeout(1800)     # ≈ 1 min on an idle 2-core machine; 8+ min when it is shared and overloaded
def test_local_cluster_grid_resume_and_report(tmp_path):
    path = small_grid(tmp_path)
    grid = load_grid(path)
    first = seiko("grid", path, "--results", "r.jsonl", "--workers", "2", "--quiet", cwd=tmp_path)
    assert first.returncode == 0, first.stderr + first.stdout
    assert "12 to run" in first.stdout and "on 2 worker(s)" in first.stdout
    assert re.search(r"estimated [0-9.]+ h", first.stdout)
    records = read_results(tmp_path / "r.jsonl")
    check_results(records, grid)
    assert {r["engine"]["workers"] for r in records} == {2} and len({r["pid"] for r in records}) == 2

    again = seiko("grid", path, "--results", "r.jsonl", "--workers", "2", "--quiet", cwd=tmp_path)
    assert again.returncode == 0 and "0 new tasks" in again.stdout, again.stdout
    assert len(read_results(tmp_path / "r.jsonl")) == 12                # nothing appended

    doc = tmp_path / "page.md"
    doc.write_text("# Results\n\nintro\n")
    rep = seiko("grid", "report", "r.jsonl", "--grid", path, "--docs", doc, cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr
    png = (tmp_path / "small.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    counts = json.loads((tmp_path / "small.counts.json").read_text())
    table = (tmp_path / "small.md").read_text()
    for mode in grid.modes:
        succ, done, err = cell_counts(records, grid, mode.name)
        assert counts[mode.name] == {"successes": succ, "finished": done, "errors": err}
        section = table.split(f"(`{mode.name}`)")[1].split("**")[0]
        cells = [re.findall(r"\| (\d+)/(\d+)", line) for line in section.splitlines() if re.match(r"\| \d", line)]
        assert [[(int(a), int(b)) for a, b in row] for row in cells] == \
            [list(zip(rs, rd)) for rs, rd in zip(succ, done)]
    page = doc.read_text()
    assert page.startswith("# Results\n\nintro\n") and page.count("<!-- grid:small:begin -->") == 1
    rep2 = seiko("grid", "report", "r.jsonl", "--grid", path, "--docs", doc, cwd=tmp_path)
    assert rep2.returncode == 0 and doc.read_text() == page              # regenerated in place, not appended


@pytest.mark.timeout(1800)
def test_a_killed_worker_run_is_retried_and_reported(tmp_path):
    """SIGKILL the worker process running the run, twice: the first death is retried (attempts 2,
    a real outcome); after the second the run is an error (KilledWorker), neither ok nor fell."""
    import dask
    from distributed import Client, LocalCluster

    from seiko_teleop.server.grid.engine import run_grid

    path = small_grid(tmp_path, name="kill", modes=[SMALL["modes"][2]])
    grid = load_grid(path).subset(rows=[20], columns=[0])
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=50)
    try:
        watcher = Client(cluster)
        for kills, expect in ((1, "finished"), (2, "error")):
            done = threading.Event()
            killed: list[int] = []

            offset = len(watcher.get_events("seiko-grid"))

            def killer(kills=kills, killed=killed, done=done, offset=offset):
                while len(killed) < kills and not done.is_set():
                    starts = [m for _, m in watcher.get_events("seiko-grid")[offset:] if m.get("event") == "start"]
                    if len(starts) > len(killed):
                        time.sleep(1.0)                      # well inside the run (≈ 3.5 s simulated)
                        os.kill(starts[-1]["pid"], signal.SIGKILL)
                        killed.append(starts[-1]["pid"])
                    time.sleep(0.1)

            t = threading.Thread(target=killer, daemon=True)
            t.start()
            results = tmp_path / f"kill{kills}.jsonl"
            summary = run_grid(grid, results, scheduler=cluster.scheduler_address, quiet=True, log=lambda *_: None)
            done.set()
            t.join(10)
            (rec,) = read_results(results)
            assert len(killed) == kills
            assert rec["attempts"] == 2                          # worker starts of the run
            if expect == "finished":
                assert rec["status"] == "ok" and summary.retried == 1 and summary.errors == 0
                assert rec["pid"] not in killed                   # finished by another worker process
            else:
                assert rec["status"] == "error" and "KilledWorker" in rec["error"] and summary.errors == 1
                assert "fell" not in rec and "sim_time_s" not in rec
            # no wait for the nannies to restart the killed workers: a retry waits for a worker itself
        watcher.close()
    finally:
        cluster.close()
