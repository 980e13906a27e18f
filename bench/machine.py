"""What the benchmarks ran on: CPU model, cores, Python, load average (recorded in every JSON), and
how much of a CPU-bound run this (virtual) machine steals (:func:`stall_probe`)."""

from __future__ import annotations

import os
import platform
import subprocess
import time

import numpy as np


def cpu_model() -> str:
    """``lscpu``'s model name, else ``platform.processor()``."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor() or "unknown"


def machine() -> dict:
    """CPU, cores, Python version and the 1/5/15-minute load averages now."""
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
            "load_average": [round(x, 2) for x in os.getloadavg()]}


def stall_probe(seconds: float = 2.0) -> dict:
    """Run a fixed CPU-bound NumPy chunk (≈ 0.15 ms) back to back for ``seconds`` and report the
    time lost to stalls: chunks over twice the median are counted as stalled, their excess over the
    median summed. On an idle machine this is ≈ 0; a shared VM that deschedules the process shows
    it here, and every real-time factor measured beside it is low by about ``lost_fraction``."""
    a = np.random.default_rng(0).standard_normal((60, 60))
    times = []
    end = time.perf_counter() + seconds
    while (t0 := time.perf_counter()) < end:
        for _ in range(20):
            a @ a
        times.append(time.perf_counter() - t0)
    t = np.array(times) * 1e3
    med = float(np.median(t))
    stalled = t > 2.0 * med
    return {"chunk_median_ms": round(med, 4), "stalled_chunks": int(stalled.sum()), "chunks": int(t.size),
            "lost_fraction": round(float((t[stalled] - med).sum() / t.sum()), 4), "max_ms": round(float(t.max()), 2)}
