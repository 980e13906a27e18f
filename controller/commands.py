"""Command processing for free effectors (paper eq. 8).

Per effector, each tick:

1. the reference pose ``X_ref`` integrates the velocity command: the operator's streamed twist,
   the admittance twist and, for an absolute goal pose, a twist toward it at the requested speed;
2. ``X_ref`` is clamped to a sphere (position) and a cone (orientation) around the current
   retargeted pose ``X_d`` — the anti-windup bound: when the retargeting saturates, the reference
   cannot run away, and a reversed command acts at once;
3. a first-order low-pass and a time-optimal (bang-bang) velocity/acceleration limiter give the
   target ``X_target`` handed to the retargeting.

Twists are world-frame ``[v (m/s), ω (rad/s)]``; orientations are rotation matrices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from seiko_teleop.controller.geometry import clamp_norm, norm, rotate_world, rotation_error
from seiko_teleop.controller.robot import CommandConfig


def bang_bang_step(x: np.ndarray, v: np.ndarray, target: np.ndarray, vmax: float, amax: float,
                   dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One step of a per-component time-optimal approach of ``target`` from ``(x, v)``.

    Returns the new ``(x, v)``; ``|v| ≤ vmax`` and ``|Δv| ≤ amax·dt`` hold on every component.
    (Scalar arithmetic per component: on 3-vectors it is about 3× cheaper than numpy calls.)
    """
    dv_max = amax * dt
    x_new, v_new = [], []
    for xi, ti, vi in zip(x.tolist(), target.tolist(), v.tolist()):
        d = ti - xi
        # fastest speed from which the discrete braking sequence (−dv_max per tick) still stops on
        # the target: |d| ≥ dt (s + (s − dv) + …) ⇒ s = dv (√(1/4 + 2|d|/(dv dt)) − 1/2)
        speed = min(vmax, dv_max * (math.sqrt(0.25 + 2.0 * abs(d) / (dv_max * dt)) - 0.5), abs(d) / dt)
        v_des = speed if d > 0.0 else -speed if d < 0.0 else 0.0
        vi = min(max(vi + min(max(v_des - vi, -dv_max), dv_max), -vmax), vmax)
        x_new.append(xi + vi * dt)
        v_new.append(vi)
    return np.array(x_new), np.array(v_new)


@dataclass
class Goal:
    """An absolute operator goal, reached at ``speed`` (m/s) and ``angular_speed`` (rad/s)."""

    position: np.ndarray | None
    rotation: np.ndarray | None
    speed: float
    angular_speed: float


