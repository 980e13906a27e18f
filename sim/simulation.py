"""The simulated robot: joint commands in, sensor readings out, at the controller's rate.

- Commands: :meth:`Simulation.set_joint_commands` sets the servo targets θ (rad, Pinocchio joint
  order). They are **linearly interpolated** at the physics rate from the target in force at that
  moment to the new one over one control period (``control_dt``, 2 ms at 500 Hz), then held.
- Physics: ``timestep`` (1 ms default), ``implicitfast``, elliptic cones; deterministic (the same
  calls from the same :meth:`reset` give a bitwise-identical trajectory).
- Disturbances: a world-frame wrench on a named link for a duration, through ``xfrc_applied``.
  MuJoCo applies ``xfrc_applied`` at the body's centre of mass; here the force is applied at the
  **link frame origin** (the torque is shifted to the CoM: ``τ_com = τ + (p_origin − p_com) × f``).
- Falls: a robot link geom other than the feet / hands touches the floor (checked once per control
  period), or the base origin drops below ``fall_height`` (every physics step). The first time is
  recorded; the simulation goes on.
- Quaternions: MuJoCo ``[w x y z]`` ↔ project ``[x y z w]``, converted here and in :mod:`sim.sensors`.
"""

from __future__ import annotations

from collections.abc import Iterable

import mujoco
import numpy as np

from seiko_teleop.server.rotations import wxyz_to_xyzw, xyzw_to_wxyz
from seiko_teleop.sim.model import SimModel, build_model
from seiko_teleop.sim.options import SimOptions
from seiko_teleop.sim.plant import SensorErrorModel, dead_band, joint_table, resolve_model_error
from seiko_teleop.sim.sensors import GroundTruth, SensorReader, SensorReadings, as_slice
from seiko_teleop.sim.spec import Disturbance, ModelError


