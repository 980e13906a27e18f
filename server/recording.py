"""Rerun recordings of a run: the only module that calls Rerun (pinned ``rerun-sdk`` 0.41).

Everything is on the timeline ``sim_time`` (simulated seconds). Units are the project's (SI,
``docs/conventions.md``); Rerun's quaternions are ``xyzw`` like ours, so no conversion is needed at
this border. Entity paths (``<e>`` an effector name, ``<source>`` ``desired`` now, ``measured`` later):

- ``contacts/<e>/force/<source>`` Scalars ``[fx, fy, fz]`` N, contact frame
- ``contacts/<e>/torque/<source>`` Scalars ``[τx, τy, τz]`` N·m, sole frame (plane contacts)
- ``contacts/<e>/enabled`` Scalars ``[0 | 1]`` (1 while the contact is in the problem)
- ``effectors/<e>/position/target`` and ``…/desired`` Scalars ``[x, y, z]`` m, world
- ``robot/base/position`` Scalars ``[x, y, z]`` m, world (ground truth with physics, else desired);
  ``timing/retargeting_ms``, ``timing/controller_ms``, ``timing/tick_ms`` Scalars ms
- with physics: ``contacts/<e>/force/measured``, ``contacts/<e>/torque/measured`` (same frames and
  signs as desired), ``contacts/<foot>/cop/desired|measured`` ``[x, y]`` m in the sole frame,
  ``joints/torque_ratio`` ``|τ_measured| / τ_URDF`` per joint
- ``world/robot/<geometry>`` Asset3D (static) moved by Transform3D at ``frame_rate`` Hz;
  ``world/effectors/<e>/target`` Points3D; ``world/contacts/<e>/force`` Arrows3D (``ARROW_SCALE`` m/N);
  ``world/env/<i>`` Boxes3D of the environment objects
- ``scenario`` TextDocument (resolved YAML, static); ``events`` TextLog (commands, rejections, phases)

Scalars are buffered in preallocated numpy arrays and written with ``send_columns`` in chunks of
``chunk`` samples, not logged per tick. A new series is one call:
``recorder.scalars(contact_force_path(name, "measured"), t, f)``.

Sinks: an ``.rrd`` file (``path``) and/or, with ``serve=Serve(...)``, Rerun's gRPC server in this
process plus the web viewer bundled in the ``rerun-sdk`` wheel (nothing is downloaded): the same
stream, the same entity paths, for a browser at :attr:`Recorder.viewer_url`.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import rerun as rr
import rerun.blueprint as rrb

from seiko_teleop.controller.contacts import center_of_pressure
from seiko_teleop.server.messages import DesiredState, vector
from seiko_teleop.server.protocol import RERUN_GRPC_PORT, RERUN_WEB_PORT, rerun_urls
from seiko_teleop.server.rotations import matrices_to_xyzw, matrix_to_xyzw, rpy_to_matrix

ARROW_SCALE = 1e-3          # m per N for the contact-force arrows in the 3D view
APPLICATION_ID = "seiko_teleop"
TIMELINE = "sim_time"
SERIES_NAMES = {"force": ("fx", "fy", "fz"), "torque": ("τx", "τy", "τz"), "position": ("x", "y", "z")}


def contact_force_path(effector: str, source: str = "desired") -> str:
    return f"contacts/{effector}/force/{source}"


def contact_torque_path(effector: str, source: str = "desired") -> str:
    return f"contacts/{effector}/torque/{source}"


def effector_position_path(effector: str, source: str) -> str:
    return f"effectors/{effector}/position/{source}"


_COLUMNS: dict[str, Callable[[np.ndarray], object]] = {
    "scalars": lambda d: rr.Scalars.columns(scalars=d[:, 0] if d.shape[1] == 1 else d),
    "transform": lambda d: rr.Transform3D.columns(translation=d[:, :3], quaternion=d[:, 3:7]),
    "point": lambda d: rr.Points3D.columns(positions=d),
    "arrow": lambda d: rr.Arrows3D.columns(origins=d[:, :3], vectors=d[:, 3:6]),
}


class _Table:
    """Series of one ``kind`` (a key of ``_COLUMNS``) sampled together: ``chunk`` preallocated rows
    and their times (s), a column slice per entity."""

    def __init__(self, layout: dict[str, int], chunk: int, kind: str = "scalars"):
        self.slices, width = {}, 0
        for entity, w in layout.items():
            self.slices[entity] = slice(width, width + w)
            width += w
        self.kind, self.n = kind, 0
        self.times = np.empty(chunk)
        self.data = np.empty((chunk, width))


@dataclass(frozen=True)
class Serve:
    """Serve a recording live: Rerun's gRPC server on ``host:grpc_port`` (it buffers up to
    ``memory_limit`` for viewers that connect late, Rerun's syntax: ``"1GiB"``, ``"25%"``) and, unless
    ``web_port`` is None, the web viewer bundled in the wheel on ``web_port`` (HTTP).

    rerun-sdk 0.41 binds the web viewer's HTTP server on every interface (it serves only the viewer's
    static files) and keeps it up until the process exits; the data stays on ``host``."""

    grpc_port: int = RERUN_GRPC_PORT
    web_port: int | None = RERUN_WEB_PORT
    host: str = "127.0.0.1"
    memory_limit: str = "1GiB"


def _check_free(host: str, port: int) -> None:
    """Raise OSError naming the port when it is taken (Rerun's gRPC server would only log it)."""
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            raise OSError(exc.errno, f"Rerun gRPC port {host}:{port}: {exc.strerror}") from None


class Recorder:
    """Writes one stream through an explicit :class:`rerun.RecordingStream` to an ``.rrd`` file
    (``path``) and/or a live Rerun server (``serve``, see :class:`Serve`; ``path=None`` for no file).

    ``robot`` is a :class:`controller.robot.Robot`; ``world`` the scenario's ``sim.spec`` objects;
    ``scenario_yaml`` the resolved scenario text. ``frame_rate`` (Hz) is the rate of the 3D view;
    ``meshes=False`` leaves the robot meshes out (smaller files). When serving, :attr:`grpc_url`
    is the server's ``rerun+http://…/proxy`` URL (for ``rerun URL``) and :attr:`viewer_url` the web
    viewer's page connected to it (None without a web port).

    ``footer=False`` writes the file without Rerun's footer, for recordings of unbounded length
    (the recorder node's): to write the footer at the end, rerun-sdk 0.41's file encoder keeps one
    manifest row per chunk written (a chunk per entity per flush) in memory for the life of the
    sink: the live state's recording grew the process by ≈ 4.8 MB per minute with it and not at all
    without it (docs/benchmarks.md, the recorder's growth). The file without it is a valid ``.rrd``
    (every flushed chunk readable; Rerun warns once that it has no manifest);
    :func:`server.rrd_files.repair` adds the footer after :meth:`close`.
    """

    def __init__(self, path: str | Path | None, robot, *, scenario_yaml: str | None = None, world=(),
                 frame_rate: float = 25.0, chunk: int = 2048, meshes: bool = True,
                 recording_name: str | None = None, measured: bool = False, serve: Serve | None = None,
                 footer: bool = True):
        if path is None and serve is None:
            raise ValueError("a Recorder needs a path, a serve option or both")
        self.path = None if path is None else Path(path)
        self.robot, self.chunk = robot, chunk
        self.frame_period = 1.0 / frame_rate
        self._next_frame = 0.0
        self._buffers: dict[str, _Table] = {}
        self._tables: dict[str, _Table] = {}
        self.rec = rr.RecordingStream(APPLICATION_ID)
        self.grpc_url = self.viewer_url = None
        sinks = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.path), write_footer=footer))
        if serve is not None:
            _check_free(serve.host, serve.grpc_port)
            sinks.append(rr.GrpcServerSink(bind_ip=serve.host, port=serve.grpc_port,
                                           server_memory_limit=serve.memory_limit))
            self.grpc_url, viewer = rerun_urls(serve.grpc_port, serve.web_port, serve.host)
        self.rec.set_sinks(*sinks, default_blueprint=default_blueprint(list(robot.effectors)))
        if serve is not None and serve.web_port is not None:
            rr.serve_web_viewer(web_port=serve.web_port, open_browser=False, connect_to=self.grpc_url)
            self.viewer_url = viewer
        if recording_name:
            self.rec.send_recording_name(recording_name)
        self._closed = False
        if scenario_yaml is not None:
            self.rec.log("scenario", rr.TextDocument(scenario_yaml), static=True)
        self._geoms = _visual_model(str(robot.urdf_path), str(robot.package_dir)) if meshes else None
        if self._geoms is not None:
            self._log_meshes()
            names = [f"world/robot/{g.name}" for g in self._geoms[2].geometryObjects]
            self._tables["robot_frames"] = _Table(dict.fromkeys(names, 7), chunk, "transform")
            self._rotations = np.empty((len(names), 3, 3))        # the geometries' world rotations, per frame
        for i, obj in enumerate(world):
            self._log_world_object(i, obj)
        layout: dict[str, int] = {}
        for name, cfg in robot.effectors.items():
            layout[contact_force_path(name)] = 3
            if cfg.kind == "plane":
                layout[contact_torque_path(name)] = 3
            layout[f"contacts/{name}/enabled"] = 1
            layout[effector_position_path(name, "target")] = 3
            layout[effector_position_path(name, "desired")] = 3
        layout["robot/base/position"] = 3
        self._slots = self.add_table("state", layout).slices
        self.measured = measured
        if measured:
            mlayout: dict[str, int] = {}
            for name, cfg in robot.effectors.items():
                mlayout[contact_force_path(name, "measured")] = 3
                if cfg.kind == "plane":
                    mlayout[contact_torque_path(name, "measured")] = 3
                    mlayout[f"contacts/{name}/cop/desired"] = 2
                    mlayout[f"contacts/{name}/cop/measured"] = 2
            mlayout["joints/torque_ratio"] = robot.n
            mlayout["timing/controller_ms"] = 1
            mlayout["timing/tick_ms"] = 1
            self._mslots = self.add_table("measured", mlayout).slices
        for name in robot.effectors:
            self.rec.log(f"world/effectors/{name}/target", rr.Points3D.from_fields(radii=0.02), static=True)
            self.rec.log(f"world/contacts/{name}/force", rr.Arrows3D.from_fields(radii=0.008), static=True)

    # --- generic, buffered -----------------------------------------------------------------
    def scalars(self, entity: str, t: float, values) -> None:
        """Buffer one sample of a scalar series (``values`` a number or a vector) at ``t`` s."""
        self._put(entity, "scalars", t, values)

    def text(self, entity: str, t: float, text: str, level: str = "INFO") -> None:
        """Log a text line (rare events: commands, rejections, phase changes) at ``t`` s."""
        self.rec.set_time(TIMELINE, duration=t)
        self.rec.log(entity, rr.TextLog(text, level=level))

    def add_table(self, name: str, layout: dict[str, int]) -> _Table:
        """Register scalar series written together (``layout``: entity → width); see :meth:`row`."""
        table = self._tables[name] = _Table(layout, self.chunk)
        for entity, width in layout.items():
            self._style(entity, width)
        return table

    def row(self, name: str, t: float) -> np.ndarray:
        """The next row of table ``name`` at ``t`` s, to fill in place through the table's slices."""
        return self._next_row(self._tables[name], t)

    def _next_row(self, table: _Table, t: float) -> np.ndarray:
        if table.n == len(table.times):
            self._write(table)
        table.times[table.n] = t
        table.n += 1
        return table.data[table.n - 1]

    def _write(self, table: _Table) -> None:
        if table.n:
            index = [rr.TimeColumn(TIMELINE, duration=table.times[:table.n])]
            for entity, sl in table.slices.items():
                rr.send_columns(entity, indexes=index, columns=_COLUMNS[table.kind](table.data[:table.n, sl]),
                                recording=self.rec)
            table.n = 0

    def _put(self, entity: str, kind: str, t: float, values) -> None:
        buf = self._buffers.get(entity)
        if buf is None:
            width = np.atleast_1d(np.asarray(values, float)).size
            buf = self._buffers[entity] = _Table({entity: width}, self.chunk, kind)
            if kind == "scalars":
                self._style(entity, width)
        self._next_row(buf, t)[:] = values

    def _style(self, entity: str, width: int) -> None:
        parts = entity.split("/")
        names = SERIES_NAMES.get(parts[-2]) if len(parts) >= 2 else None
        if names is not None and len(names) == width:
            self.rec.log(entity, rr.SeriesLines(names=[f"{n} ({parts[-1]})" for n in names]), static=True)
        elif width == 1:
            self.rec.log(entity, rr.SeriesLines(names=[parts[-1]]), static=True)

    def flush(self) -> None:
        """Write every buffered sample to the sinks."""
        for table in (*self._buffers.values(), *self._tables.values()):
            self._write(table)
        self.rec.flush()

    def close(self) -> None:
        """Flush and finish the file; stops the gRPC server (idempotent)."""
        if not self._closed:
            self.flush()
            self.rec.disconnect()
            self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- what a tick of the stack produces -------------------------------------------------
    def log_measured(self, t: float, state: DesiredState, measured_wrenches: dict[str, np.ndarray],
                     joint_torques: np.ndarray, controller_ms: float, tick_ms: float) -> None:
        """Buffer the measured side at ``t`` s: wrenches in the contact frames (as the desired
        ones), CoPs (the desired one from ``state``), torque ratios and the controller timings.
        Call after :meth:`log_state`."""
        row, slots = self.row("measured", t), self._mslots
        for name, cfg in self.robot.effectors.items():
            w = measured_wrenches[name]
            row[slots[contact_force_path(name, "measured")]] = w[:3]
            if cfg.kind == "plane":
                row[slots[contact_torque_path(name, "measured")]] = w[3:6]
                cop = state.contacts[name].cop_desired
                row[slots[f"contacts/{name}/cop/desired"]] = np.nan if cop is None else vector(cop)
                row[slots[f"contacts/{name}/cop/measured"]] = center_of_pressure(w)
        row[slots["joints/torque_ratio"]] = np.abs(joint_torques) / self.robot.effort_limit
        row[slots["timing/controller_ms"]] = controller_ms
        row[slots["timing/tick_ms"]] = tick_ms

    def log_state(self, t: float, state: DesiredState, retargeting_ms: float | None = None,
                  base_position: np.ndarray | None = None, q_display: np.ndarray | None = None) -> None:
        """Buffer a state message's desired side at ``t`` s (:class:`server.messages.DesiredState`,
        or the whole :class:`~server.messages.ControlState`): contact wrenches (override applied),
        contact enabled flags, effector targets and desired positions, base position, timing; and
        the 3D view when a frame is due."""
        row, slots = self.row("state", t), self._slots
        for name, cfg in self.robot.effectors.items():
            c, e = state.contacts[name], state.effectors[name]
            row[slots[contact_force_path(name)]] = vector(c.force_desired)
            if cfg.kind == "plane":
                row[slots[contact_torque_path(name)]] = vector(c.torque_desired)
            row[slots[f"contacts/{name}/enabled"]] = 1.0 if c.enabled else 0.0
            row[slots[effector_position_path(name, "target")]] = vector(e.target)
            row[slots[effector_position_path(name, "desired")]] = vector(e.desired)
        q = vector(state.q_desired)
        row[slots["robot/base/position"]] = q[:3] if base_position is None else base_position
        if retargeting_ms is not None:
            self.scalars("timing/retargeting_ms", t, retargeting_ms)
        if t >= self._next_frame - 1e-9:
            self._next_frame = t + self.frame_period
            self._frame(t, state, q if q_display is None else q_display)

    def _frame(self, t: float, state: DesiredState, q: np.ndarray) -> None:
        """The 3D view: the robot at ``q`` (the simulated one with physics), targets, desired forces
        (in the world: the contact's ``rotation``, the sole of the desired posture for a foot)."""
        if self._geoms is not None:
            model, data, gmodel, gdata = self._geoms
            pin.forwardKinematics(model, data, q)
            pin.updateGeometryPlacements(model, data, gmodel, gdata)
            poses = self._next_row(self._tables["robot_frames"], t).reshape(-1, 7)   # [x y z qx qy qz qw] each
            for i, M in enumerate(gdata.oMg):
                poses[i, :3] = M.translation
                self._rotations[i] = M.rotation
            poses[:, 3:] = matrices_to_xyzw(self._rotations)
        for name in self.robot.effectors:
            c, e = state.contacts[name], state.effectors[name]
            self._put(f"world/effectors/{name}/target", "point", t, vector(e.target))
            f = np.asarray(c.rotation, float) @ vector(c.force_desired) if c.enabled else np.zeros(3)
            self._put(f"world/contacts/{name}/force", "arrow", t, np.concatenate([vector(e.desired), ARROW_SCALE * f]))

    # --- static content --------------------------------------------------------------------
    def _log_meshes(self) -> None:
        _, _, gmodel, _ = self._geoms
        for g in gmodel.geometryObjects:
            entity = f"world/robot/{g.name}"
            color = (np.clip(np.asarray(g.meshColor, float), 0, 1) * 255).astype(np.uint8)
            kind = g.meshPath.upper()
            if kind == "CYLINDER":
                self.rec.log(entity, rr.Cylinders3D(lengths=[2 * g.geometry.halfLength], radii=[g.geometry.radius],
                                                    colors=[color]), static=True)
            elif kind == "BOX":
                self.rec.log(entity, rr.Boxes3D(half_sizes=[g.geometry.halfSide], colors=[color]), static=True)
            elif Path(g.meshPath).exists():
                scale = np.asarray(g.meshScale, float)
                target = entity if np.allclose(scale, 1.0) else f"{entity}/mesh"
                if target != entity:
                    self.rec.log(target, rr.Transform3D(scale=scale), static=True)
                self.rec.log(target, rr.Asset3D(path=g.meshPath, albedo_factor=color), static=True)

    def _log_world_object(self, i: int, obj) -> None:
        """The object's box as the simulator builds it (``sim.world.wall_frame`` for walls)."""
        if obj.type == "wall":
            from seiko_teleop.sim.world import wall_frame  # the same geometry as the physics

            R, centre = wall_frame(obj)
            half = [obj.size[0] / 2, obj.size[1] / 2, obj.thickness / 2]
        else:
            R = rpy_to_matrix(obj.rpy)
            centre, half = np.asarray(obj.position, float), np.asarray(obj.size, float) / 2
        self.rec.log(f"world/env/{i}", rr.Boxes3D(half_sizes=[half], centers=[centre],
                                                   quaternions=[matrix_to_xyzw(R)], colors=[[150, 120, 90, 200]],
                                                   fill_mode="solid", labels=[obj.type]), static=True)


