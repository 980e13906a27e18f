"""Effector pose targets: one transform gizmo per effector, the retargeted pose and the saturation cue.

The gizmos are world-aligned (their arrows are the world axes, the intuitive frame to push a hand
forward or up); a rotation applied with the rings is composed onto the effector's target orientation
at the start of the drag: ``R_goal = R_gizmo · R_gizmo,startᵀ · R_target,start``. Dragging a free
effector's gizmo sends ``move`` commands (``position``, ``orientation`` xyzw, ``speed``) at most every
``MIN_PERIOD`` s while the drag lasts, and once more at release; the command sender keeps only the
newest pending move per effector. The gizmo of an effector in
contact (enabling, enabled, disabling) is locked: its handles are disabled and it is snapped back
to the contact pose every frame. While nobody drags it, a gizmo follows the control state's
``target`` (after ``HOLD`` s), so every browser shows the same target, also after a reset.

A red line joins target and retargeted (``desired``) pose when the control state flags
``saturated``; the retargeted pose is a small sphere, green normally and red when saturated.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import viser

from seiko_teleop.web.frames import mat_to_wxyz, wxyz_to_xyzw, xyzw_to_mat

MIN_PERIOD = 0.05          # s between two move commands of one drag (≤ 20 Hz)
HOLD = 3.0                 # s after a drag before the gizmo follows the state's target again
LOCK_PHASES = ("enabling", "enabled", "disabling")
OK_RGB = (40, 190, 80)
SATURATED_RGB = (230, 30, 30)


class TargetGizmos:
    def __init__(self, server: viser.ViserServer, effectors: list[str], send, speed: float = 0.1):
        self.server = server
        self.send = send
        self.speed = speed
        self._lock = threading.Lock()
        self.gizmos: dict[str, viser.TransformControlsHandle] = {}
        self._desired: dict[str, viser.SceneNodeHandle] = {}
        self._lines: dict[str, viser.SceneNodeHandle] = {}
        self._dragging: dict[str, bool] = {}
        self._last_user: dict[str, float] = {}
        self._last_sent: dict[str, float] = {}
        self.locked: dict[str, bool] = {}
        self.saturated: dict[str, bool] = {}
        self.moves_sent = 0
        self._target_R: dict[str, np.ndarray] = {}       # latest target orientation from the state
        self._drag_start: dict[str, tuple[np.ndarray, np.ndarray]] = {}   # (R_gizmo, R_target) at start
        for name in effectors:
            g = server.scene.add_transform_controls(f"/targets/{name}", scale=0.2, line_width=3.0,
                                                    depth_test=False, disable_sliders=True, visible=False)
            g.on_update(self._on_update_cb(name))
            self.gizmos[name] = g
            self._desired[name] = server.scene.add_icosphere(f"/desired/{name}", radius=0.02, color=OK_RGB,
                                                             visible=False, cast_shadow=False)
            self._lines[name] = server.scene.add_line_segments(
                f"/saturation/{name}", np.zeros((1, 2, 3), np.float32), SATURATED_RGB, thickness=0.008,
                visible=False)
            self._dragging[name] = False
            self._last_user[name] = -1e9
            self._last_sent[name] = -1e9
            self.locked[name] = False
            self.saturated[name] = False

    # --- user input (viser's event loop): no blocking, only queueing ---------------------------------
    def _on_update_cb(self, name: str):
        # ``async def``: viser awaits it on its event loop, so the phases of one drag arrive in the
        # order the browser sent them (a ``def`` callback runs in a thread pool, out of order).
        async def cb(event: viser.TransformControlsEvent) -> None:
            if event.client is None:
                return
            self.drag_event(name, event.phase, event.target.position, event.target.wxyz)
        return cb

    def drag_event(self, name: str, phase: str, position, wxyz) -> None:
        """One phase (``"start"``, ``"update"``, ``"end"``) of a gizmo drag, pose in the world frame
        (``position`` m, ``wxyz`` viser's quaternion order). Only ``"start"`` begins a drag; an
        ``"update"`` or ``"end"`` outside a drag (a late message after the release) changes nothing."""
        now = time.monotonic()
        R_g = xyzw_to_mat(wxyz_to_xyzw(wxyz))
        with self._lock:
            self._last_user[name] = now
            if phase == "start":
                self._dragging[name] = True
                self._drag_start[name] = (R_g, self._target_R.get(name, np.eye(3)))
            start = self._drag_start.get(name)
            if start is None:                        # not dragging: a late update or a second end
                self._dragging[name] = False
                return
            if phase == "end":
                self._dragging[name] = False
                del self._drag_start[name]
            if self.locked[name]:
                return
            due = phase == "end" or now - self._last_sent[name] >= MIN_PERIOD
            if due:
                self._last_sent[name] = now
        if due:
            R_g0, R_t0 = start
            self._send_move(name, position, R_g @ R_g0.T @ R_t0)

    def _send_move(self, name: str, position, R_goal: np.ndarray | None) -> None:
        self.moves_sent += 1
        cmd = {"type": "move", "effector": name, "position": [float(x) for x in position], "speed": float(self.speed)}
        if R_goal is not None:
            cmd["orientation"] = [float(x) for x in wxyz_to_xyzw(mat_to_wxyz(R_goal))]
        self.send(cmd, coalesce=f"move/{name}")

    def move_to(self, name: str, position, orientation_xyzw=None) -> bool:
        """The deterministic path (GUI number inputs): place the gizmo and send the move
        (keeping the current target orientation unless ``orientation_xyzw`` is given)."""
        g = self.gizmos[name]
        with self._lock:
            if self.locked[name]:
                return False
            self._last_user[name] = time.monotonic()
            R = xyzw_to_mat(orientation_xyzw) if orientation_xyzw is not None else self._target_R.get(name)
        g.position = np.asarray(position, float)
        self._send_move(name, g.position, R)
        return True

    # --- per frame (UI loop) -----------------------------------------------------------------------
    def update(self, state: dict | None) -> None:
        effectors = (state or {}).get("effectors") or {}
        contacts = (state or {}).get("contacts") or {}
        now = time.monotonic()
        for name, g in self.gizmos.items():
            e = effectors.get(name)
            if not e or e.get("target") is None:
                g.visible = False
                self._desired[name].visible = False
                self._lines[name].visible = False
                continue
            phase = (contacts.get(name) or {}).get("phase", "disabled")
            locked = phase in LOCK_PHASES
            with self._lock:
                changed = locked != self.locked[name]
                self.locked[name] = locked
                follow = locked or (not self._dragging[name] and now - self._last_user[name] > HOLD)
            if changed:
                g.disable_axes = locked
                g.disable_rotations = locked
                g.opacity = 0.35 if locked else 1.0
            target = np.asarray(e["target"], float)
            tq = e.get("target_quaternion")
            if tq is not None and len(tq) == 4 and np.all(np.isfinite(tq)):
                with self._lock:
                    self._target_R[name] = xyzw_to_mat(tq)
            if follow:
                if not np.allclose(g.position, target, atol=1e-4):
                    g.position = target
                if not np.allclose(g.wxyz, (1.0, 0.0, 0.0, 0.0), atol=1e-6):
                    g.wxyz = (1.0, 0.0, 0.0, 0.0)           # world-aligned at rest
            g.visible = True
            desired = e.get("desired")
            sat = bool(e.get("saturated"))
            marker, line = self._desired[name], self._lines[name]
            if desired is not None:
                d = np.asarray(desired, float)
                marker.position = d
                marker.visible = True
                rgb = SATURATED_RGB if sat else OK_RGB
                if tuple(marker.color) != rgb:
                    marker.color = rgb
                if sat:
                    line.points = np.array([[target, d]], np.float32)
                line.visible = sat
            else:
                marker.visible = False
                line.visible = False
            self.saturated[name] = sat              # last: a reader of the flag sees the drawn line