class PoseCommandFilter:
    """Eq. (8) for one effector: velocity integration, anti-windup clamp, low-pass, bang-bang."""

    def __init__(self, cfg: CommandConfig, dt: float):
        self.cfg = cfg
        self.dt = dt
        w = 2.0 * math.pi * cfg.cutoff_hz
        self.alpha = (1.0 - w * dt / 2.0) / (1.0 + w * dt / 2.0)   # bilinear first-order low-pass
        self.goal: Goal | None = None
        self.velocity = np.zeros(6)
        self.velocity_expires = -math.inf
        self.reset(np.zeros(3), np.eye(3))

    def reset(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Put every internal pose on ``(position, rotation)`` at rest; drop goals and velocities."""
        self.ref_p, self.ref_R = np.array(position, float), np.array(rotation, float)
        self.lp_p, self.lp_R = self.ref_p.copy(), self.ref_R.copy()
        self.out_p, self.out_R = self.ref_p.copy(), self.ref_R.copy()
        self.out_v, self.out_w = np.zeros(3), np.zeros(3)
        self.settled = True
        self.goal = None
        self.velocity[:] = 0.0
        self.velocity_expires = -math.inf
        self._held = None

    def hold(self, pose) -> None:
        """Track a frozen pose (enabled contact; a ``pin.SE3``): the filter follows it, keeping
        goals cleared.

        A no-op when the filter already holds this very pose object and nothing has touched the
        filter since (a frozen pose is replaced by a new object when a contact is made, never
        modified in place).
        """
        if pose is not self._held:
            self.reset(pose.translation, pose.rotation)
            self._held = pose

    def set_goal(self, goal: Goal) -> None:
        self.goal = goal
        self._held = None

    def set_velocity(self, twist: np.ndarray, now: float) -> None:
        """Stream a world twist ``[v, ω]``; it expires ``velocity_timeout`` s after ``now``."""
        self._held = None
        self.velocity[:] = twist
        self.velocity_expires = now + self.cfg.velocity_timeout

    def goal_position(self) -> np.ndarray:
        """The goal position, or the reference position when no goal is set."""
        return self.goal.position if self.goal is not None and self.goal.position is not None \
            else self.ref_p.copy()

    def update(self, now: float, desired_p: np.ndarray, desired_R: np.ndarray,
               extra_twist: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance one tick around the retargeted pose ``(desired_p, desired_R)``; returns the target."""
        dt, cfg = self.dt, self.cfg
        self._held = None
        idle = self.goal is None and now >= self.velocity_expires and (extra_twist is None or not extra_twist.any())
        if idle and self.settled and self._within_clamp(desired_p, desired_R):
            return self.out_p, self.out_R      # nothing to do: the target holds its world pose
        twist = self.velocity.copy() if now < self.velocity_expires else np.zeros(6)
        if extra_twist is not None:
            twist += extra_twist
        if self.goal is not None:
            if self.goal.position is not None:
                err = self.goal.position - self.ref_p
                twist[:3] += clamp_norm(err / dt, self.goal.speed)
            if self.goal.rotation is not None:
                err = rotation_error(self.goal.rotation, self.ref_R)
                twist[3:] += clamp_norm(err / dt, self.goal.angular_speed)
        # 1–2: integrate, then bound the distance to the retargeted pose (anti-windup)
        self.ref_p = desired_p + clamp_norm(self.ref_p + dt * twist[:3] - desired_p, cfg.clamp_radius[0])
        R = rotate_world(self.ref_R, dt * twist[3:])
        self.ref_R = rotate_world(desired_R, clamp_norm(rotation_error(R, desired_R), cfg.clamp_radius[1]))
        # 3: low-pass, then velocity/acceleration limits
        a = self.alpha
        self.lp_p = a * self.lp_p + (1.0 - a) * self.ref_p
        self.lp_R = rotate_world(self.lp_R, (1.0 - a) * rotation_error(self.ref_R, self.lp_R))
        self.out_p, self.out_v = bang_bang_step(self.out_p, self.out_v, self.lp_p,
                                                cfg.max_velocity[0], cfg.max_acceleration[0], dt)
        e = rotation_error(self.lp_R, self.out_R)
        delta, self.out_w = bang_bang_step(np.zeros(3), self.out_w, e, cfg.max_velocity[1],
                                           cfg.max_acceleration[1], dt)
        self.out_R = rotate_world(self.out_R, delta)
        self.settled = idle and self._at_rest()
        if self.settled:   # snap the filters onto the reference
            self.lp_p, self.out_p = self.ref_p.copy(), self.ref_p.copy()
            self.lp_R, self.out_R = self.ref_R.copy(), self.ref_R.copy()
        return self.out_p, self.out_R

    def _within_clamp(self, desired_p: np.ndarray, desired_R: np.ndarray) -> bool:
        r_lin, r_ang = self.cfg.clamp_radius
        return norm(self.ref_p - desired_p) <= r_lin and norm(rotation_error(self.ref_R, desired_R)) <= r_ang

    def _at_rest(self, tol: float = 1e-7) -> bool:
        """Velocities are zero and the filter stages agree with the reference within ``tol``."""
        return bool(max(np.abs(self.out_v).max(), np.abs(self.out_w).max()) < tol / self.dt
                    and np.abs(self.out_p - self.ref_p).max() < tol
                    and np.abs(self.out_R - self.ref_R).max() < tol)
