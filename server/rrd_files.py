"""Recording files that survive a crash of their writer (the recorder node).

- While a file recording is open, the recorder flushes it every :data:`FLUSH_S` s and after every
  ``FLUSH_S`` × 50 Hz samples it logs, whichever comes first (complete Rerun chunks on disk;
  ``server.nodes.recorder.RecorderNode._flush_file_if_due``), and keeps a marker
  ``.<name>.rrd.open`` holding its pid beside it. ``RecordingStream.flush`` returns once the file
  sink has written them (rerun-sdk 0.41, checked here: 400 rows sent, flushed, then ``SIGKILL``:
  400 readable; without the flush 350: the SDK's batcher holds the rest).
- An open recording is written without Rerun's footer (``Recorder(footer=False)``): the footer's
  index of every chunk would stay in the recorder's memory until the end. At the stop the recorder
  closes the file and :func:`repair` s it: ``rerun rrd merge`` (the CLI bundled in the rerun-sdk
  wheel) re-encodes the chunks into a finished file in its place.
- A recorder killed (``kill -9``) leaves every flushed chunk readable — by
  :class:`server.recording.RecordingReader` as it is — but no footer, which ``rerun rrd verify``
  requires. The next recorder on that directory :func:`recover` s it the same way.
- A recording never overwrites a file: a name in use gets the first free ``<name>-<k>.rrd``
  (:func:`free_path`), so a restarted ``seiko run --record X.rrd`` continues in ``X-1.rrd``.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

FLUSH_S = 1.0                  # s between flushes of an open file recording: at most this much is lost
FOOTER_MAGIC = b"RRF2FOOT"      # how rerun-sdk 0.41 ends a finished .rrd (its manifest footer)
REPAIR_TIMEOUT_S = 600.0       # s for `rerun rrd merge` to re-encode a file (≈ 15 MB/s measured here)


def rerun_binary() -> str:
    """The ``rerun`` executable bundled in the rerun-sdk wheel."""
    import rerun_cli

    return str(Path(rerun_cli.__file__).parent / "rerun")


def finished(path: str | Path) -> bool:
    """Whether an ``.rrd`` ends with Rerun's footer (a recording closed by ``Recorder.close``)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        f.seek(max(0, f.tell() - 32))
        return FOOTER_MAGIC in f.read()


def repair(path: str | Path, timeout: float = REPAIR_TIMEOUT_S) -> bool:
    """Give an unfinished ``.rrd`` its footer (``rerun rrd merge`` into a temporary file that then
    replaces it). False when Rerun can read nothing from it (the file is left as it was)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.repair")
    done = subprocess.run([rerun_binary(), "rrd", "merge", str(path), "-o", str(tmp)], capture_output=True,
                          timeout=timeout)
    if done.returncode != 0 or not tmp.is_file() or not finished(tmp):
        tmp.unlink(missing_ok=True)
        return False
    os.replace(tmp, path)
    return True


def marker(path: Path) -> Path:
    return path.with_name(f".{path.name}.open")


def mark_open(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    marker(path).write_text(f"{os.getpid()}\n", encoding="utf-8")


def mark_closed(path: Path) -> None:
    marker(path).unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover(directory: Path) -> list[tuple[Path, bool]]:
    """Finish the recordings in ``directory`` whose writer died (a marker whose pid is gone):
    ``[(file, repaired)]``; the markers are removed."""
    out = []
    for m in sorted(Path(directory).glob(".*.rrd.open")) if Path(directory).is_dir() else []:
        try:
            pid = int(m.read_text(encoding="utf-8").strip() or 0)
        except (OSError, ValueError):
            pid = 0
        if pid and pid != os.getpid() and _alive(pid):
            continue                                  # another recorder is writing it
        rrd = m.with_name(m.name[1:].removesuffix(".open"))
        ok = rrd.is_file() and (finished(rrd) or repair(rrd))
        m.unlink(missing_ok=True)
        out.append((rrd, ok))
    return out


def free_path(path: Path) -> Path:
    """``path`` if nothing is there, else the first free ``<stem>-<k>.rrd`` (k = 1, 2, …)."""
    path = Path(path)
    k = 0
    candidate = path
    while candidate.exists() or marker(candidate).exists():
        k += 1
        candidate = path.with_name(f"{path.stem}-{k}{path.suffix}")
    return candidate
