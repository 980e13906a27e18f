"""GUI panels that send commands: contacts, targets, control (mode, disturbance, reset, recording).

All handles are created on ``server.gui`` (shared by every browser), never per client. Callbacks
run in viser's thread pool: they only build a command and hand it to ``send`` (the bus client's
queue). Callbacks fired by the UI loop's own value assignments (``event.client is None``) are
ignored, so mirroring the bus state into a widget never sends a command.
"""

from __future__ import annotations

import html
import time

import numpy as np
import viser

from seiko_teleop.server.messages import RecorderStatus
from seiko_teleop.web.robot_model import RobotView
from seiko_teleop.web.targets import TargetGizmos

MIRROR_GRACE = 2.0     # s after a user's choice before a widget mirrors the bus state again
DEFAULT_SCENARIO = "(current robot, no scenario)"
PHASE_LABELS = {
    "disabled": "⚪ disabled (free)",
    "enabling": "🟡 enabling: load ramping up",
    "enabled": "🟢 enabled",
    "disabling": "🟠 disabling: load ramping down",
}


def _user(event) -> bool:
    """True for an event caused by a browser, False for the server's own assignment."""
    return getattr(event, "client", None) is not None


def _fmt(v, unit: str = "", nd: int = 0) -> str:
    return "—" if v is None else f"{v:.{nd}f}{unit}"


def phase_html(name: str, c: dict | None) -> str:
    """One contact's phase and normal forces (``data-effector`` / ``data-phase`` for tests)."""
    if c is None:
        return (f'<div data-effector="{name}" data-phase="unknown" style="font-size:0.85em;color:#888">'
                f"{name}: waiting for the control state</div>")
    phase = c.get("phase") or ("enabled" if c.get("enabled") else "disabled")
    fd, fm = c.get("force_desired"), c.get("force_measured")
    push = c.get("push_force")
    lines = [f"<b>{html.escape(PHASE_LABELS.get(phase, str(phase)))}</b>",
             f"fz desired {_fmt(fd[2] if fd else None, ' N')} · measured {_fmt(fm[2] if fm else None, ' N')}"]
    if push is not None:
        lines.append(f"pushing toward {push:.0f} N")
    return (f'<div data-effector="{name}" data-phase="{html.escape(str(phase))}" '
            f'style="font-size:0.85em;line-height:1.5;padding:0 0 0.3em 0">' + "<br>".join(lines) + "</div>")


