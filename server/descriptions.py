"""The description messages of the bus, built once here from the robot and the world:
``P/robot/info`` (with the drawable model), ``P/robot/mesh`` (mesh bytes by URI), ``P/robot/world``
(the scenario's objects and their boxes) and ``P/control/info`` (what the control node accepts).

A front end (the browser UI) needs nothing of the project's model code: it builds the kinematics
from the URDF text (Pinocchio, free-flyer base: the same joint order), poses the effector frames
from their placement on a joint, fetches each mesh by the URI the URDF names, and draws each world
object as the box given here (the simulator's own geometry, :func:`sim.world.wall_frame`).
Units: m, rad, N; quaternions ``xyzw`` (docs/conventions.md).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from seiko_teleop.server.messages import (
    ControlInfo,
    EffectorInfo,
    FramePlacement,
    RobotDescription,
    RobotModelDescription,
    SensorLayoutDescription,
    WorldMessage,
    WorldShape,
)
from seiko_teleop.server.protocol import PROTOCOL, error_reply
from seiko_teleop.server.rotations import matrix_to_xyzw


def effector_infos(robot) -> list[EffectorInfo]:
    """The effectors of a loaded robot (or of a parsed robot config), in config order."""
    return [EffectorInfo.of(e) for e in robot.effectors.values()]


def mesh_files(robot) -> dict[str, Path]:
    """Mesh URI (as the URDF writes it) → file, for every ``<visual>`` mesh of the robot's URDF."""
    from seiko_teleop.sim.urdf import resolve_uri

    root = ET.parse(robot.urdf_path).getroot()
    uris = {m.get("filename") for v in root.iter("visual") for m in v.iter("mesh")} - {None}
    return {u: resolve_uri(u, robot.package_dir, Path(robot.urdf_path).parent) for u in sorted(uris)}


def model_description(robot) -> RobotModelDescription:
    model = robot.model
    frames = {}
    for name, fid in robot.frame_ids.items():
        f = model.frames[fid]
        frames[name] = FramePlacement(joint=model.names[f.parentJoint],
                                      position=tuple(map(float, f.placement.translation)),
                                      quaternion=tuple(map(float, matrix_to_xyzw(f.placement.rotation))))
    return RobotModelDescription(urdf=Path(robot.urdf_path).read_text(encoding="utf-8"), base="free_flyer",
                                 meshes=sorted(mesh_files(robot)), frames=frames,
                                 q_default=[float(x) for x in robot.q_default])


def robot_description(robot, layout, epoch: int, scenario: str | None,
                      model: RobotModelDescription | None = None) -> dict:
    """The ``P/robot/info`` JSON (``model``: :func:`model_description`, built once by the caller)."""
    return RobotDescription(
        protocol=PROTOCOL, robot=robot.name, joint_names=list(robot.joint_names), effectors=effector_infos(robot),
        sensor_layout=SensorLayoutDescription.model_validate(layout.describe()), control_dt=robot.dt,
        epoch=epoch, scenario=scenario, model=model or model_description(robot)).to_json()


def mesh_reply(files: dict[str, Path], request) -> bytes | dict:
    """The bytes of the mesh ``request["uri"]`` names, or an error reply (``not_found`` for a URI the
    URDF does not name: only those files are served)."""
    uri = request.get("uri") if isinstance(request, dict) else None
    if not isinstance(uri, str):
        return error_reply("uri", "a JSON object {\"uri\": <a mesh URI of P/robot/info model.meshes>} is required")
    path = files.get(uri)
    if path is None:
        return error_reply("uri", f"not a mesh of this robot: {uri!r}", "not_found")
    try:
        return path.read_bytes()
    except OSError as exc:
        return error_reply("uri", f"{uri}: {exc.strerror}", "unavailable")


def world_shapes(objects) -> list[WorldShape]:
    """Each world object (``sim.spec.Wall`` / ``Box`` or its dict) as the box the simulator builds
    for it (:func:`sim.world.object_box`): full edge lengths, centre and orientation in the world."""
    from seiko_teleop.sim.world import object_box, parse_world

    out = []
    for obj in parse_world(objects):
        size, R, centre = object_box(obj)
        out.append(WorldShape(type=obj.type, size=tuple(map(float, size)), position=tuple(map(float, centre)),
                              quaternion=tuple(map(float, matrix_to_xyzw(R)))))
    return out


def world_message(objects) -> dict:
    """The ``P/robot/world`` JSON of a scenario's world list."""
    objects = list(objects)
    entries = [o if isinstance(o, dict) else o.model_dump(mode="json") for o in objects]
    return WorldMessage(protocol=PROTOCOL, world=entries, shapes=world_shapes(objects)).to_json()


def control_info(robot) -> dict:
    """The ``P/control/info`` JSON: the live modes, the shipped scenarios ``reset`` accepts and the
    ``move`` speed bounds of this robot's config."""
    from seiko_teleop.server.nodes.commands import LIVE_MODES
    from seiko_teleop.server.scenario import list_scenarios

    vmax = robot.commands.max_velocity
    return ControlInfo(protocol=PROTOCOL, robot=robot.name, modes=list(LIVE_MODES),
                       scenarios=[s.name for s in list_scenarios()], max_speed=float(vmax[0]),
                       max_angular_speed=float(vmax[1])).to_json()
