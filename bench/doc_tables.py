"""Benchmarks whose result is a table in the docs: run the cases, print JSON lines and the table,
and write it between a page's markers (``--docs``), so the docs' numbers are regenerated, not typed."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path

from machine import stall_probe

from seiko_teleop.controller import load_robot


def update_docs(path: Path, text: str, begin: str, end: str) -> None:
    """Replace what is between the ``begin`` and ``end`` markers of the page ``path`` with ``text``."""
    old = path.read_text(encoding="utf-8")
    if begin not in old or end not in old:
        raise SystemExit(f"--docs: {path} has no {begin} … {end} markers")
    path.write_text(old[: old.index(begin)] + f"{begin}\n{text.strip()}\n{end}" + old[old.index(end) + len(end):],
                    encoding="utf-8")


def run_cases(cases: Iterable[tuple], run_one: Callable[..., dict], make_table: Callable[[list[dict], dict], str],
              docs: Path | None, begin: str, end: str) -> int:
    """``run_one(*case, robot)`` for each case (one JSON line each), then ``make_table(rows, probe)``
    printed and, with ``docs``, written between the markers. The stall probe is taken first."""
    probe = stall_probe()
    robot = load_robot()
    rows = []
    for case in cases:
        rows.append(run_one(*case, robot))
        print(json.dumps(rows[-1]), flush=True)
    text = make_table(rows, probe)
    print(text)
    if docs is not None:
        update_docs(docs, text, begin, end)
    return 0