@lru_cache(maxsize=2)
def _visual_model(urdf_path: str, package_dir: str):
    """Pinocchio model and visual geometry of the URDF (cached; meshes resolved from package_dir)."""
    model, _, visual = pin.buildModelsFromUrdf(urdf_path, package_dirs=[package_dir],
                                               root_joint=pin.JointModelFreeFlyer())
    return model, model.createData(), visual, pin.GeometryData(visual)


def default_blueprint(effectors: list[str]) -> rrb.Blueprint:
    """3D view beside the contact-force timelines; torques, positions, timing and the scenario in tabs."""
    forces = [rrb.TimeSeriesView(origin=f"/contacts/{n}/force", name=f"{n} force (N)") for n in effectors]
    details = rrb.Tabs(
        rrb.TimeSeriesView(origin="/contacts", contents="/contacts/*/torque/**", name="torques (N·m)"),
        rrb.TimeSeriesView(origin="/contacts", contents="/contacts/*/enabled", name="enabled"),
        rrb.TimeSeriesView(origin="/contacts", contents="/contacts/*/cop/**", name="CoP (m)"),
        rrb.TimeSeriesView(origin="/joints", name="torque ratio"),
        rrb.TimeSeriesView(origin="/effectors", name="effector positions (m)"),
        rrb.TimeSeriesView(origin="/robot/base", name="base (m)"),
        rrb.TimeSeriesView(origin="/timing", name="timing (ms)"),
        rrb.TextLogView(origin="/events", name="events"),
        rrb.TextDocumentView(origin="/scenario", name="scenario"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(origin="/world", name="robot"), rrb.Vertical(*forces),
                       details, column_shares=[3, 2, 2]),
        rrb.TimePanel(timeline=TIMELINE),
    )


