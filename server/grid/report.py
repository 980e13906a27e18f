"""The report of a grid's results: a Fig. 7-like PNG, a Markdown table, the docs section.

:func:`write_report` reads a results file (the latest record of each run; a run re-done by a newer
code version replaces the older one), counts per cell the runs without a fall (errors apart) and
writes ``<out>/<grid>.png`` (one heatmap per mode with the counts, the paper's grid beside ours
when the grid file has ``paper`` counts, overall success per mode as bars) and ``<out>/<grid>.md``
(per mode a rows × columns table ``successes/finished``, the hand speed reached per row, the
dominant fall causes). :func:`update_docs` puts the Markdown between ``<!-- grid:NAME:begin -->``
and ``<!-- grid:NAME:end -->`` markers of a docs page (appended with its heading if absent).
"""

from __future__ import annotations

import collections
import json
import textwrap
from pathlib import Path

import numpy as np

from seiko_teleop.server.grid.results import cell_counts, key_string, read_results
from seiko_teleop.server.grid.spec import Grid


def report_records(grid: Grid, records: list[dict]) -> list[dict]:
    """The latest record per (mode, cell, trial, seed) of ``grid``, whatever its code version."""
    fields = ("mode", grid.rows.name, grid.columns.name, "trial", "seed")
    out: dict[str, dict] = {}
    for r in records:
        if r.get("grid") == grid.name and all(f in r for f in fields):
            out[key_string({f: r[f] for f in fields})] = r
    return list(out.values())


def overall(succ, done) -> float:
    n = int(np.sum(done))
    return float(np.sum(succ)) / n if n else float("nan")


def paper_success(grid: Grid, mode: str, done) -> float:
    """The paper's success of ``mode`` over the cells with a finished run in ``done`` (all of them
    when the grid was run whole); nan without the paper's counts or a finished run."""
    table = grid.paper.counts.get(mode) if grid.paper else None
    ran = np.asarray(done) > 0
    if table is None or not ran.any():
        return float("nan")
    return float(np.sum(np.asarray(table, float)[ran]) / (grid.paper.trials * int(ran.sum())))


def _causes(records: list[dict], mode: str) -> list[tuple[str, int]]:
    """Most common causes among the falls of ``mode``: the joint saturated longest, else the reason."""
    c: collections.Counter = collections.Counter()
    for r in records:
        if r["mode"] != mode or r["status"] != "fell":
            continue
        sat = r.get("saturated_s") or {}
        longest = max(sat.values(), default=0.0)
        joints = sorted(j.removesuffix("_joint") for j, s in sat.items() if s >= 0.9 * longest > 0)
        c[f"{', '.join(joints)} at their effort" if joints else (r.get("fall_reason") or "fall")] += 1
    return c.most_common(3)


def markdown(grid: Grid, records: list[dict]) -> str:
    """The Markdown tables of the report (counts, speeds reached, causes), generated from ``records``."""
    rows, cols = grid.rows, grid.columns
    head = "| " + f"{rows.label} ({rows.unit}) \\ {cols.label} ({cols.unit})" + " | " + \
        " | ".join(f"{v:g}" for v in cols.values) + " |"
    sep = "|---" * (len(cols.values) + 1) + "|"
    lines = []
    wall = sum(r.get("wall_time_s", 0.0) for r in records)
    workers = max((r.get("engine", {}).get("workers", 0) for r in records), default=0)
    versions = sorted({r.get("code_version", "?") for r in records})
    lines.append(f"Grid `{grid.name}`: {len(records)} runs in the results, code version(s) {', '.join(versions)}, "
                 f"{workers} Dask worker(s), sum of run wall times {wall / 3600:.2f} h.")
    total = len(grid.modes) * len(rows.values) * len(cols.values) * grid.trials
    reduced = len(records) < total
    if reduced:
        lines.append(f"**Reduced grid**: {len(records)} of the grid's {total} runs (cells not run show –); the "
                     "paper's success is taken over the same cells as ours.")
    lines.append("")
    summary = ["| mode | success (ours) | runs finished | errors | paper" + (" (same cells)" if reduced else "")
               + " | wall per run, median (s) | RTF per run, median [min, max] |", "|---|---|---|---|---|---|---|"]
    for mode in grid.modes:
        succ, done, err = cell_counts(records, grid, mode.name)
        paper = grid.paper.counts.get(mode.name) if grid.paper else None
        p = paper_success(grid, mode.name, done)
        p = "–" if np.isnan(p) else f"{p:.2f}"
        summary.append(f"| {mode.label} | {overall(succ, done):.2f} ({int(np.sum(succ))}/{int(np.sum(done))}) | "
                       f"{int(np.sum(done))} | {int(np.sum(err))} | {p} | {_timing(records, mode.name)} |")
        lines += [f"**{mode.label}** (`{mode.name}`): runs without a fall / runs finished"
                  + (" (paper's count out of 10 in brackets)" if paper else ""), "", head, sep]
        for i, rv in enumerate(rows.values):
            cells = []
            for j in range(len(cols.values)):
                cell = f"{succ[i][j]}/{done[i][j]}" if done[i][j] else "–"
                if err[i][j]:
                    cell += f" ({err[i][j]} err)"
                if paper:
                    cell += f" [{paper[i][j]}]"
                cells.append(cell)
            lines.append(f"| {rv:g} | " + " | ".join(cells) + " |")
        causes = _causes(records, mode.name)
        if causes:
            lines += ["", "Falls: " + "; ".join(f"{c} ({n})" for c, n in causes) + "."]
        lines += ["", _efforts(grid, records, mode.name)]
        lines.append("")
    speed = _speed_reached(grid, records)
    if speed:
        lines += [f"Peak hand speed reached (m/s, median over the runs of the row in the first column "
                  f"({cols.values[0]:g} {cols.unit}) without a fall; commanded: the {rows.label}):", "",
                  "| " + rows.label + " | " + " | ".join(f"{v:g} {rows.unit}" for v in rows.values) + " |",
                  "|---" * (len(rows.values) + 1) + "|",
                  "| reached | " + " | ".join(speed) + " |", ""]
    return "\n".join(summary + [""] + lines)


