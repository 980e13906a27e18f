"""Live plots (uPlot): desired vs measured normal force per contact, timings; torque-ratio bars; solver.

The history is a rolling window of ``WINDOW`` s of the control state's time, sampled each time the UI
loop sees a new state; :meth:`PlotsPanel.refresh` pushes it to the browsers at a lower rate than the
3D scene (uPlot data are resent whole). A reset (time going backwards) clears the history.
"""

from __future__ import annotations

import collections
import html

import numpy as np
import viser
import viser.uplot as up

WINDOW = 15.0      # s of history shown
MAX_POINTS = 300   # per series sent to the browser
DESIRED, MEASURED = "#2864eb", "#f58c14"
TIMING = (("tick_ms", "tick", "#444444"), ("retargeting_ms", "retargeting", "#2a9d8f"),
          ("controller_ms", "controller", "#e76f51"))
BAR_JOINTS = 8     # joints shown in the torque-ratio bars (the most loaded)


def _series(label: str, colour: str, width: float = 1.5) -> up.Series:
    return up.Series(label=label, stroke=colour, width=width)


class _History:
    def __init__(self, width: int):
        self.t: collections.deque[float] = collections.deque()
        self.rows: collections.deque[tuple[float, ...]] = collections.deque()
        self.width = width

    def add(self, t: float, row) -> None:
        if self.t and t < self.t[-1] - 1e-9:
            self.t.clear()
            self.rows.clear()
        if self.t and t <= self.t[-1]:
            return
        self.t.append(t)
        self.rows.append(tuple(np.nan if v is None else float(v) for v in row))
        while self.t and self.t[0] < t - WINDOW:
            self.t.popleft()
            self.rows.popleft()

    def arrays(self) -> tuple[np.ndarray, ...]:
        if not self.t:
            return (np.zeros(1),) + tuple(np.zeros(1) for _ in range(self.width))
        t = np.fromiter(self.t, float)
        y = np.array(self.rows, float).reshape(len(t), self.width)
        if len(t) > MAX_POINTS:
            idx = np.linspace(0, len(t) - 1, MAX_POINTS).astype(int)
            t, y = t[idx], y[idx]
        return (t,) + tuple(y[:, i] for i in range(self.width))


def torque_bars_html(names: list[str], ratios, limit: float = 1.0, n: int = BAR_JOINTS) -> str:
    """HTML bars of the ``n`` largest torque ratios (|τ| / τ_max) against the limit line."""
    if ratios is None or len(ratios) == 0:
        return '<div style="font-size:0.8em;color:#888">no torque ratios yet</div>'
    r = np.abs(np.asarray(ratios, float))
    order = np.argsort(-np.nan_to_num(r, nan=-1.0))[:n]
    rows = []
    for i in order:
        v = float(r[i]) if np.isfinite(r[i]) else 0.0
        w = min(v / (1.2 * limit), 1.0) * 100
        colour = "#d62828" if v >= 0.9 * limit else ("#e9a23b" if v >= 0.7 * limit else "#2a9d8f")
        label = html.escape(names[i] if i < len(names) else f"joint {i}")
        rows.append(
            f'<div style="display:flex;align-items:center;font-size:0.75em;margin:1px 0">'
            f'<span style="width:45%;overflow:hidden;white-space:nowrap">{label}</span>'
            f'<span style="position:relative;flex:1;height:0.8em;background:#eee">'
            f'<span style="position:absolute;left:0;top:0;bottom:0;width:{w:.1f}%;background:{colour}"></span>'
            f'<span style="position:absolute;left:{100 / 1.2:.1f}%;top:-2px;bottom:-2px;width:2px;'
            f'background:#000"></span></span>'
            f'<span style="width:3.5em;text-align:right">{100 * v:.0f}%</span></div>')
    return ('<div data-testid="torque-bars">' + "".join(rows)
            + '<div style="font-size:0.7em;color:#666">black line: torque limit</div></div>')


