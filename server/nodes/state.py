"""The control state message ``P/control/state`` (JSON, 50 Hz and after every accepted command).

:func:`snapshot` copies what the message needs out of a :class:`controller.pipeline.ControlPipeline`
(numpy copies only, called under the control node's lock, ≈ 50 µs); :func:`message` turns a
snapshot into the JSON-ready dict outside the lock. Units: N, N·m, m, rad, s, ms; contact forces in
the contact frame (sole frame for feet, the world-fixed contact frame ``rotation`` for hands);
positions in the world frame; quaternions ``xyzw``.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from seiko_teleop.controller.contacts import center_of_pressure
from seiko_teleop.server.messages import DesiredState
from seiko_teleop.server.protocol import PROTOCOL
from seiko_teleop.server.rotations import matrices_to_xyzw

STATS_WINDOW = 30000        # ticks kept for the timing statistics (60 s at 500 Hz)
SATURATION_M = 0.01         # target–desired distance above which an effector is reported saturated


def _cop(w: list) -> list | None:
    """:func:`controller.contacts.center_of_pressure` (m, sole frame) as JSON: None when unloaded."""
    c = center_of_pressure(np.asarray(w, float))
    return None if np.isnan(c[0]) else c.tolist()


def snapshot(pipeline, measured: np.ndarray | None, joints: np.ndarray | None, torques: np.ndarray | None,
             imu: np.ndarray | None) -> dict:
    """Copies of the pipeline's desired state and the measured wrenches (``measured``: the stacked
    contact-frame wrench, robot effector order, or None before the first sensor frame)."""
    rt, robot = pipeline.retargeter, pipeline.robot
    contacts, effectors = {}, {}
    slices = robot.wrench_slices()
    for name, e in robot.effectors.items():
        s = rt.contacts[name]
        target, desired = rt.target_pose(name), rt.effector_pose(name)
        # the frame the forces are expressed in, in the world: a point contact's own frame, the sole
        # (of the desired posture) for a plane contact, whose ContactState rotation is unused
        frame = s.rotation if e.kind == "point" else desired.rotation
        contacts[name] = {"kind": e.kind, "phase": s.phase.value, "enabled": bool(s.in_contact),
                          "desired": rt.desired_wrench(name).copy(),
                          "measured": None if measured is None else measured[slices[name]].copy(),
                          "push_force": s.push_force,
                          "override": None if name not in rt.overrides else rt.overrides[name].copy(),
                          "rotation": np.array(frame)}
        effectors[name] = {"target": target.translation.copy(), "target_R": target.rotation.copy(),
                           "desired": desired.translation.copy(), "desired_R": desired.rotation.copy()}
    return {"contacts": contacts, "effectors": effectors, "q_desired": rt.state.q.copy(),
            "command": np.array(pipeline.command), "joints": None if joints is None else joints.copy(),
            "torques": None if torques is None else torques.copy(), "imu": None if imu is None else imu.copy(),
            "effort": robot.effort_limit, "mode": pipeline.mode}


def message(snap: dict, **extra) -> dict:
    """The JSON-ready state: the snapshot's contacts and effectors plus ``extra`` top-level keys
    (``time``, ``robot_link``, ``solver``, ``recording``… supplied by the control node).

    Vectors go out with ``tolist()`` (≈ 0.1 ms for the whole message, held with the GIL);
    :func:`server.protocol.dumps` turns any non-finite number into null."""
    contacts = {}
    for name, c in snap["contacts"].items():
        d, m = c["desired"].tolist(), c["measured"]
        m = None if m is None else m.tolist()
        entry = {"phase": c["phase"], "enabled": c["enabled"], "force_desired": d[:3],
                 "force_measured": None if m is None else m[:3]}
        if c["kind"] == "plane":
            entry.update(torque_desired=d[3:6], torque_measured=None if m is None else m[3:6],
                         cop_desired=_cop(d), cop_measured=None if m is None else _cop(m))
        entry.update(push_force=c["push_force"],
                     override_force=None if c["override"] is None else c["override"].tolist(),
                     rotation=c["rotation"].tolist())
        contacts[name] = entry
    effectors = {}
    quats = matrices_to_xyzw([R for e in snap["effectors"].values() for R in (e["target_R"], e["desired_R"])]).tolist()
    for k, (name, e) in enumerate(snap["effectors"].items()):
        t, p = e["target"].tolist(), e["desired"].tolist()
        gap = math.dist(t, p)
        effectors[name] = {"target": t, "target_quaternion": quats[2 * k], "desired": p,
                           "desired_quaternion": quats[2 * k + 1], "tracking_error": gap,
                           "saturated": gap > SATURATION_M}
    torques = snap["torques"]
    out = {"protocol": PROTOCOL, "mode": snap["mode"], **{k: v for k, v in extra.items() if k != "solver"},
           "contacts": contacts, "effectors": effectors, "q_desired": snap["q_desired"].tolist(),
           "joint_command": snap["command"].tolist(),
           "joints_measured": None if snap["joints"] is None else snap["joints"].tolist(),
           "imu_quaternion": None if snap["imu"] is None else snap["imu"].tolist(),
           "torque_ratio": None if torques is None else (np.abs(torques) / snap["effort"]).tolist()}
    if "solver" in extra:
        out["solver"] = extra["solver"]
    return out


def desired_state(pipeline) -> DesiredState:
    """The desired side of the state message of a :class:`controller.pipeline.ControlPipeline`, typed
    (what the lockstep runner records, as the recorder node does from ``P/control/state``)."""
    msg = message(snapshot(pipeline, None, None, None, None))
    return DesiredState.model_validate({k: msg[k] for k in DesiredState.model_fields})


class RollingWindow:
    """The last ``size`` rows of named per-tick values (a ring buffer): ``add(*values)`` in the
    order of ``names``; each name is also an attribute, the ring's column (unordered)."""

    def __init__(self, size: int, names: tuple[str, ...]):
        self.size, self.names = size, names
        self.data = np.zeros((len(names), size))
        self.n = 0                               # values added so far (the ring keeps the last size)
        for i, name in enumerate(names):
            setattr(self, name, self.data[i])

    def add(self, *values: float) -> None:
        self.data[:, self.n % self.size] = values
        self.n += 1

    def window(self, last: int | None = None) -> np.ndarray:
        """The last ``last`` rows (default and at most: the ring), oldest first, shape (names, m)."""
        m = min(self.n, self.size if last is None else min(last, self.size))
        return self.data[:, np.arange(self.n - m, self.n) % self.size]


