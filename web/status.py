"""Status panel: who is on the bus (liveliness), the robot and control state, replies and events.

The connection indicator is one HTML element per node, green while the node's liveliness token
``P/alive/<node>`` is present and red when it goes away (``data-node`` / ``data-state`` attributes
let a test read it). Every command reply is shown on the shared "last reply" line and as a
notification in every open browser; control events (``P/control/events``) are listed below.
"""

from __future__ import annotations

import collections
import html
import time

import viser

from seiko_teleop.web.bus import Reply

NODES = ("control", "robot", "api")
GREEN, RED, GREY = "#1f9d3a", "#d62828", "#888888"


def indicator_html(alive: set[str], nodes=NODES) -> str:
    parts = []
    for node in nodes:
        up = node in alive
        colour = GREEN if up else RED
        word = "connected" if up else "not connected"
        parts.append(f'<span data-node="{node}" data-state="{"up" if up else "down"}" '
                     f'style="color:{colour};font-weight:600;margin-right:0.9em">● {node}: {word}</span>')
    return '<div data-testid="connection" style="font-size:0.85em;padding:0.2em 0">' + "".join(parts) + "</div>"


def reply_html(reply: Reply | None) -> str:
    if reply is None:
        return '<div data-testid="last-reply" style="font-size:0.85em;color:#888">no command sent yet</div>'
    colour = GREEN if reply.ok else RED
    field = f' data-field="{html.escape(reply.field)}"' if reply.field else ""
    return (f'<div data-testid="last-reply" data-ok="{str(reply.ok).lower()}"{field} '
            f'style="font-size:0.85em;color:{colour}">{"✔" if reply.ok else "✖"} '
            f"{html.escape(reply.message)}</div>")


class StatusPanel:
    def __init__(self, server: viser.ViserServer):
        self.server = server
        gui = server.gui
        with gui.add_folder("Status", expand_by_default=True, order=-10):
            self.connection = gui.add_html(indicator_html(set()))
            self.summary = gui.add_markdown("waiting for the control state…")
            self.reply = gui.add_html(reply_html(None))
            self.events_md = gui.add_markdown("")
        self._events: collections.deque[str] = collections.deque(maxlen=6)
        self.last_reply: Reply | None = None

    def update_connection(self, alive: set[str]) -> None:
        content = indicator_html(alive)
        if self.connection.content != content:
            self.connection.content = content

    def update(self, state: dict | None, state_age: float, truth: dict | None, status: dict | None) -> None:
        lines = []
        if state is not None:
            stale = state_age > 1.0
            lines.append(f"t = {state.get('time', 0.0):.2f} s · mode **{state.get('mode', '?')}** · "
                         f"robot link **{state.get('robot_link', '?')}**" + (" · *state stale*" if stale else ""))
        if truth is not None and truth.get("fell"):
            lines.append(f"**the robot fell** at t = {truth.get('fall_time') or truth.get('time', 0):.2f} s")
        if status is not None:
            lines.append(f"robot node: {status.get('state', '?')}"
                         + (f" (command age {status['command_age_s'] * 1e3:.0f} ms)"
                            if isinstance(status.get("command_age_s"), int | float) else ""))
        text = "  \n".join(lines) or "waiting for the control state…"
        if self.summary.content != text:
            self.summary.content = text

    def show_reply(self, reply: Reply, notify: bool = True) -> None:
        self.reply.content = reply_html(reply)
        self.last_reply = reply                     # after the panel: a reader of it sees the reply shown
        if not notify:
            return
        for client in list(self.server.get_clients().values()):
            try:
                client.add_notification("Command accepted" if reply.ok else "Command refused", reply.message,
                                        auto_close_seconds=3.0 if reply.ok else 8.0,
                                        color="green" if reply.ok else "red")
            except Exception:   # noqa: BLE001 - a client that just left
                pass

    def add_events(self, events: list[dict]) -> None:
        if not events:
            return
        for e in events:
            t = e.get("time")
            stamp = f"{t:7.2f} s " if isinstance(t, int | float) else time.strftime("%H:%M:%S ")
            self._events.append(f"`{stamp}` {e.get('level', 'info')}: {e.get('text', '')}")
        self.events_md.content = "  \n".join(self._events)