class PlotsPanel:
    def __init__(self, server: viser.ViserServer, contacts: list[str], joint_names: list[str]):
        self.joint_names = list(joint_names)
        self.contacts = list(contacts)
        gui = server.gui
        self._force_hist = {c: _History(2) for c in contacts}
        self._timing_hist = _History(len(TIMING))
        self._rate_hist = _History(1)
        empty2 = (np.zeros(1), np.zeros(1), np.zeros(1))
        x_scale = {"x": up.Scale(time=False)}
        self.force_plots: dict[str, viser.GuiUplotHandle] = {}
        with gui.add_folder("Plots", expand_by_default=True):
            self.solver_md = gui.add_markdown("solver: —")
            with gui.add_folder("Normal forces (N)", expand_by_default=True):
                for c in contacts:
                    self.force_plots[c] = gui.add_uplot(
                        data=empty2, series=(up.Series(label="t (s)"), _series("desired", DESIRED, 2.0),
                                             _series("measured", MEASURED)),
                        title=f"{c} fz", scales=x_scale, legend=up.Legend(show=True), aspect=2.2)
            with gui.add_folder("Torque ratio", expand_by_default=True):
                self.bars = gui.add_html(torque_bars_html(self.joint_names, None))
            with gui.add_folder("Timing", expand_by_default=False):
                self.timing_plot = gui.add_uplot(
                    data=(np.zeros(1),) + tuple(np.zeros(1) for _ in TIMING),
                    series=(up.Series(label="t (s)"),) + tuple(_series(lbl, col) for _, lbl, col in TIMING),
                    title="QP and tick times (ms)", scales=x_scale, legend=up.Legend(show=True), aspect=2.0)
                self.rate_plot = gui.add_uplot(
                    data=(np.zeros(1), np.zeros(1)), series=(up.Series(label="t (s)"), _series("Hz", "#264653")),
                    title="tick rate (Hz)", scales=x_scale, legend=up.Legend(show=True), aspect=2.6)

    def add(self, state: dict) -> None:
        """Append one control state to the histories (cheap; called for every new state)."""
        t = state.get("time")
        if not isinstance(t, int | float):
            return
        contacts = state.get("contacts") or {}
        for c, hist in self._force_hist.items():
            s = contacts.get(c) or {}
            fd, fm = s.get("force_desired"), s.get("force_measured")
            hist.add(t, (fd[2] if fd and len(fd) > 2 else None, fm[2] if fm and len(fm) > 2 else None))
        solver = state.get("solver") or {}
        self._timing_hist.add(t, tuple(solver.get(k) for k, _, _ in TIMING))
        self._rate_hist.add(t, (solver.get("tick_hz"),))

    def refresh(self, state: dict | None) -> None:
        """Send the histories, the bars and the solver line to the browsers."""
        for c, plot in self.force_plots.items():
            plot.data = self._force_hist[c].arrays()
        self.timing_plot.data = self._timing_hist.arrays()
        self.rate_plot.data = self._rate_hist.arrays()
        if state is None:
            return
        content = torque_bars_html(self.joint_names, state.get("torque_ratio"))
        if self.bars.content != content:
            self.bars.content = content
        s = state.get("solver") or {}

        def num(key, fmt):
            v = s.get(key)
            return format(v, fmt) if isinstance(v, int | float) else "—"
        text = (f"retargeting **{s.get('retargeting', '—')}** · controller **{s.get('controller', '—')}** · "
                f"faults {s.get('faults', '—')}  \n"
                f"tick {num('tick_hz', '.0f')} Hz ({num('tick_ms', '.2f')} ms) · QP retargeting "
                f"{num('retargeting_ms', '.2f')} ms · controller {num('controller_ms', '.2f')} ms · "
                f"deadline misses {s.get('deadline_misses', '—')}")
        if self.solver_md.content != text:
            self.solver_md.content = text