def _cell(grid: Grid, r: dict) -> str:
    return (f"{float(r[grid.rows.name]):g} {grid.rows.unit}, {float(r[grid.columns.name]):g} {grid.columns.unit}, "
            f"trial {r['trial']}")


def _efforts(grid: Grid, records: list[dict], mode: str) -> str:
    """Where the joints met their efforts in ``mode``: the runs with a joint held at its effort
    (``saturated_s``), the longest such hold, the highest torque ratio of any joint over the finished
    runs, and each fall with its cell, time and the joint held longest before it (up to 10)."""
    fin = [r for r in records if r["mode"] == mode and r["status"] != "error"]
    if not fin:
        return "Efforts: no finished run."
    held = [(s, j, r) for r in fin for j, s in (r.get("saturated_s") or {}).items()]
    text = f"Efforts: {len({id(r) for _, _, r in held})} of {len(fin)} runs held a joint at its effort"
    if held:
        s, j, r = max(held, key=lambda x: x[0])
        text += f", longest `{j.removesuffix('_joint')}` for {s:.1f} s ({_cell(grid, r)})"
    peaks = [(g["ratio"], g["joint"]) for r in fin for g in (r.get("peak_torque_ratio") or {}).values()]
    if peaks:
        ratio, joint = max(peaks)
        text += f"; highest torque ratio {ratio:.2f} (`{joint.removesuffix('_joint')}`)"
    falls = sorted((r for r in fin if r["status"] == "fell"), key=lambda r: (r["fall_time_s"] or 0.0))
    if falls and len(falls) <= 10:
        parts = []
        for r in falls:
            sat = r.get("saturated_s") or {}
            j = max(sat, key=sat.get) if sat else None
            parts.append(f"{_cell(grid, r)} at {r['fall_time_s']:.1f} s"
                         + (f" after `{j.removesuffix('_joint')}` {sat[j]:.1f} s at its effort" if j else ""))
        text += ". Falls: " + "; ".join(parts)
    elif falls:
        times = [r["fall_time_s"] for r in falls if r.get("fall_time_s") is not None]
        text += f". {len(falls)} falls, at {min(times):.1f}–{max(times):.1f} s" if times else f". {len(falls)} falls"
    return text + "."


def _timing(records: list[dict], mode: str) -> str:
    """Median wall time and real-time factor (min, max) of the finished runs of ``mode``."""
    fin = [r for r in records if r["mode"] == mode and r["status"] != "error"]
    if not fin:
        return "– | –"
    rtf = [r["realtime_factor"] for r in fin]
    return (f"{np.median([r['wall_time_s'] for r in fin]):.1f} | "
            f"{np.median(rtf):.2f} [{min(rtf):.2f}, {max(rtf):.2f}]")


def _speed_reached(grid: Grid, records: list[dict]) -> list[str]:
    if not any("hand_speed_peak_mps" in r for r in records):
        return []
    out = []
    for v in grid.rows.values:
        s = [r["hand_speed_peak_mps"] for r in records if float(r[grid.rows.name]) == float(v)
             and float(r[grid.columns.name]) == float(grid.columns.values[0]) and r["status"] == "ok"]
        out.append(f"{np.median(s):.3f}" if s else "–")
    return out