class ContactPanel:
    """Per effector: its phase, enable / disable, the surface normal (hands) and pushing mode."""

    def __init__(self, server: viser.ViserServer, robot: RobotView, send):
        self.send = send
        self.phase_md: dict[str, viser.GuiHtmlHandle] = {}
        self.enable: dict[str, viser.GuiButtonHandle] = {}
        self.disable: dict[str, viser.GuiButtonHandle] = {}
        self.normal: dict[str, viser.GuiVector3Handle] = {}
        self.push: dict[str, viser.GuiSliderHandle] = {}
        self.stop_push: dict[str, viser.GuiButtonHandle] = {}
        self._push_user_time: dict[str, float] = {}
        gui = server.gui
        with gui.add_folder("Contacts", expand_by_default=True):
            for name, eff in robot.effectors.items():
                label = name.replace("_", " ")      # labels name the effector: unique on the page
                with gui.add_folder(label, expand_by_default=eff.kind == "point"):
                    self.phase_md[name] = gui.add_html(phase_html(name, None))
                    self.enable[name] = gui.add_button(f"Enable {label} contact", color="green",
                                                       hint="freeze the effector where it is and ramp its load up")
                    self.disable[name] = gui.add_button(f"Disable {label} contact", color="gray",
                                                        hint="ramp its load down, then free it")
                    if eff.kind == "point":
                        self.normal[name] = gui.add_vector3(
                            f"{label} normal", initial_value=(0.0, 0.0, 0.0), min=(-1.0, -1.0, -1.0),
                            max=(1.0, 1.0, 1.0), step=0.1,
                            hint="surface normal toward the robot, world frame; 0 0 0 lets the controller choose")
                    self.push[name] = gui.add_slider(
                        f"{label} push (N)", min=float(eff.normal_force[0]), max=float(eff.normal_force[1]), step=1.0,
                        initial_value=float(eff.normal_force[0]),
                        hint="pushing mode: drive the normal force toward this value (enabled contacts)")
                    self.stop_push[name] = gui.add_button(f"Stop {label} pushing", color="gray")
                    self._wire(name)

    def _wire(self, name: str) -> None:
        @self.enable[name].on_click
        def _(event) -> None:
            cmd = {"type": "contact", "effector": name, "enabled": True}
            if name in self.normal:
                n = np.asarray(self.normal[name].value, float)
                if np.linalg.norm(n) > 1e-6:
                    cmd["normal"] = [float(x) for x in n / np.linalg.norm(n)]
            self.send(cmd)

        @self.disable[name].on_click
        def _(event) -> None:
            self.send({"type": "contact", "effector": name, "enabled": False})

        @self.push[name].on_update
        def _(event) -> None:
            if _user(event):
                self._push_user_time[name] = time.monotonic()
                self.send({"type": "push", "effector": name, "normal_force": float(event.target.value)},
                          coalesce=f"push/{name}")

        @self.stop_push[name].on_click
        def _(event) -> None:
            self.send({"type": "push", "effector": name, "normal_force": None}, coalesce=f"push/{name}")

    def update(self, state: dict | None) -> None:
        contacts = (state or {}).get("contacts") or {}
        for name, md in self.phase_md.items():
            c = contacts.get(name)
            text = phase_html(name, c)
            if md.content != text:
                md.content = text
            push = (c or {}).get("push_force")
            recent = time.monotonic() - self._push_user_time.get(name, -1e9) < MIRROR_GRACE
            if isinstance(push, int | float) and not recent and abs(self.push[name].value - push) > 0.5:
                self.push[name].value = float(push)      # another browser or the HTTP API set it
            phase = (c or {}).get("phase", "disabled")
            self.enable[name].disabled = phase in ("enabling", "enabled")
            self.disable[name].disabled = phase in ("disabled", "disabling")


class TargetPanel:
    """Target speed, the ghost toggle and the deterministic target input (number fields + Move)."""

    def __init__(self, server: viser.ViserServer, robot: RobotView, targets: TargetGizmos):
        self.targets = targets
        gui = server.gui
        vmax = float(robot.max_speed)
        with gui.add_folder("Targets", expand_by_default=True):
            gui.add_markdown("Drag a free effector's gizmo to move its target. Locked (faded) while in contact. "
                             "Red line: target saturated (retargeted pose apart).")
            self.speed = gui.add_slider("Speed (m/s)", min=0.01, max=vmax, step=0.01,
                                        initial_value=min(0.1, vmax))
            self.show_ghost = gui.add_checkbox("Show retargeted ghost", initial_value=True)
            self.effector = gui.add_dropdown("Effector", options=tuple(robot.effectors), initial_value="left_hand"
                                             if "left_hand" in robot.effectors else next(iter(robot.effectors)))
            self.position = gui.add_vector3("Target position (m)", initial_value=(0.0, 0.0, 0.0), step=0.01)
            self.load = gui.add_button("Load current target", color="gray")
            self.move = gui.add_button("Move target", color="blue")
            self.md = gui.add_markdown("")
        self._state: dict | None = None

        @self.speed.on_update
        def _(event) -> None:
            self.targets.speed = float(event.target.value)

        @self.load.on_click
        def _(event) -> None:
            self._load_current()

        @self.effector.on_update
        def _(event) -> None:
            if _user(event):
                self._load_current()

        @self.move.on_click
        def _(event) -> None:
            name = self.effector.value
            if not self.targets.move_to(name, self.position.value):
                self.md.content = f"{name} is in contact: its target is locked"
            else:
                self.md.content = f"move {name} → {tuple(round(x, 3) for x in self.position.value)}"

    def _load_current(self) -> None:
        e = ((self._state or {}).get("effectors") or {}).get(self.effector.value) or {}
        if e.get("target") is not None:
            self.position.value = tuple(round(float(x), 4) for x in e["target"])

    def update(self, state: dict | None) -> None:
        first = self._state is None and state is not None
        self._state = state
        if first:
            self._load_current()


