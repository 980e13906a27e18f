"""The checks of a scenario that need the robot and the timeline (:func:`check_scenario`), the robot
facts they read (:class:`RobotInfo`), and the error every scenario check raises
(:class:`ScenarioError`). The file format itself, its parsing and loading are :mod:`server.scenario`.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from seiko_teleop.controller.robot import RobotConfigError, load_robot
from seiko_teleop.controller.robot_config import read_config, shipped
from seiko_teleop.server.command_bounds import CommandBounds, check_bounds
from seiko_teleop.server.messages import EffectorInfo

if TYPE_CHECKING:
    from seiko_teleop.server.scenario import Scenario


class ScenarioError(ValueError):
    """A scenario was refused. ``errors`` lists ``(field, message)``; ``str()`` gives one line each."""

    def __init__(self, errors: list[tuple[str, str]], source: str | None = None):
        self.errors = errors
        self.source = source
        super().__init__("\n".join(f"{f}: {m}" if f else m for f, m in errors))


# --- robot facts the checks need (read from the robot config, no model loading) -----------------
@dataclass(frozen=True)
class RobotInfo:
    """What validation needs from a robot config: effectors, the command speed limits (``max_speed``
    m/s, ``max_angular_speed`` rad/s, the config's ``commands.max_velocity``) and the joints' limits
    (:attr:`joint_limits`, which loads the robot model on first use)."""

    name: str
    effectors: dict[str, EffectorInfo]
    max_speed: float
    max_angular_speed: float
    config: Path | None = field(default=None, compare=False, repr=False)      # the TOML the joints load from
    joints: dict[str, tuple[float, float]] | None = field(default=None, compare=False, repr=False)
    limits: CommandBounds | None = field(default=None, compare=False, repr=False)   # see :attr:`bounds`

    @classmethod
    def from_config(cls, name: str) -> RobotInfo:
        """From a robot config file or shipped name, read once (:func:`controller.robot_config.read_config`)
        without building the model."""
        try:
            cfg = read_config(name)
        except FileNotFoundError:
            raise ScenarioError([("robot", f"unknown robot {name!r} (shipped: {', '.join(shipped())})")]) from None
        except RobotConfigError as exc:
            raise ScenarioError([("robot", f"robot config {name!r}: {exc}")]) from None
        effs = {n: EffectorInfo.of(e) for n, e in cfg.effectors.items()}
        vmax = cfg.commands.max_velocity
        return cls(cfg.name, effs, float(vmax[0]), float(vmax[1]), config=cfg.path)

    @classmethod
    def from_robot(cls, robot) -> RobotInfo:
        """From a loaded :class:`controller.robot.Robot`."""
        effs = {n: EffectorInfo.of(e) for n, e in robot.effectors.items()}
        return cls(robot.name, effs, float(robot.commands.max_velocity[0]), float(robot.commands.max_velocity[1]),
                   joints=_joint_limits(robot), limits=CommandBounds.from_robot(robot))

    @cached_property
    def bounds(self) -> CommandBounds:
        """The command value bounds from the robot's numbers (:mod:`server.command_bounds`; loads the
        robot model on first use when built from a config). Raises :class:`ScenarioError` on
        ``robot`` if the model cannot be loaded."""
        if self.limits is not None:
            return self.limits
        return self._from_model("command bounds")[1]

    @cached_property
    def joint_limits(self) -> dict[str, tuple[float, float]]:
        """rad, ``joint name: (lower, upper)``: the robot's ``position_lower``/``position_upper`` (URDF
        limits less the config's margins). Raises :class:`ScenarioError` on ``robot`` if the model
        cannot be loaded."""
        if self.joints is not None:
            return self.joints
        return dict(self._from_model("joint limits")[0])   # a copy of the cached one

    def _from_model(self, what: str) -> tuple:
        """``(joint limits, command bounds)`` of the robot model of ``config`` (cached per file
        version). Raises :class:`ScenarioError` on ``robot`` naming ``what`` is unknown or why the
        model cannot be loaded."""
        if self.config is None:
            raise ScenarioError([("robot", f"no {what} known for robot {self.name!r}")])
        path = self.config.resolve()
        try:
            return _config_robot(str(path), path.stat().st_mtime_ns)
        except (RobotConfigError, OSError, KeyError) as exc:
            raise ScenarioError([("robot", f"cannot load the robot model of {str(self.config)!r}: {exc}")]) from None


def _joint_limits(robot) -> dict[str, tuple[float, float]]:
    return {n: (float(lo), float(hi)) for n, lo, hi in zip(robot.joint_names, robot.position_lower,
                                                            robot.position_upper, strict=True)}


@lru_cache(maxsize=8)
def _config_robot(path: str, mtime_ns: int) -> tuple[dict[str, tuple[float, float]], CommandBounds]:
    robot = load_robot(path)
    return _joint_limits(robot), CommandBounds.from_robot(robot)



# --- checks -------------------------------------------------------------------------------------
def check_scenario(scn: Scenario, info: RobotInfo) -> list[tuple[str, str]]:
    """Checks that need the robot and the timeline; returns ``(field, message)`` pairs (empty: valid)."""
    errors: list[tuple[str, str]] = []
    effs = info.effectors
    known = ", ".join(effs)

    def effector(name: str, field: str) -> bool:
        if name not in effs:
            errors.append((field, f"unknown effector {name!r}; known: {known}"))
            return False
        return True

    init = scn.initial
    for j, name in enumerate(init.contacts):
        effector(name, f"initial.contacts[{j}]")
    if len(set(init.contacts)) != len(init.contacts):
        errors.append(("initial.contacts", "an effector is listed twice"))
    if not any(effs[n].support for n in init.contacts if n in effs):
        supports = ", ".join(n for n, e in effs.items() if e.support)
        errors.append(("initial.contacts", f"no support contact enabled (one of {supports}): the robot cannot stand"))
    for name in init.normals:
        if effector(name, f"initial.normals.{name}"):
            if effs[name].kind != "point":
                errors.append((f"initial.normals.{name}", f"{name} is a plane contact: its normal is its frame z"))
            elif name not in init.contacts:
                errors.append((f"initial.normals.{name}", f"{name} is not in initial.contacts"))
            else:
                errors += [(f"initial.normals.{name}", m) for _, m, _ in
                           check_bounds("contact", _Normal(init.normals[name]), None, {})]
    if init.joints:
        try:
            limits = info.joint_limits
        except ScenarioError as exc:
            errors += exc.errors
            limits = None
        for name, angle in init.joints.items() if limits is not None else ():
            if name not in limits:
                close = difflib.get_close_matches(name, limits, n=1, cutoff=0.75)
                hint = (f"; did you mean {close[0]!r}?" if close
                        else f" ({len(limits)} joints, e.g. {next(iter(limits))!r})")
                errors.append((f"initial.joints.{name}", f"unknown joint {name!r}{hint}"))
            elif not limits[name][0] <= angle <= limits[name][1]:
                lo, hi = limits[name]
                errors.append((f"initial.joints.{name}", f"{angle} rad is outside {name}'s limits "
                                                         f"[{lo:.3f}, {hi:.3f}] rad"))
    if scn.model_error is not None and scn.model_error.payload is not None:
        effector(scn.model_error.payload.effector, "model_error.payload.effector")

    enabled = set(init.contacts)     # requested contact states, simulated in time order
    for i, ev in scn.timeline():
        where = f"events[{i}]"
        if ev.at > scn.duration + 1e-12:
            errors.append((f"{where}.at", f"{ev.at} s is after the end of the scenario (duration {scn.duration} s)"))
        errors += [(f"{where}.{f}", m) for f, m, _ in check_action(ev.kind, ev.action, info, enabled,
                                                                    f" at t = {ev.at} s")]
        if ev.kind == "contact" and ev.action.effector in effs:
            (enabled.add if ev.action.enabled else enabled.discard)(ev.action.effector)
    return errors


def check_action(kind: str, a, info: RobotInfo, enabled: set[str], when: str = "") -> list[tuple[str, str, bool]]:
    """The robot rules for one action (a scenario event's or a live command's) given the effectors in
    contact (``enabled``). Returns ``(field, message, refused)`` triples, ``field`` relative to the
    action (``push.normal_force``); ``refused`` is True when the error is a conflict with the contact
    state (the same action could pass in another state), False when no state would allow it.
    ``when`` is appended to the state messages (`` at t = 2.0 s`` in a scenario)."""
    errors: list[tuple[str, str, bool]] = []
    effs = info.effectors

    def effector(name: str, field: str) -> bool:
        if name not in effs:
            errors.append((field, f"unknown effector {name!r}; known: {', '.join(effs)}", False))
            return False
        return True

    if kind in ("move", "velocity") and effector(a.effector, f"{kind}.effector"):
        if a.effector in enabled:
            errors.append((f"{kind}.effector", f"{a.effector} is in contact{when}; disable it before moving it",
                           True))
        speed, turn = ((a.speed, a.angular_speed) if kind == "move"
                       else (float(np.linalg.norm(a.linear)), float(np.linalg.norm(a.angular))))
        if speed > info.max_speed + 1e-12:
            key = "speed" if kind == "move" else "linear"
            errors.append((f"{kind}.{key}", f"{speed} m/s is above the limit {info.max_speed} m/s", False))
        if turn > info.max_angular_speed + 1e-12:
            key = "angular_speed" if kind == "move" else "angular"
            errors.append((f"{kind}.{key}", f"{turn} rad/s is above the limit {info.max_angular_speed} rad/s", False))
    elif kind == "contact" and effector(a.effector, "contact.effector"):
        if a.normal is not None and effs[a.effector].kind != "point":
            errors.append(("contact.normal", f"{a.effector} is a plane contact: its normal is its frame z", False))
    elif kind == "push" and effector(a.effector, "push.effector") and a.normal_force is not None:
        if a.effector not in enabled:
            errors.append(("push.effector", f"{a.effector} is not an enabled contact{when} (enable it first)", True))
        lo, hi = effs[a.effector].normal_force
        if not lo <= a.normal_force <= hi:
            errors.append(("push.normal_force", f"{a.normal_force} N is outside {a.effector}'s bounds [{lo}, {hi}] N",
                           False))
    elif kind == "override_force":
        for name in a:
            if effector(name, f"override_force.{name}") and name not in enabled:
                errors.append((f"override_force.{name}", f"{name} is not in contact{when}", True))
    if kind in ("move", "contact", "override_force", "disturbance"):
        try:
            bounds = info.bounds
        except ScenarioError as exc:
            return errors + [(f, m, False) for f, m in exc.errors]
        errors += check_bounds(kind, a, bounds, {n: e.normal_force for n, e in effs.items()})
    return errors


@dataclass(frozen=True)
class _Normal:
    """An initial contact normal as the ``contact`` action the bound checks read."""

    normal: tuple[float, float, float]
