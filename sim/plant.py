"""The plant: how the simulated robot differs from the controller's model, and its sensor errors.

- :func:`plant_presets` / :func:`resolve_model_error`: the robot config's ``[plant]`` table holds
  named presets (``[plant.presets.<name>]``, each a :class:`~sim.spec.ModelError` without ``preset``)
  and ``default`` (the preset used when a scenario names none; ``ideal`` if absent). ``ideal`` always
  exists and is the exact plant (no key set). A scenario's ``model_error:`` picks a preset with
  ``preset:`` and overrides any of its top-level keys (a given ``sensor_noise`` replaces the
  preset's whole table).
- :func:`joint_table` / :func:`link_table`: glob tables (first match wins) resolved to arrays.
- :class:`SensorErrorModel`: noise, bias and low-pass of the readings (:class:`~sim.spec.Noise`),
  from a ``numpy`` generator seeded with ``ModelError.seed`` at every reset: the same calls after a
  reset give the same readings.
- :func:`dead_band`: the servo error with a dead band (backlash), applied by :class:`sim.Simulation`
  at every physics step.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Iterable

import numpy as np
from pydantic import ValidationError

from seiko_teleop.sim.spec import ModelError, Noise, SensorNoise

IDEAL = "ideal"
PLANT_KEYS = ("default", "presets")


def _format(err: ValidationError, where: str) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"])
        parts.append(f"{where}.{loc}: {e['msg']}" if loc else f"{where}: {e['msg']}")
    return "; ".join(parts)


def plant_presets(robot) -> tuple[dict[str, ModelError], str]:
    """The robot config's plant presets (validated) and the default preset's name."""
    cfg = dict(robot.config.plant if robot.config is not None else {})
    unknown = sorted(set(cfg) - set(PLANT_KEYS))
    if unknown:
        raise ValueError(f"plant: unknown key(s) {unknown} in the robot config; known: {list(PLANT_KEYS)}")
    presets: dict[str, ModelError] = {IDEAL: ModelError()}
    for name, table in dict(cfg.get("presets", {})).items():
        where = f"plant.presets.{name}"
        if not isinstance(table, dict):
            raise ValueError(f"{where}: must be a table of model-error keys")
        if "preset" in table:
            raise ValueError(f"{where}.preset: a preset cannot name another preset")
        try:
            presets[name] = ModelError.model_validate(table)
        except ValidationError as err:
            raise ValueError(_format(err, where)) from None
    if presets[IDEAL] != ModelError():
        raise ValueError("plant.presets.ideal: the ideal plant is the exact model; it takes no keys")
    default = cfg.get("default", IDEAL)
    if default not in presets:
        raise ValueError(f"plant.default: unknown preset {default!r}; known: {', '.join(presets)}")
    return presets, default


def resolve_model_error(robot, err: ModelError | dict | None) -> ModelError:
    """``err`` with its preset (or the robot's default preset) filled in; keys set in ``err`` win.

    The result names the preset it came from (``preset``) and resolves to itself again."""
    if err is None:
        err = ModelError()
    elif not isinstance(err, ModelError):
        err = ModelError.model_validate(err)         # pydantic's ValidationError names the key
    presets, default = plant_presets(robot)
    name = err.preset or default
    if name not in presets:
        raise ValueError(f"model_error.preset: unknown plant preset {name!r}; known: {', '.join(presets)}")
    overrides = {k: getattr(err, k) for k in err.model_fields_set if k != "preset"}
    return presets[name].model_copy(update={"preset": name, **overrides})


def _table(table: dict, names: list[str], default: float, where: str, what: str) -> np.ndarray:
    out = np.full(len(names), float(default))
    done = np.zeros(len(names), bool)
    for pattern, value in table.items():
        hit = np.array([fnmatch.fnmatchcase(n, pattern) for n in names], bool)
        if not hit.any():
            raise ValueError(f"{where}.{pattern}: matches no {what}")
        out[hit & ~done] = value
        done |= hit
    return out


def joint_table(table: dict, joint_names: list[str], default: float, where: str) -> np.ndarray:
    """(n,) values of a ``{joint pattern: value}`` table, ``default`` where none matches."""
    return _table(table, joint_names, default, where, "joint")


def link_table(table: dict, link_names: list[str], default: float, where: str) -> np.ndarray:
    """Per-link values of a ``{link pattern: value}`` table, ``default`` where none matches."""
    return _table(table, link_names, default, where, "link")


def dead_band(error: np.ndarray, half_width: np.ndarray) -> np.ndarray:
    """``sign(e)·max(|e| − w, 0)``: the servo error a dead band of half width ``w`` (rad) leaves."""
    return np.sign(error) * np.maximum(np.abs(error) - half_width, 0.0)


def _quat_mul_xyzw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _quat_exp_xyzw(v: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.array([0.5 * v[0], 0.5 * v[1], 0.5 * v[2], 1.0])
    axis = v / angle
    s = math.sin(0.5 * angle)
    return np.array([axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle)])


class SensorErrorModel:
    """Noise, bias and low-pass on the readings of :class:`sim.sensors.SensorReadings`.

    ``effectors``: ``(name, kind)`` in the readings' order. The flat layout is the effector
    wrenches (plane: force then torque; point: force), the joint torques, the gyro."""

    def __init__(self, noise: SensorNoise, effectors: Iterable[tuple[str, str]], n_joints: int, seed: int):
        self.noise, self.seed = noise, int(seed)
        std, bias, cutoff = [], [], []
        self._spans: list[tuple[str, slice]] = []

        def add(channel: str, size: int) -> slice:
            c: Noise = getattr(noise, channel)
            b = np.atleast_1d(np.asarray(c.bias, float))
            if b.size not in (1, size):
                raise ValueError(f"model_error.sensor_noise.{channel}.bias: {b.size} values, expected 1 or {size}")
            start = sum(len(x) for x in std)
            std.append(np.full(size, c.std))
            bias.append(np.broadcast_to(b, (size,)).astype(float))
            cutoff.append(np.full(size, np.nan if c.cutoff_hz is None else c.cutoff_hz))
            return slice(start, start + size)

        for name, kind in effectors:
            if kind == "plane":
                sl = add("foot_force", 3)
                add("foot_torque", 3)
                self._spans.append((name, slice(sl.start, sl.start + 6)))
            else:
                self._spans.append((name, add("hand_force", 3)))
        self._tau = add("joint_torque", n_joints)
        self._gyro = add("gyro", 3)
        self.std = np.concatenate(std)
        self.bias = np.concatenate(bias)
        self.cutoff = np.concatenate(cutoff)
        self._filtered = ~np.isnan(self.cutoff)
        self._w = 2.0 * math.pi * np.where(self._filtered, self.cutoff, 0.0)
        o = noise.orientation
        ob = np.atleast_1d(np.asarray(o.bias, float))
        if ob.size not in (1, 3):
            raise ValueError(f"model_error.sensor_noise.orientation.bias: {ob.size} values, expected 1 or 3")
        self.orientation_bias = np.broadcast_to(ob, (3,)).astype(float)
        self.orientation_std = o.std
        self.rng = np.random.default_rng(self.seed)
        self._state: np.ndarray | None = None
        self._time = 0.0

    def _flat(self, r) -> np.ndarray:
        return np.concatenate([r.wrenches[name] for name, _ in self._spans]
                              + [r.joint_torques, r.imu_angular_velocity])

    def reset(self, exact) -> None:
        """Restart the generator (same seed) and start the low-passes at the exact reading."""
        self.rng = np.random.default_rng(self.seed)
        self._state = self._flat(exact)
        self._time = exact.time

    def apply(self, exact):
        """The reading the robot's sensors give for the exact one (a new :class:`SensorReadings`)."""
        from seiko_teleop.sim.sensors import SensorReadings

        x = self._flat(exact)
        if self._state is None:
            self.reset(exact)
        dt = max(exact.time - self._time, 0.0)
        self._time = exact.time
        x += self.std * self.rng.standard_normal(x.size)
        a = np.exp(-self._w * dt)              # 1 − (1 − a) where filtered; a = 1 → no filter below
        y = self._state
        y[:] = np.where(self._filtered, a * y + (1.0 - a) * x, x)
        out = y + self.bias
        quat = exact.imu_quaternion
        if self.orientation_std > 0.0 or self.orientation_bias.any():
            v = self.orientation_bias + self.orientation_std * self.rng.standard_normal(3)
            quat = _quat_mul_xyzw(quat, _quat_exp_xyzw(v))
            quat /= np.linalg.norm(quat)
        return SensorReadings(
            time=exact.time, joint_positions=exact.joint_positions, joint_velocities=exact.joint_velocities,
            joint_torques=out[self._tau].copy(), wrenches={name: out[sl].copy() for name, sl in self._spans},
            imu_quaternion=quat, imu_angular_velocity=out[self._gyro].copy())

    @staticmethod
    def filtered_std(std: float, cutoff_hz: float | None, dt: float) -> float:
        """The std of white noise ``std`` behind the first-order low-pass read every ``dt`` s."""
        if cutoff_hz is None:
            return std
        a = math.exp(-2.0 * math.pi * cutoff_hz * dt)
        return std * math.sqrt((1.0 - a) / (1.0 + a))