def figure(grid: Grid, records: list[dict], path: Path, caption: str) -> None:
    """The PNG: ours (top row) and the paper's (bottom row, when known) heatmaps, and the bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = grid.modes
    has_paper = grid.paper is not None
    nrows = 2 if has_paper else 1
    fig, axes = plt.subplots(nrows, len(modes) + 1, figsize=(4.2 * (len(modes) + 1), 3.9 * nrows), squeeze=False)
    ours_overall, paper_overall = [], []
    for k, mode in enumerate(modes):
        succ, done, err = cell_counts(records, grid, mode.name)
        frac = np.where(np.array(done) > 0, np.array(succ) / np.maximum(np.array(done), 1), np.nan)
        _heatmap(axes[0, k], frac, [[f"{s}/{d}" if d else "–" for s, d in zip(rs, rd)] for rs, rd in zip(succ, done)],
                 grid, f"ours: {mode.label}")
        ours_overall.append(overall(succ, done))
        if has_paper:
            table = grid.paper.counts.get(mode.name)
            if table is not None:
                a = np.array(table, float)
                _heatmap(axes[1, k], a / grid.paper.trials, [[str(int(x)) for x in r] for r in table], grid,
                         f"paper: {mode.label}")
                paper_overall.append(paper_success(grid, mode.name, done))   # over the cells we ran
            else:
                axes[1, k].axis("off")
                paper_overall.append(np.nan)
    ax = axes[0, -1]
    x = np.arange(len(modes))
    ax.bar(x - 0.2 if has_paper else x, ours_overall, 0.4, label="ours", color="tab:blue")
    if has_paper:
        ax.bar(x + 0.2, paper_overall, 0.4, label="paper", color="tab:gray")
        axes[1, -1].axis("off")
        axes[1, -1].text(0.0, 0.5, textwrap.fill(caption, 55), fontsize=8, va="center")
    for i, v in enumerate(ours_overall):
        ax.text(i - (0.2 if has_paper else 0), (0 if np.isnan(v) else v) + 0.02, f"{v:.2f}", ha="center", fontsize=8)
    ax.set_xticks(x, [m.name for m in modes], rotation=15, fontsize=8)
    ax.set_ylim(0, 1.1)
    ax.set_title("overall success")
    ax.legend(fontsize=8)
    if not has_paper:
        fig.text(0.01, 0.01, textwrap.fill(caption, 160), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _heatmap(ax, frac, labels, grid: Grid, title: str) -> None:
    ax.imshow(np.ma.masked_invalid(frac), cmap="RdYlGn", vmin=0.0, vmax=1.0, origin="upper")
    for i, row in enumerate(labels):
        for j, text in enumerate(row):
            ax.text(j, i, text, ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(grid.columns.values)), [f"{v:g}" for v in grid.columns.values])
    ax.set_yticks(range(len(grid.rows.values)), [f"{v:g}" for v in grid.rows.values])
    ax.set_xlabel(f"{grid.columns.label} ({grid.columns.unit})")
    ax.set_ylabel(f"{grid.rows.label} ({grid.rows.unit})")
    ax.set_title(title, fontsize=9)


def write_report(grid: Grid, results: str | Path, out_dir: str | Path | None = None) -> tuple[Path, Path, str]:
    """Write ``<grid>.png`` and ``<grid>.md`` next to ``results`` (or in ``out_dir``); returns
    ``(png, md, markdown text)``."""
    records = report_records(grid, read_results(results))
    out = Path(out_dir) if out_dir is not None else Path(results).parent
    out.mkdir(parents=True, exist_ok=True)
    hosts = sorted({r.get("host", "?") for r in records})
    cpu = ", ".join(sorted({r.get("cpu", "unknown CPU") for r in records}))
    workers = max((r.get("engine", {}).get("workers", 0) for r in records), default=0)
    wall = sum(r.get("wall_time_s", 0.0) for r in records)
    caption = (f"{grid.name}: {len(records)} runs on {', '.join(hosts)} ({cpu}), {workers} Dask worker(s); "
               f"sum of run wall times {wall / 3600:.2f} h. Counts: runs without a fall / runs finished.")
    png, md = out / f"{grid.name}.png", out / f"{grid.name}.md"
    figure(grid, records, png, caption)
    text = markdown(grid, records)
    md.write_text(f"# Grid {grid.name}\n\n![{grid.name}]({png.name})\n\n{caption}\n\n{text}\n", encoding="utf-8")
    (out / f"{grid.name}.counts.json").write_text(json.dumps(
        {m.name: dict(zip(("successes", "finished", "errors"), cell_counts(records, grid, m.name)))
         for m in grid.modes}, indent=1) + "\n", encoding="utf-8")
    return png, md, f"{caption}\n\n{text}"


def update_docs(doc: str | Path, grid: Grid, text: str, png: Path | None = None,
                heading: str = "## Fig. 7 — robustness grid (`seiko grid`)") -> None:
    """Replace the generated section of ``doc`` between the grid's markers (append it if absent)."""
    p = Path(doc)
    begin, end = f"<!-- grid:{grid.name}:begin -->", f"<!-- grid:{grid.name}:end -->"
    body = "Generated by `seiko grid report` from the results file; do not edit by hand.\n\n"
    if png is not None:
        try:
            rel = Path(png).resolve().relative_to(p.resolve().parent)
        except ValueError:
            rel = Path(png)
        body += f"![{grid.name}]({rel.as_posix()})\n\n"
    block = f"{begin}\n{body}{text.strip()}\n{end}"
    old = p.read_text(encoding="utf-8") if p.exists() else ""
    if begin in old and end in old:
        new = old[: old.index(begin)] + block + old[old.index(end) + len(end):]
    else:
        new = old.rstrip("\n") + f"\n\n{heading}\n\n{block}\n"
    p.write_text(new, encoding="utf-8")