class ControlPanel:
    """Controller mode, a torso push, scenario + reset, and recording start / stop. ``modes`` and
    ``scenarios``: what the control node accepts (``P/control/info``)."""

    def __init__(self, server: viser.ViserServer, send, scenarios: list[str], modes: list[str]):
        self.send = send
        self.modes = tuple(modes)
        gui = server.gui
        with gui.add_folder("Control", expand_by_default=True):
            self.mode = gui.add_dropdown("Controller", options=self.modes,
                                         initial_value="seiko" if "seiko" in self.modes else self.modes[0])
            with gui.add_folder("Disturbance", expand_by_default=False):
                self.body = gui.add_text("Body", initial_value="torso")
                self.force = gui.add_vector3("Force (N, world)", initial_value=(40.0, 0.0, 0.0), step=1.0)
                self.duration = gui.add_number("Duration (s)", initial_value=0.2, min=0.01, max=5.0, step=0.01)
                self.push_torso = gui.add_button("Push torso", color="orange")
            with gui.add_folder("Scenario", expand_by_default=False):
                self.scenario = gui.add_dropdown("Scenario", options=(DEFAULT_SCENARIO, *scenarios),
                                                 initial_value=DEFAULT_SCENARIO)
                self.reset = gui.add_button("Reset", color="red", hint="restart the robot and the control stack")
            with gui.add_folder("Recording", expand_by_default=False):
                self.rec_name = gui.add_text("Name (optional)", initial_value="")
                self.rec_start = gui.add_button("Start recording", color="green")
                self.rec_stop = gui.add_button("Stop recording", color="gray")
                self.rec_md = gui.add_markdown("not recording")

        self._mode_user_time = -1e9

        @self.mode.on_update
        def _(event) -> None:
            if _user(event):
                self._mode_user_time = time.monotonic()
                self.send({"type": "controller", "mode": event.target.value}, coalesce="controller")

        @self.push_torso.on_click
        def _(event) -> None:
            self.send({"type": "disturbance", "body": self.body.value.strip() or "torso",
                       "force": [float(x) for x in self.force.value], "torque": [0.0, 0.0, 0.0],
                       "duration": float(self.duration.value)})

        @self.reset.on_click
        def _(event) -> None:
            cmd = {"type": "reset"}
            if self.scenario.value != DEFAULT_SCENARIO:
                cmd["scenario"] = self.scenario.value
            self.send(cmd)

        @self.rec_start.on_click
        def _(event) -> None:
            cmd = {"type": "recording", "action": "start"}
            if self.rec_name.value.strip():
                cmd["name"] = self.rec_name.value.strip()
            self.send(cmd)

        @self.rec_stop.on_click
        def _(event) -> None:
            self.send({"type": "recording", "action": "stop"})

    def update(self, state: dict | None) -> None:
        if state is None:
            return
        mode = state.get("mode")
        recent = time.monotonic() - self._mode_user_time < MIRROR_GRACE
        if mode in self.modes and self.mode.value != mode and not recent:
            self.mode.value = mode          # mirrored; the callback ignores server-side assignments
        rec = recording_status(state.get("recording"))
        active = rec is not None and rec.recording
        text = f"🔴 recording to `{rec.path or rec.name}`" if active else "not recording"
        if self.rec_md.content != text:
            self.rec_md.content = text
        self.rec_start.disabled = active
        self.rec_stop.disabled = not active


def recording_status(rec) -> RecorderStatus | None:
    """The control state's ``recording`` field parsed (:class:`server.messages.RecorderStatus`): None
    when no recorder publishes or the field does not parse."""
    if rec is None:
        return None
    try:
        return RecorderStatus.model_validate(rec)
    except ValueError:
        return None
    return str(rec)