class Timing(RollingWindow):
    """Rolling per-tick timings (ms) and counters of the control loop: ``tick`` (the session's
    tick), ``loop`` (frame received → command published), ``retargeting``."""

    def __init__(self, dt: float):
        super().__init__(STATS_WINDOW, ("tick", "loop", "retargeting"))
        self.dt_ms = dt * 1e3
        self.misses = 0
        self.arrivals: deque = deque(maxlen=501)

    def add(self, tick_ms: float, loop_ms: float, retargeting_ms: float) -> None:
        super().add(tick_ms, loop_ms, retargeting_ms)
        if loop_ms > self.dt_ms:
            self.misses += 1

    def summary(self, last: int | None = None) -> dict:
        """Percentiles (ms) over the last ``last`` ticks (default: the whole window, 60 s; a larger
        ``last`` is capped to the window, :data:`STATS_WINDOW` ticks, since older ticks are
        overwritten). ``tick``: ``ControlPipeline.tick``; ``retargeting``: ``Retargeter.step``
        inside it; ``controller``: the rest of the tick (estimation and the controller QP); ``loop``:
        frame received → command sent. Raises ValueError naming ``last`` when it is not ≥ 1."""
        if last is not None and (isinstance(last, bool) or not isinstance(last, int) or last < 1):
            raise ValueError(f"last: a number of ticks ≥ 1 is required, got {last!r}")
        t, lp, r = self.window(last)
        m = t.size
        if m == 0:
            return {"ticks": 0}
        span = self.arrivals[-1] - self.arrivals[0] if len(self.arrivals) > 1 else 0.0
        out = {"ticks": self.n, "deadline_misses": self.misses, "window": m,
               "window_misses": int(np.count_nonzero(lp > self.dt_ms)),
               "tick_hz": (len(self.arrivals) - 1) / span if span > 0 else None}
        for name, x in (("tick", t), ("loop", lp), ("retargeting", r), ("controller", t - r)):
            out.update({f"{name}_ms_p50": float(np.median(x)), f"{name}_ms_p99": float(np.percentile(x, 99)),
                        f"{name}_ms_max": float(x.max())})
        return out
