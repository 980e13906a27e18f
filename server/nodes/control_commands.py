"""The control node's command service: ``P/control/command`` and ``P/control/stats`` (queryable threads).

A command is parsed (:func:`server.nodes.commands.parse_command`), then

- ``recording`` is forwarded to the recorder node, ``reset`` and ``disturbance`` to the robot node
  (the reply's error becomes this command's);
- a client over its rate (:mod:`server.nodes.rate_limit`) is refused first, naming ``rate``;
- ``move`` and ``velocity`` are checked, queued and applied by the loop at its next tick, the
  newest per effector (older queued ones are coalesced away);
- every other type is checked once against the robot and the contacts in contact now and applied
  to the Retargeter under the node's lock (:meth:`server.session.ControlSession.command`).

Part of :class:`server.nodes.control.ControlNode` (a mixin: the node's lock, session, bus and
event stream are its attributes).
"""

from __future__ import annotations

import time

from seiko_teleop.server.bus import query_json
from seiko_teleop.server.nodes.commands import LIVE_MODES, CommandRejected, check_rules, describe, parse_command
from seiko_teleop.server.nodes.rate_limit import ClientRates, client_of
from seiko_teleop.server.nodes.state import STATS_WINDOW
from seiko_teleop.server.protocol import PROTOCOL, error_reply, ok_reply
from seiko_teleop.server.scenario import ScenarioError, list_scenarios, load_scenario

RESET_WINDOW_S = 15.0   # s a forwarded reset may take before its new epoch is no longer expected (control.py)

EXPERT = ("override_force", "disturbance")   # refused under --no-expert
COALESCED = ("move", "velocity")     # superseded by a newer one for the same effector before the next tick


