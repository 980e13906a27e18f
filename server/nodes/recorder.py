"""The recorder node: the control state (``P/control/state``, 50 Hz) into Rerun ``.rrd`` files.

It writes through :class:`server.recording.Recorder`, so a live recording has the entity paths of
a scenario run (``contacts/<e>/force/desired``, ``effectors/<e>/position/target``…) plus
``contacts/<e>/force/measured`` (N, contact frame), ``robot/base/truth`` (m, world, from
``P/robot/truth``), ``timing/tick_ms`` and the ``events`` text log. Samples are at the state rate
(50 Hz), on the ``sim_time`` timeline (the robot's time, s). Recordings go to ``--recordings-dir``
(``out/recordings`` by default) as ``<name>.rrd``; start and stop through ``P/recorder/request``
(the control node forwards the ``recording`` teleop command there).

Session scenarios (:mod:`server.nodes.recorder_session`): the node also subscribes to the control
session stream (``P/control/session``: a start message, then one message per accepted operator
command with its pipeline time and a sequence number), from its own start and recording or not. At
the stop of a file recording it builds that recording's control session as a scenario from what it
received (:class:`server.session_stream.SessionLog`) and writes ``<name>.yaml`` beside the ``.rrd``;
the control node builds nothing for it (issue 15 item 9: the periodic ``P/control/scenario`` ask,
O(session) on the 500 Hz node, is gone). Messages it lacks — lost on the bus, or sent before this
recorder started — are asked again from ``P/control/session/log`` (once while recording, once at
the stop); what is still missing is left out of the YAML and listed in the stop reply
(``scenario_missing``), its description and on stderr.

With ``--rerun-serve`` the node also streams the live state, for as long as it runs, to Rerun's
gRPC server and the web viewer bundled in the wheel (a second Recorder whose sink is
``server.recording.Serve`` instead of a file; the same entity paths; flushed every 0.2 s).

Running in its own process keeps Rerun off the 500 Hz control loop.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import zenoh
from pydantic import ValidationError

from seiko_teleop.server import rrd_files
from seiko_teleop.server.bus import Bus, query_json, serve_queries
from seiko_teleop.server.live import say
from seiko_teleop.server.messages import ControlState, vector
from seiko_teleop.server.nodes.commands import RECORDING_NAME
from seiko_teleop.server.nodes.fair_lock import FairLock
from seiko_teleop.server.nodes.recorder_session import SessionRecords
from seiko_teleop.server.protocol import PROTOCOL, STATE_RATE_HZ, RecorderStatus, check_protocol, error_reply, ok_reply
from seiko_teleop.server.recording import Recorder, Serve, contact_force_path

DEFAULT_DIR = Path("out/recordings")
LIVE_FLUSH_S = 0.2        # s between flushes of the served live stream (the viewer's latency)
FLUSH_SAMPLES = round(rrd_files.FLUSH_S * STATE_RATE_HZ)   # samples: a file recording's flush at the latest
STOP_DRAIN_S = 10.0        # s a stop waits for the inbox received before it to be logged
WARN_FIRST, WARN_EVERY = 10, 1000   # dropped messages: the first ones reported on stderr, then one in 1000


class BadMessage(ValueError):
    """A bus message the recorder cannot log (its reason names the key)."""


def _finite(v, key: str, size: int, unit: bool = False) -> None:
    x = vector(v)
    if x.shape != (size,) or not np.all(np.isfinite(x)):
        raise BadMessage(f"{key}: expected {size} finite numbers, got {v!r}"[:200])
    if unit and np.linalg.norm(x) < 1e-6:
        raise BadMessage(f"{key}: zero length")


def parse_state(msg, robot=None) -> ControlState:
    """A ``P/control/state`` message parsed with :class:`server.messages.ControlState`, and checked
    where the recording needs more than the model's types: every effector of ``robot`` present,
    its quaternions finite and non-zero, its wrench of its kind's size, ``q_desired`` of length nq
    (a null inside a vector is NaN, the protocol's non-finite). :class:`BadMessage` names the key."""
    if not isinstance(msg, dict):
        raise BadMessage(f"a state message is a JSON object, got {type(msg).__name__}")
    try:
        state = ControlState.model_validate(msg)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise BadMessage(f"{'.'.join(map(str, err['loc'])) or 'message'}: {err['msg']}"[:300]) from None
    for n, e in ({} if robot is None else robot.effectors).items():
        c, eff = state.contacts.get(n), state.effectors.get(n)
        if c is None or eff is None:
            raise BadMessage(f"contacts.{n} or effectors.{n}: missing")
        for which in ("target", "desired"):
            _finite(getattr(eff, f"{which}_quaternion"), f"effectors.{n}.{which}_quaternion", 4, unit=True)
            if len(getattr(eff, which)) != 3:
                raise BadMessage(f"effectors.{n}.{which}: expected 3 numbers")
        if len(c.force_desired) != 3 or (e.kind == "plane") != (c.torque_desired is not None) \
                or (c.torque_desired is not None and len(c.torque_desired) != 3):
            raise BadMessage(f"contacts.{n}: a {e.kind} contact needs a desired force"
                             f"{' and torque' if e.kind == 'plane' else ''} of 3 numbers")
        if np.asarray(c.rotation, dtype=object).shape != (3, 3):
            raise BadMessage(f"contacts.{n}.rotation: expected 3×3 numbers")
    if robot is not None and len(state.q_desired) != robot.model.nq:
        raise BadMessage(f"q_desired: expected {robot.model.nq} numbers, got {len(state.q_desired)}")
    return state


class LiveRecorder:
    """One Recorder fed with state messages (and events, truth) on the recorder node's thread.

    A file recording keeps one robot epoch: it stops taking samples when the robot is reset. With
    ``across_resets`` (the served live stream) a new epoch goes on where the last one stopped: its
    robot times are shifted by :attr:`offset` s so that ``sim_time`` keeps increasing."""

    def __init__(self, recorder: Recorder, name: str, path: Path | None, *, across_resets: bool = False):
        self.recorder, self.name, self.path = recorder, name, path
        self.samples, self.started = 0, time.time()
        self.flushed_samples = 0                      # self.samples at the last flush (RecorderNode)
        self.across_resets = across_resets
        self.epoch, self.offset = None, 0.0
        self._last_t = -1.0                           # s on the recording's timeline
        self.session: int | None = None               # the control session of the first sample: the scenario's
        self.pipeline_time = 0.0                      # s, of the last sample of that session
        self.session_seq = 0                          # the highest session_seq its samples announced
        self.session_ended_at: float | None = None    # robot time s of the first sample of another session
        self.caught_up = False                        # the missing session messages were asked for once

    def log_state(self, msg: dict) -> None:
        """Log one state message; :class:`BadMessage` (nothing logged) when it is malformed."""
        if not isinstance(msg, dict):
            raise BadMessage(f"a state message is a JSON object, got {type(msg).__name__}")
        if msg.get("time") is None:                   # before the robot's first frame
            return
        if isinstance(msg["time"], bool) or not isinstance(msg["time"], int | float) or not np.isfinite(msg["time"]):
            raise BadMessage(f"time: a finite number of seconds or null is required, got {msg['time']!r}")
        state = parse_state(msg, self.recorder.robot)
        measured = {}
        for n, c in state.contacts.items():
            if c.force_measured is not None:
                if len(c.force_measured) != 3:
                    raise BadMessage(f"contacts.{n}.force_measured: expected 3 numbers")
                measured[n] = vector(c.force_measured)
        if msg.get("epoch") != self.epoch:
            if self.epoch is not None and not self.across_resets:
                return                                # a reset: this recording is over
            if self.epoch is not None:
                self.offset = self._last_t + 1.0 / STATE_RATE_HZ - msg["time"]
            self.epoch = msg.get("epoch")
        t = msg["time"] + self.offset
        if t <= self._last_t:
            return
        self._last_t = t
        if self.session is None:
            self.session = state.session
        if state.session == self.session:
            self.pipeline_time, self.session_seq = state.pipeline_time, max(self.session_seq, state.session_seq)
        elif self.session_ended_at is None:           # a restarted control node: a new session, same epoch
            self.session_ended_at = msg["time"]
        self.recorder.log_state(t, state, state.solver.retargeting_ms)
        for name, force in measured.items():
            self.recorder.scalars(contact_force_path(name, "measured"), t, force)
        if state.solver.tick_ms is not None:
            self.recorder.scalars("timing/tick_ms", t, state.solver.tick_ms)
        self.recorder.scalars("timing/pipeline_time", t, state.pipeline_time)   # the session scenario's clock
        self.samples += 1

    def log_truth(self, msg: dict) -> None:
        if msg.get("time") is not None and msg["time"] > 0 and self._last_t >= 0 and msg.get("epoch") == self.epoch:
            self.recorder.scalars("robot/base/truth", msg["time"] + self.offset, msg["base_position"])

    def log_event(self, msg: dict) -> None:
        t = msg["time"] + self.offset if msg.get("time") is not None else max(self._last_t, 0.0)
        self.recorder.text("events", t, msg["text"], msg.get("level", "INFO"))

    def describe(self) -> dict:
        return {"name": self.name, "path": str(self.path) if self.path else None, "samples": self.samples,
                "started": self.started}


class RecorderNode(SessionRecords):
    """Subscribes to the state, truth, events and the control session; starts and stops file
    recordings on request."""

    def __init__(self, bus: Bus, robot, directory: Path = DEFAULT_DIR, *, meshes: bool = True,
                 serve: Serve | None = None):
        self.bus, self.robot, self.keys = bus, robot, bus.keys
        self.directory = Path(directory)
        self.meshes = meshes
        self.active: LiveRecorder | None = None
        self.live: LiveRecorder | None = None
        self.lock = FairLock()                     # a start/stop request is not starved by the logging loop
        self.inbox: deque = deque(maxlen=2000)
        self.finishing: dict[str, threading.Thread] = {}   # stopped recordings given their footer (paths)
        self.bad_messages = 0                      # bus messages dropped as malformed (see _log)
        self.changed = threading.Event()
        self._next_file_flush = 0.0                # time.monotonic() s of the file recording's next flush
        self._running = False                      # run() is logging the inbox
        s = bus.session
        self._subs = [s.declare_subscriber(k, lambda smp, kind=kind: self._queue(kind, smp))
                      for kind, k in (("state", self.keys.control_state), ("truth", self.keys.robot_truth),
                                      ("event", self.keys.control_events))]
        self.pub_status = bus.json_publisher(self.keys.recorder_status)
        self._init_sessions()
        self._servers = [serve_queries(s, self.keys.recorder_request, self._request, "recorder")]
        if serve is not None:
            self.live = LiveRecorder(Recorder(None, robot, world=self._world(), meshes=meshes, recording_name="live",
                                              serve=serve), "live", None, across_resets=True)

    def _queue(self, kind: str, sample) -> None:        # Zenoh callback: copy only
        self.inbox.append((kind, sample.payload.to_bytes()))

    def open_file(self, path: Path, name: str | None = None) -> LiveRecorder:
        """A file recording of the live state to ``path``, or to the first free ``<stem>-<k>.rrd``
        when ``path`` is taken (server/rrd_files.py); the world is asked of the robot node."""
        path = rrd_files.free_path(Path(path))
        name = name if name and name == path.stem else path.stem
        rrd_files.mark_open(path)
        return LiveRecorder(Recorder(path, self.robot, world=self._world(), meshes=self.meshes, recording_name=name,
                                     footer=False), name, path)

    def recover(self) -> list:
        """Finish the recordings a killed recorder left in the directory (server/rrd_files.py)."""
        found = rrd_files.recover(self.directory)
        for path, ok in found:
            say("recorder", f"{path.name}: left unfinished by a recorder that died; "
                + ("finished (every flushed chunk kept)" if ok else "nothing readable in it"))
        return found

    def _world(self) -> list:
        from pydantic import TypeAdapter

        from seiko_teleop.sim.spec import WorldObject
        reply = self.bus.request(self.keys.robot_world, timeout=1.0)
        objs = (reply or {}).get("world", [])
        adapter = TypeAdapter(WorldObject)
        return [adapter.validate_python(o) for o in objs]

    # --- requests -------------------------------------------------------------------------------
    def _request(self, query) -> dict:
        try:
            obj = query_json(query) or {}
        except ValueError as exc:
            return error_reply("", f"not JSON: {exc}")
        if not isinstance(obj, dict):
            return error_reply("", f"a JSON object with an 'action' is required, got {type(obj).__name__}")
        bad = check_protocol(obj)
        if bad is not None:
            return bad
        action = obj.get("action", "status")
        if action == "status":
            return ok_reply("recording", self.status())
        if action == "start":
            return self.start(obj.get("name"))
        if action == "stop":
            return self.stop()
        return error_reply("recording.action", f"unknown action {action!r}; one of start, stop, status")

    def start(self, name: str | None) -> dict:
        if name is not None and not isinstance(name, str):
            return error_reply("recording.name", f"a string matching {RECORDING_NAME} is required, got "
                                                 f"{type(name).__name__} {name!r}"[:200], command="recording")
        name = name or time.strftime("live-%Y%m%d-%H%M%S")
        if not re.fullmatch(RECORDING_NAME, name):
            return error_reply("recording.name", f"must match {RECORDING_NAME} (no newline or other control "
                                                 f"character), got {name!r}"[:200], command="recording")
        name = name.removesuffix(".rrd")
        path = self.directory / f"{name}.rrd"
        with self.lock:
            if self.active is not None:
                return error_reply("recording.action", f"already recording {self.active.name!r}; stop it first",
                                   "refused", "recording")
            self.active = self.open_file(path, name)       # a taken name: <name>-<k>.rrd
        self._publish_status()
        return ok_reply("recording", self.active.describe())

    def stop(self) -> dict:
        """Stop the file recording once the node's loop has logged what it had received before the
        stop (at most :data:`STOP_DRAIN_S` s: a recorder behind a loaded machine's bus would lose the
        end of the session from its ``.rrd`` otherwise), write its scenario, and reply; Rerun's footer
        is added after the reply (:meth:`_add_footer`: seconds per 100 MB), the file listed in the
        status's ``finishing`` meanwhile."""
        if self._running and self.active is not None:
            drained = threading.Event()
            self.inbox.append(("drained", drained))
            drained.wait(STOP_DRAIN_S)
        with self.lock:
            rec, self.active = self.active, None
        if rec is None:
            return error_reply("recording.action", "not recording", "refused", "recording")
        rec.recorder.close()
        scenario = self.write_scenario(rec)
        with self.lock:
            self.finishing[str(rec.path)] = thread = threading.Thread(
                target=self._add_footer, args=(rec.path,), name="footer", daemon=True)
        thread.start()
        self._publish_status()
        return ok_reply("recording", {**rec.describe(), "bytes": rec.path.stat().st_size, "footer": "pending",
                                      **scenario})

    def _add_footer(self, path: Path) -> bool:
        """Give a closed file recording Rerun's footer (it was written without one: see
        :class:`server.recording.Recorder`'s ``footer``), as the recovery of a killed recorder's file
        does; its ``.open`` marker stays until then, so a recorder killed meanwhile leaves it to the
        next one's :meth:`recover`."""
        t0 = time.perf_counter()
        ok = rrd_files.repair(path)
        rrd_files.mark_closed(path)
        if ok:
            say("recorder", f"{path.name}: finished (Rerun's footer added in {time.perf_counter() - t0:.1f} s)")
        else:
            say("recorder", f"{path.name}: Rerun's footer could not be added (rerun rrd merge failed); the file "
                            "is kept as written: every flushed chunk readable, no random-access index")
        with self.lock:
            self.finishing.pop(str(path), None)
        try:
            self._publish_status()
        except zenoh.ZError:
            pass                                       # the node is shutting down
        return ok

    def status(self) -> dict:
        """The ``P/recorder/status`` message (:class:`server.messages.RecorderStatus`)."""
        rec = self.active
        common = {"protocol": PROTOCOL, "bad_messages": self.bad_messages, "finishing": sorted(self.finishing)}
        if rec is None:
            return RecorderStatus(recording=False, **common).to_json()
        return RecorderStatus(recording=True, **rec.describe(), **common).to_json()

    def _publish_status(self) -> None:
        Bus.put_json(self.pub_status, self.status())

    # --- loop -----------------------------------------------------------------------------------
    def _flush_file_if_due(self) -> None:
        """Flush the open file recording (crash safety, server/rrd_files.py) once :data:`FLUSH_S
        <server.rrd_files.FLUSH_S>` s have passed since its last flush or it has logged
        :data:`FLUSH_SAMPLES` samples since then, whichever comes first: at most one flush period
        of samples is ever only in memory, also while the node catches up on a backlog (faster
        than the 50 Hz they were published at)."""
        rec = self.active
        if rec is None:
            return
        if time.monotonic() < self._next_file_flush and rec.samples - rec.flushed_samples < FLUSH_SAMPLES:
            return
        with self.lock:
            if self.active is rec:
                rec.recorder.flush()
                rec.flushed_samples = rec.samples
        self._next_file_flush = time.monotonic() + rrd_files.FLUSH_S

    def _log(self, kind: str, raw: bytes) -> None:
        """Log one bus message into the recordings. A message that cannot be decoded or logged is
        dropped, counted (:attr:`bad_messages`, in the status) and reported on stderr (the first
        :data:`WARN_FIRST`, then one in :data:`WARN_EVERY`); the node keeps running."""
        try:
            msg = json.loads(raw)
            if not isinstance(msg, dict):
                raise BadMessage(f"a JSON object is required, got {type(msg).__name__}")
            with self.lock:
                for rec in (self.active, self.live):
                    if rec is not None:
                        getattr(rec, f"log_{kind}")(msg)
        except Exception as exc:  # noqa: BLE001 - one bad message must not stop the recorder
            self.bad_messages += 1
            if self.bad_messages <= WARN_FIRST or self.bad_messages % WARN_EVERY == 0:
                reason = str(exc) if isinstance(exc, BadMessage) else f"{type(exc).__name__}: {exc}"
                say("recorder", f"warning: {kind} message dropped ({self.bad_messages} so far): {reason}"[:500])

    def run(self, stop: threading.Event) -> None:
        """Log the inbox one message at a time and, between any two messages, do what is due: the
        file recording's flush (:meth:`_flush_file_if_due`), the live stream's, a recording's catch-up
        on its session (:meth:`catch_up`, once) and the status. Draining the whole inbox first let a
        backlog (after a start, or a recorder behind the bus) put every flush off until the inbox
        emptied: seconds of logged samples in memory, lost at a ``kill -9``."""
        next_status = next_flush = 0.0
        self._next_file_flush = time.monotonic() + rrd_files.FLUSH_S
        self._running = True
        while not stop.is_set():
            if self.inbox:
                kind, raw = self.inbox.popleft()
                if kind == "drained":                  # a stop waits for this point (stop())
                    raw.set()
                else:
                    self._log(kind, raw)
            else:
                time.sleep(0.005)
            self._flush_file_if_due()
            if self.live is not None and time.monotonic() >= next_flush:
                next_flush = time.monotonic() + LIVE_FLUSH_S
                with self.lock:
                    self.live.recorder.flush()
            rec = self.active
            if rec is not None and rec.session is not None and not rec.caught_up:
                rec.caught_up = True               # asked once, off this loop (the flushes go on meanwhile)
                threading.Thread(target=self.catch_up, args=(rec,), name="catch-up", daemon=True).start()
            if time.monotonic() >= next_status:
                next_status = time.monotonic() + 1.0
                try:
                    self._publish_status()
                except zenoh.ZError:
                    return
        self._running = False
        with self.lock:
            for rec in (self.active, self.live):
                if rec is not None:
                    rec.recorder.close()
                    if rec.path is not None:
                        self.write_scenario(rec, timeout=1.0)
            active, self.active = self.active, None
            finishing = list(self.finishing.values())
        if active is not None:
            self._add_footer(active.path)
        for thread in finishing:
            thread.join(rrd_files.REPAIR_TIMEOUT_S)


def warm_up(robot, meshes: bool) -> float:
    """Open and close a throwaway recording (Rerun's first stream and the mesh model cost seconds);
    returns the time it took (s). Done before the node announces itself."""
    import tempfile

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        Recorder(Path(tmp) / "warm.rrd", robot, meshes=meshes).close()
    return time.perf_counter() - t0
