"""Does Rerun's file sink keep what it wrote? RSS of this process while it logs like the recorder.

    .venv/bin/python bench/rerun_file_sink_rss.py [--minutes 5] [--texts-per-s 5]

One :class:`rerun.RecordingStream` with a :class:`rerun.FileSink` (as ``server/recording.py``), fed
one simulated minute after another as fast as it goes: 48 scalar series (40 of width 1, 8 of width
3) at 50 Hz by ``send_columns``, flushed every simulated second, plus ``--texts-per-s`` text logs
(the recorder's event log). Prints per minute the resident set size (MB) and the file's size (MB):
a sink that keeps its data grows its RSS with the file; one that streams it stays flat. Used for the
recorder's growth in the 30-minute soak (docs/benchmarks.md, issue 15).
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np
import rerun as rr


def rss_mb() -> float:
    for line in Path(f"/proc/{os.getpid()}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=int, default=5, help="simulated minutes to log")
    p.add_argument("--texts-per-s", type=int, default=5, help="text logs per simulated second")
    args = p.parse_args(argv)
    rec = rr.RecordingStream("rss_probe")
    path = Path(tempfile.mkdtemp(prefix="rerun_rss_")) / "probe.rrd"
    rec.set_sinks(rr.FileSink(str(path)))
    rng = np.random.default_rng(0)
    entities = [(f"robot/joint_{i}/q", 1) for i in range(40)] + [(f"contacts/c{i}/force", 3) for i in range(8)]
    t = 0.0
    print(f"start: RSS {rss_mb():.1f} MB", flush=True)
    for minute in range(1, args.minutes + 1):
        for _ in range(60):
            index = [rr.TimeColumn("time", duration=t + np.arange(50) * 0.02)]
            for entity, width in entities:
                rr.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=rng.random((50, width))),
                                recording=rec)
            for k in range(args.texts_per_s):
                rec.set_time("time", duration=t + k / max(1, args.texts_per_s))
                rec.log("events", rr.TextLog(f"move left_hand accepted at {t:.2f} s", level="INFO"))
            rec.flush()
            t += 1.0
        print(f"minute {minute}: RSS {rss_mb():.1f} MB, file {path.stat().st_size / 1e6:.1f} MB", flush=True)
    rec.disconnect()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