class CommandService:
    """``P/control/command`` and ``P/control/stats`` answers of the control node."""

    pending: dict       # effector → the newest queued move/velocity (ControlNode.__init__)
    expert = True       # False (--no-expert): override_force and disturbance are refused

    def _command(self, query) -> dict:
        rates = self.__dict__.setdefault("rates", ClientRates())     # per-client limits (rate_limit.py)
        refusal = rates.check(client_of(query))
        if refusal is not None:
            return error_reply("rate", refusal, "refused")
        try:
            obj = query_json(query)
        except ValueError as exc:
            return error_reply("", f"not JSON: {exc}")
        try:
            cmd = parse_command(obj)
            result = self.execute(cmd)
        except CommandRejected as exc:
            return error_reply(exc.field, exc.message, exc.kind, obj.get("type") if isinstance(obj, dict) else None)
        return ok_reply(cmd.type, result)

    def execute(self, cmd) -> dict:
        """Apply one validated command; raises :class:`CommandRejected`."""
        if not self.expert and cmd.type in EXPERT:
            raise CommandRejected(cmd.type, f"{cmd.type} is an expert command, turned off on this service "
                                            "(--no-expert)", "refused")
        if cmd.type == "recording":
            return self._forward(self.keys.recorder_request, cmd, "recording", "no recorder node answered",
                                 timeout=10.0)
        if cmd.type == "reset":
            return self._reset(cmd)
        if self.link != "ok":
            raise CommandRejected("robot_link", f"lost ({self.link_reason}): the control node is not commanding",
                                  "unavailable")
        if cmd.type in COALESCED:
            return self._queue_motion(cmd)
        if cmd.type == "disturbance":
            check_rules(cmd, self.info, set())            # the robot's bounds (server.command_bounds)
            result = self._forward(self.keys.robot_request, cmd, "disturbance", "the robot node did not answer")
            with self.lock:
                self.session.log_command(cmd)             # applied by the robot node on receipt: ≈ the next tick
            return result
        with self.lock:
            self.session.command(cmd, self.control_time())
            self._event("INFO", f"command: {describe(cmd)}")
        self.wake.set()
        return {"time": self.sensor_time, "control_time": self.control_time()}

    def _queue_motion(self, cmd) -> dict:
        """A ``move`` or ``velocity``: checked now, applied by the loop at its next tick
        (:meth:`apply_pending`); a newer one for the same effector before that tick supersedes it
        (``coalesced: true`` in the superseded command's successor's reply), so that a stream of
        moves costs the loop one application per effector per tick."""
        check_rules(cmd, self.info, self.session.enabled_contacts())
        with self._pending_lock:
            coalesced = self.pending.pop(cmd.effector, None) is not None
            self.pending[cmd.effector] = cmd
        self.wake.set()
        return {"time": self.sensor_time, "control_time": self.control_time(), "coalesced": coalesced}

    def apply_pending(self, t: float) -> None:
        """Apply the queued motions at control time ``t`` (s); called by the loop under the lock.
        One refused by then (its effector went into contact meanwhile) is reported as a WARN event."""
        if not self.pending:
            return
        with self._pending_lock:
            items, self.pending = self.pending, {}
        for cmd in items.values():
            try:
                self.session.command(cmd, t)
                self._event("INFO", f"command: {describe(cmd)}")
            except CommandRejected as exc:
                self._event("WARN", f"command {describe(cmd)} not applied: {exc.field}: {exc.message}")

    def _forward(self, key: str, cmd, field: str, silence: str, timeout: float = 3.0,
                 payload: dict | None = None) -> dict:
        """Send ``payload`` (default: the command's JSON) as a query on ``key``; the reply's error
        becomes a :class:`CommandRejected`."""
        reply = self.bus.request(key, cmd.model_dump(mode="json") if payload is None else payload, timeout=timeout)
        if reply is None:
            raise CommandRejected(field, silence, "unavailable")
        if not reply.get("ok"):
            err = reply.get("error") or {}
            raise CommandRejected(err.get("field", field), err.get("message", "refused"), err.get("kind", "invalid"))
        self._event("INFO", f"command: {describe(cmd)}")
        return reply.get("result", {})

    def _reset(self, cmd) -> dict:
        """``reset`` with a shipped scenario, or with none (absent or null): the current scenario again,
        on this node and on the robot node (which gets no ``scenario`` key: its current one)."""
        scenario = self.scenario
        if cmd.scenario is not None:
            names = [s.name for s in list_scenarios()]
            if cmd.scenario not in names:
                raise CommandRejected("reset.scenario", f"unknown scenario {cmd.scenario!r}; shipped: "
                                                        f"{', '.join(names)}", "not_found")
            try:
                scenario = load_scenario(cmd.scenario)
            except ScenarioError as exc:
                raise CommandRejected("reset.scenario", str(exc)) from None
        self.expect_reset_until = time.monotonic() + RESET_WINDOW_S   # its first frames may come before the reply
        try:
            result = self._forward(self.keys.robot_request, cmd, "reset", "the robot node did not answer",
                                   timeout=10.0, payload=cmd.model_dump(mode="json", exclude_none=True))
        except BaseException:
            self.expect_reset_until = -1e9
            raise
        with self.lock:
            if result.get("epoch") is not None and result["epoch"] != self.epoch:
                self.expected_epoch = result["epoch"]
            self.scenario = scenario
            if scenario.controller in LIVE_MODES:
                self.session.pipeline.control.set_mode(scenario.controller)
        return result

    def stats(self, last: int | None = None) -> dict:
        """``P/control/stats[?last=N]``: timing over the last N ticks (default 60 s of them, ms) and counters."""
        with self.lock:
            return {"protocol": PROTOCOL, **self.timing.summary(last), "link": self.link, "epoch": self.epoch,
                    "tick_errors": self.tick_errors, "init_failures": self.init_failures,
                    "publish_errors": self.publish_errors, "foreign_frames": self.foreign_frames}

    def _stats_query(self, query) -> dict:
        """``?last=N``: N an integer ≥ 1 (ticks), capped to the window (``STATS_WINDOW``); anything
        else is refused with an error naming ``last``. No ``last``: the whole window."""
        raw = query.parameters.get("last")
        if raw is None:
            return self.stats()
        try:
            last = int(raw)
        except ValueError:
            return error_reply("last", f"an integer number of ticks ≥ 1 is required, got {raw!r}")
        if last < 1:
            return error_reply("last", f"an integer number of ticks ≥ 1 is required, got {last}")
        return self.stats(min(last, STATS_WINDOW))
