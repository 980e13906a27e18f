"""`seiko grid --scheduler`: the small grid submitted to a running Dask cluster, a `dask scheduler`
and two `dask worker` processes started here on loopback (the path users with a cluster take).

Its ``full`` mode only (4 runs, both workers busy): the three modes' 12 runs and their outcomes are
checked on a LocalCluster by tests/test_grid_engine.py; what is this module's own is the scheduler's
path (the address, its workers, the resume)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_grid_engine import SMALL, check_results, seiko, small_grid

from seiko_teleop.server.grid.results import read_results
from seiko_teleop.server.grid.spec import load_grid
from seiko_teleop.server.nodes.harness import free_port

DASK = str(Path(sys.executable).with_name("dask"))


@pytest.fixture
def cluster(tmp_path):
    """``tcp://127.0.0.1:PORT`` of a scheduler with two single-threaded workers (real processes)."""
    port = free_port()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="1")
    address = f"tcp://127.0.0.1:{port}"
    logs = [open(tmp_path / f"{n}.log", "w") for n in ("scheduler", "worker0", "worker1")]
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              env=env, stdout=logs[0], stderr=subprocess.STDOUT, start_new_session=True)]
    try:
        for i in (1, 2):
            procs.append(subprocess.Popen([DASK, "worker", address, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard", "--name", f"w{i}"], env=env, stdout=logs[i],
                                          stderr=subprocess.STDOUT, start_new_session=True))
        from distributed import Client
        with Client(address, timeout="60s") as c:
            c.wait_for_workers(2, timeout=120)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for f in logs:
            f.close()


@pytest.mark.timeout(1800)
def test_grid_on_a_running_scheduler(tmp_path, cluster):
    path = small_grid(tmp_path, modes=[SMALL["modes"][2]])
    out = seiko("grid", path, "--results", "r.jsonl", "--scheduler", cluster, "--quiet", cwd=tmp_path)
    assert out.returncode == 0, out.stderr + out.stdout
    assert f"on 2 worker(s) ({cluster})" in out.stdout
    records = read_results(tmp_path / "r.jsonl")
    check_results(records, load_grid(path))
    assert {r["engine"]["scheduler"] for r in records} == {cluster}
    assert len({r["pid"] for r in records}) == 2 and os.getpid() not in {r["pid"] for r in records}
    again = seiko("grid", path, "--results", "r.jsonl", "--scheduler", cluster, "--quiet", cwd=tmp_path)
    assert again.returncode == 0 and "0 new tasks" in again.stdout