class Simulation:
    """One simulated robot in one world. See the module docstring for the conventions."""

    def __init__(self, robot, world: Iterable = (), model_error: ModelError | dict | None = None,
                 timestep: float = 0.001, control_dt: float | None = None, fall_height: float | None = None,
                 **options):
        self.robot = robot
        if fall_height is not None:
            options["fall_height"] = fall_height
        self.options = SimOptions.from_robot(robot, timestep=timestep, **options)
        self.control_dt = float(control_dt if control_dt is not None else robot.dt)
        self.substeps = int(round(self.control_dt / self.options.timestep))
        if self.substeps < 1 or abs(self.substeps * self.options.timestep - self.control_dt) > 1e-9:
            raise ValueError(f"control_dt: {self.control_dt} s must be a multiple of the timestep "
                             f"{self.options.timestep} s")
        #: the plant: the scenario's model error with its preset (or the robot's default) resolved
        self.model_error: ModelError = resolve_model_error(robot, model_error)
        self.sim_model: SimModel = build_model(robot, world, self.model_error, self.options)
        self.model = self.sim_model.model
        self.data = mujoco.MjData(self.model)
        self._reader = SensorReader(self.sim_model)
        self._act = as_slice(self.sim_model.actuator_ids)      # a view of ctrl when contiguous
        self._n = len(self.sim_model.joint_names)
        self._qadr = self.sim_model.qpos_adr
        self._free = self.sim_model.free_qpos
        self._base = self.sim_model.base_body
        err = self.model_error
        #: rad, half width of each servo's dead band (None: no backlash, ctrl is the command)
        half = 0.5 * joint_table(err.backlash, robot.joint_names, 0.0, "model_error.backlash")
        self._backlash = half if half.any() else None
        #: weight of the previous value in the servo-target low-pass per physics step (None: no filter)
        self._cmd_alpha = (None if err.command_cutoff_hz is None
                           else float(np.exp(-2.0 * np.pi * err.command_cutoff_hz * self.options.timestep)))
        self._shaped = self._backlash is not None or self._cmd_alpha is not None
        self._target = robot.q_default[7:].copy()             # the servo targets in force (commanded)
        self._filtered_target = robot.q_default[7:].copy()    # after the command low-pass
        self._noise = (SensorErrorModel(err.sensor_noise, [(n, e.kind) for n, e in self.sim_model.effectors.items()],
                                        self._n, err.seed) if err.sensor_noise is not None else None)
        self._noisy: SensorReadings | None = None
        self.reset(robot.q_default)

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        """s, simulated time since the last reset."""
        return float(self.data.time)

    @property
    def n(self) -> int:
        return self._n

    def reset(self, q: np.ndarray | None = None) -> None:
        """Put the robot at configuration ``q`` (Pinocchio layout, nq) at rest, commands = its joints."""
        q = np.asarray(self.robot.q_default if q is None else q, float)
        if q.shape != (7 + self.n,):
            raise ValueError(f"q: shape {q.shape}, expected ({7 + self.n},)")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        f = self._free
        d.qpos[f:f + 3] = q[:3]
        quat = q[3:7] / np.linalg.norm(q[3:7])
        d.qpos[f + 3:f + 7] = xyzw_to_wxyz(quat)
        d.qpos[self._qadr] = q[7:]
        self._cmd_from = q[7:].copy()
        self._cmd_to = q[7:].copy()
        self._ramp_k = self.substeps
        d.ctrl[self._act] = q[7:]
        self._target[:] = q[7:]
        self._filtered_target[:] = q[7:]
        self._disturbances: list[tuple[float, int, np.ndarray, np.ndarray, np.ndarray]] = []
        self._xfrc_dirty = False
        self._fall_time: float | None = None
        self._fall_reason: str | None = None
        mujoco.mj_forward(m, d)
        self._sample_time = 0.0
        self._qpos_sample = d.qpos.copy()
        self._min_base_height = float(d.xpos[self._base, 2])
        self._check_fall()
        if self._noise is not None:
            self._noise.reset(self._reader.read(d, 0.0))
            self._noisy = None

    def set_joint_commands(self, theta: np.ndarray) -> None:
        """New servo targets (n,) rad, Pinocchio order; reached linearly over the next control period."""
        theta = np.asarray(theta, float)
        if theta.shape != (self._n,) or not np.isfinite(theta).all():
            raise ValueError(f"theta: expected {self._n} finite joint angles, got shape {theta.shape}")
        np.copyto(self._cmd_from, self._target if self._shaped else self.data.ctrl[self._act])
        np.copyto(self._cmd_to, theta)
        self._ramp_k = 0

    def step(self, duration: float | None = None) -> None:
        """Advance by one control period (default) or by ``duration`` s (rounded to physics steps)."""
        steps = self.substeps if duration is None else int(round(duration / self.options.timestep))
        m, d = self.model, self.data
        last = self.substeps - 1
        shaped, backlash, alpha = self._shaped, self._backlash, self._cmd_alpha
        for i in range(steps):
            if self._ramp_k < self.substeps:
                self._ramp_k += 1
                a = self._ramp_k / self.substeps
                if not shaped:
                    d.ctrl[self._act] = self._cmd_from + a * (self._cmd_to - self._cmd_from)
                else:
                    self._target[:] = self._cmd_from + a * (self._cmd_to - self._cmd_from)
            if shaped:                       # command low-pass, then the servo error's dead band
                u = self._target
                if alpha is not None:
                    u = self._filtered_target
                    u *= alpha
                    u += (1.0 - alpha) * self._target
                if backlash is not None:
                    q = d.qpos[self._qadr]
                    u = q + dead_band(u - q, backlash)
                d.ctrl[self._act] = u
            if self._disturbances or self._xfrc_dirty:
                self._apply_disturbances()
            self._sample_time = d.time
            np.copyto(self._qpos_sample, d.qpos)
            mujoco.mj_step(m, d)
            z = d.xpos[self._base, 2]
            if z < self._min_base_height:
                self._min_base_height = float(z)
            if self._fall_time is None and (i % self.substeps == last or z < self.options.fall_height):
                self._check_fall()         # the contacts once per control period

    # ------------------------------------------------------------ disturbances
    def resolve_body(self, name: str) -> tuple[int, np.ndarray]:
        """MuJoCo body id and link-origin offset of a link name or alias; ValueError if unknown."""
        links = self.sim_model.links
        if name not in links:
            m = self.model
            bodies = [m.body(i).name for i in range(1, min(m.nbody, 9))]
            some = ", ".join(list(self.options.body_aliases) + bodies)
            raise ValueError(f"disturbance body {name!r} is not a robot link; valid names include: {some}, "
                             f"… (any of the {len(links)} URDF links or aliases)")
        return links[name]

    def apply_disturbance(self, d: Disturbance | dict) -> None:
        """Apply ``d.force`` (N, world) at the origin of link ``d.body`` and ``d.torque`` (N·m, world)
        from now for ``d.duration`` s. Several disturbances add up."""
        if not isinstance(d, Disturbance):
            d = Disturbance.model_validate(d)
        body, offset = self.resolve_body(d.body)
        self._disturbances.append((self.time + d.duration, body, offset,
                                   np.asarray(d.force, float), np.asarray(d.torque, float)))

    def _apply_disturbances(self) -> None:
        d = self.data
        xf = d.xfrc_applied
        xf[:] = 0.0
        t = self.time
        self._disturbances = [x for x in self._disturbances if t < x[0] - 1e-12]
        self._xfrc_dirty = bool(self._disturbances)
        for _, body, offset, force, torque in self._disturbances:
            origin = d.xpos[body] + d.xmat[body].reshape(3, 3) @ offset
            xf[body, :3] += force
            xf[body, 3:] += torque + np.cross(origin - d.xipos[body], force)

    # ------------------------------------------------------------------ falls
    def _check_fall(self) -> None:
        d = self.data
        if d.xpos[self._base, 2] < self.options.fall_height:
            self._fall_time, self._fall_reason = self._sample_time, "base below fall_height"
            return
        if d.ncon:
            geoms = d.contact.geom[: d.ncon]
            hit = self.sim_model.body_geom[geoms]
            if hit.any():
                i, j = np.argwhere(hit)[0]
                body = self.model.body(self.model.geom_bodyid[geoms[i, j]]).name
                self._fall_time, self._fall_reason = self._sample_time, f"{body} touched the floor"

    # ---------------------------------------------------------------- outputs
    def read_sensors(self) -> SensorReadings:
        """Sensor readings (controller convention) from the last physics step's forward pass, with
        the plant's sensor errors (``model_error.sensor_noise``) when it has any. A noisy reading is
        drawn once per sample time: reading again before the next step returns the same one."""
        if self._noise is None:
            return self._reader.read(self.data, self._sample_time)
        if self._noisy is None or self._noisy.time != self._sample_time:
            self._noisy = self._noise.apply(self._reader.read(self.data, self._sample_time))
        return self._noisy

    def exact_sensors(self) -> SensorReadings:
        """The readings without sensor errors (ground truth; tests and logging)."""
        return self._reader.read(self.data, self._sample_time)

    def contact_wrench(self, effector: str) -> np.ndarray:
        """The current reading of one effector's sensor (see :class:`SensorReadings`)."""
        return self._reader.wrench(self.data.sensordata, effector)

    def q_pinocchio(self) -> np.ndarray:
        """True configuration (nq,) in Pinocchio layout at the sensors' sample time (ground truth;
        tests and logging)."""
        qs, f = self._qpos_sample, self._free
        return np.concatenate([qs[f:f + 3], wxyz_to_xyzw(qs[f + 3:f + 7]), qs[self._qadr]])

    @property
    def base_height(self) -> float:
        """m, true height of the base origin at the sensors' sample time (``ground_truth()``'s)."""
        return float(self.data.xpos[self._base, 2])

    def ground_truth(self) -> GroundTruth:
        """True base pose and CoM at the sensors' sample time, and the fall state."""
        d, b = self.data, self._base
        return GroundTruth(
            time=self._sample_time, base_position=d.xpos[b].copy(),
            base_quaternion=wxyz_to_xyzw(d.xquat[b]), com=d.subtree_com[b].copy(),
            fell=self._fall_time is not None, fall_time=self._fall_time, fall_reason=self._fall_reason,
            min_base_height=self._min_base_height)

    @property
    def joint_commands(self) -> np.ndarray:
        """The servo targets in force now (n,) rad (interpolated; before the plant's command
        low-pass and dead band, ``model_error.command_cutoff_hz`` / ``backlash``)."""
        return self._target.copy() if self._shaped else self.data.ctrl[self._act].copy()