SCALAR_CONTENTS = ("/contacts/**", "/effectors/**", "/robot/**", "/timing/**", "/joints/**")


class RecordingReader:
    """Read an ``.rrd`` back (tests, analysis) through a local Rerun server.

    >>> with RecordingReader("run.rrd") as rec:
    ...     df = rec.dataframe()          # pandas, one row per sim_time, scalar series only
    ...     cols = rec.columns()          # every column name

    Columns are named ``"<entity>:<Archetype>:<field>"``, e.g.
    ``"/contacts/left_foot/force/desired:Scalars:scalars"``. Reading the 3D view's entities as a
    dataframe repeats the static meshes on every row: select them by name, not with ``/**``.
    """

    def __init__(self, path: str | Path):
        self.path = str(path)

    def __enter__(self):
        self._server = rr.server.Server(datasets={"run": [self.path]})
        self._dataset = self._server.__enter__().client().get_dataset("run")
        return self

    def __exit__(self, *exc):
        self._server.__exit__(*exc)

    def columns(self) -> list[str]:
        """Names of every component column in the recording."""
        return [c.name for c in self._dataset.schema().component_columns()]

    def entities(self) -> set[str]:
        return {c.entity_path for c in self._dataset.schema().component_columns()}

    def dataframe(self, contents=SCALAR_CONTENTS):
        """Rows indexed by ``sim_time`` (a timedelta column) for the entity-path expressions ``contents``."""
        return self._dataset.filter_contents(list(contents) if not isinstance(contents, str) else contents) \
            .reader(index=TIMELINE).to_pandas()
