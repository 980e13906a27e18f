"""Contact switching and pushing mode (supplement §E): the per-contact state machine.

Phases: ``DISABLED`` → (enable) ``ENABLING`` (the normal-force lower bound ratchets up behind the
force the QP puts on the contact, up to the configured minimum) → ``ENABLED`` → (disable)
``DISABLING`` (wrench weight set high, target zero, lower bound 0; the force ramps down at the rate
limit) → ``DISABLED`` once the normal force is below ``dt × force_rate``. An enable request during
``DISABLING`` cancels the unloading: the contact, still at its frozen pose, goes back to ``ENABLING``
and its load ramps up again (the reference implementation refuses the request instead, which leaves
an operator no way out of an unloading the robot cannot finish).

A request that would leave no support contact (an effector with ``support = true``) enabled and
not disabling is refused.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from seiko_teleop.controller.errors import CommandError
from seiko_teleop.controller.robot import EffectorConfig, Robot


class Phase(enum.Enum):
    DISABLED = "disabled"
    ENABLING = "enabling"
    ENABLED = "enabled"
    DISABLING = "disabling"


@dataclass
class ContactState:
    """Switching state of one effector."""

    config: EffectorConfig
    phase: Phase = Phase.DISABLED
    f_min: float = 0.0                     # N, current lower bound of the normal force
    push_force: float | None = None        # N, commanded normal force in pushing mode
    push_target: np.ndarray | None = None  # wrench target tracked in pushing mode
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # contact frame (point contacts)
    #: read-only weight vectors (disabling, push, enabled) and the zero target, computed once from ``config``
    _vectors: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        c = self.config
        shape = np.asarray(c.wrench_weight_shape, float)
        vectors = (c.wrench_weight_disabling * shape, np.full(c.size, c.wrench_weight_push),
                   c.wrench_weight_enabled * shape, np.zeros(c.size))
        for v in vectors:
            v.flags.writeable = False
        self._vectors = vectors

    def snapshot(self) -> tuple:
        """The mutable switching state, for :meth:`restore` after a failed tick."""
        target = None if self.push_target is None else self.push_target.copy()
        return (self.phase, self.f_min, self.push_force, target)

    def restore(self, snap: tuple) -> None:
        self.phase, self.f_min, self.push_force, self.push_target = snap

    @property
    def in_contact(self) -> bool:
        """True while the contact is part of the problem (transmits a wrench)."""
        return self.phase is not Phase.DISABLED

    @property
    def f_max(self) -> float:
        return self.config.normal_force_max

    def wrench_weight(self) -> np.ndarray:
        """Per-component weight of the wrench-target cost (a shared read-only array)."""
        disabling, push, enabled, _ = self._vectors
        if self.phase is Phase.DISABLING:
            return disabling
        if self.push_target is not None:
            return push
        return enabled

    def wrench_target(self) -> np.ndarray:
        """The wrench the cost pulls toward: the push target, else zero (a shared read-only array)."""
        return self.push_target if self.push_target is not None and self.phase is not Phase.DISABLING \
            else self._vectors[3]


class ContactSwitcher:
    """Holds every effector's :class:`ContactState` and applies the switching rules each tick."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.dt = robot.dt
        self.states = {name: ContactState(cfg) for name, cfg in robot.effectors.items()}

    def reset(self, enabled: list[str], rotations: dict[str, np.ndarray] | None = None) -> None:
        """Start with ``enabled`` in contact at their configured minimum normal force."""
        for name in enabled:
            self.robot.effector(name)
        for name, s in self.states.items():
            s.push_force = s.push_target = None
            if name in enabled:
                s.phase = Phase.ENABLED
                s.f_min = s.config.normal_force_min
                if rotations and name in rotations:
                    s.rotation = np.array(rotations[name], float)
            else:
                s.phase, s.f_min = Phase.DISABLED, 0.0
        if not self._support_left(exclude=None):
            raise CommandError("initial.contacts", "no support contact enabled: the robot cannot stand")

    def active_mask(self) -> np.ndarray:
        return np.array([s.in_contact for s in self.states.values()])

    def _support_left(self, exclude: str | None) -> bool:
        return any(s.config.support and s.phase in (Phase.ENABLED, Phase.ENABLING) and name != exclude
                   for name, s in self.states.items())

    # --- requests ---------------------------------------------------------------------------
    def request_enable(self, name: str, rotation: np.ndarray) -> bool:
        """Start making contact; returns False when already in contact (no change).

        On a contact still unloading this cancels the unloading (:meth:`cancel_disable`; its contact
        frame is kept and ``rotation`` is ignored).
        """
        s = self.states[name]
        if s.phase in (Phase.ENABLED, Phase.ENABLING):
            return False
        if s.phase is Phase.DISABLING:
            return self.cancel_disable(name)
        s.phase, s.f_min, s.push_force, s.push_target = Phase.ENABLING, 0.0, None, None
        s.rotation = np.array(rotation, float)
        return True

    def cancel_disable(self, name: str) -> bool:
        """Stop unloading ``name``: back to ``ENABLING`` (lower bound 0, ratcheting up behind the
        force as after an enable). Returns False when it was not unloading."""
        s = self.states[name]
        if s.phase is not Phase.DISABLING:
            return False
        s.phase, s.f_min = Phase.ENABLING, 0.0
        return True

    def unloading(self) -> list[str]:
        """The contacts being unloaded now (config order)."""
        return [name for name, s in self.states.items() if s.phase is Phase.DISABLING]

    def request_disable(self, name: str) -> bool:
        """Start unloading; returns False when already free or unloading."""
        s = self.states[name]
        if s.phase in (Phase.DISABLED, Phase.DISABLING):
            return False
        if s.config.support and not self._support_left(exclude=name):
            raise CommandError(
                "contact.enabled",
                f"refused: disabling {name} would leave the robot without a support contact "
                f"(enable another support first)")
        s.phase, s.f_min, s.push_force, s.push_target = Phase.DISABLING, 0.0, None, None
        return True

    def request_push(self, name: str, normal_force: float | None, current: np.ndarray) -> None:
        """Enter (or update) pushing mode with a normal-force target (N); ``None`` leaves it."""
        s = self.states[name]
        if normal_force is None:
            s.push_force = s.push_target = None
            return
        if s.phase not in (Phase.ENABLED, Phase.ENABLING):
            raise CommandError("push.effector", f"{name} is not an enabled contact ({s.phase.value})")
        if not np.isfinite(normal_force) or normal_force < 0.0:
            raise CommandError("push.normal_force", f"must be a finite force ≥ 0 N, got {normal_force}")
        lo, hi = s.config.normal_force_min, s.config.normal_force_max
        if not lo <= normal_force <= hi:
            raise CommandError("push.normal_force",
                               f"{normal_force} N is outside {name}'s bounds [{lo}, {hi}] N")
        if s.push_target is None:
            s.push_target = np.array(current, float)
        s.push_force = float(normal_force)

    # --- per tick ---------------------------------------------------------------------------
    def update(self, wrenches: dict[str, np.ndarray], push_rate: float, push_clamp: float) -> list[str]:
        """Ratchet lower bounds, advance push targets, remove unloaded contacts.

        ``wrenches`` are the current desired wrenches. Returns the names of contacts removed now.
        """
        removed = []
        for name, s in self.states.items():
            if not s.in_contact:
                continue
            fn = float(wrenches[name][2])
            if s.phase is Phase.ENABLING:
                desired = s.config.normal_force_min
                if fn > s.f_min + 0.01:
                    s.f_min = min(fn - 0.01, desired)
                if s.f_min >= desired:
                    s.phase = Phase.ENABLED
            elif s.phase is Phase.DISABLING and fn < self.dt * s.config.force_rate:
                s.phase, s.f_min = Phase.DISABLED, 0.0
                removed.append(name)
            if s.push_target is not None and s.push_force is not None:
                max_step = push_rate * self.dt                      # scalars: min/max, not np.clip
                step = min(max(s.push_force - float(s.push_target[2]), -max_step), max_step)
                s.push_target[2] = min(max(float(s.push_target[2]) + step, fn - push_clamp), fn + push_clamp)
        return removed
