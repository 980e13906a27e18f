"""A robot drawn in viser from its URDF meshes, posed by a Pinocchio configuration ``q``.

Everything comes from the bus: the URDF text of ``P/robot/info`` (``model.urdf``) and each mesh's
bytes from ``P/robot/mesh`` by the URI the URDF writes (``package://…``), so the UI needs no copy
of the robot's files.

viser's ``ViserUrdf`` needs yourdfpy (an optional extra of viser 1.1, not installed here) and its
actuated-joint order; posing the meshes with Pinocchio's own forward kinematics takes the
project's ``q`` (``[x y z, qx qy qz qw, joints…]``, Pinocchio layout) as it is, floating base
included, so there is no joint-order map to get wrong.

Scene layout: ``<root>/j<joint id>`` is a frame per joint placed in the world (``oMi``); each
visual geometry is a child mesh at its fixed placement in that joint's frame. One update moves only
the joint frames (one per joint), and only when the posture moved by more than ``TOLERANCE``: viser
renders on demand, so an idle robot costs the browser nothing.

The meshes are simplified by vertex clustering (``cell`` m): a 159 k-triangle robot becomes ≈ 71 k at
1 cm, which keeps software WebGL (headless Chromium, machines without a GPU) responsive; the
translucent ghost uses 2 cm (28 k).
"""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import trimesh
import viser

from seiko_teleop.web.frames import mat_to_wxyz

TOLERANCE = 1e-3          # rad or m: smaller posture changes are not sent to the browsers
DEFAULT_RGBA = (0.9, 0.9, 0.9, 1.0)     # pinocchio's default visual colour
_VISUALS: dict[str, list] = {}
_MESHES: dict[tuple[str, str, float], tuple[np.ndarray, np.ndarray] | None] = {}
_BYTES: dict[tuple[str, str], bytes | None] = {}     # (robot, URI) → the file, fetched once
MeshSource = Callable[[str], "bytes | None"]      # mesh URI → its file's bytes (``P/robot/mesh``), or None


@dataclass(frozen=True)
class Visual:
    """One ``<visual>`` of the URDF: its link, origin in the link frame, shape and colour."""

    name: str
    link: str
    origin: pin.SE3
    shape: str                      # "mesh" | "box" | "cylinder" | "sphere"
    uri: str | None                 # mesh: the URI as the URDF writes it
    scale: tuple[float, float, float]
    size: tuple[float, ...]         # box: full lengths; cylinder: (radius, length); sphere: (radius,)
    rgba: tuple[float, float, float, float]


def _floats(text: str | None, default: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split()) if text else default


def urdf_visuals(urdf: str) -> list[Visual]:
    """Every ``<visual>`` element of the URDF text with its material colour (inline or a named
    top-level material).

    Parsed from the XML rather than with ``pinocchio.buildGeomFromUrdf``, which also builds a
    collision BVH per mesh (seconds on a full humanoid) that a display does not need.
    """
    if urdf in _VISUALS:
        return _VISUALS[urdf]
    root = ET.fromstring(urdf)

    def colour(material) -> tuple | None:
        c = material.find("color") if material is not None else None
        return _floats(c.get("rgba"), DEFAULT_RGBA) if c is not None else None
    named = {m.get("name"): colour(m) for m in root.findall("material")}
    out = []
    for link in root.iter("link"):
        for i, el in enumerate(link.findall("visual")):
            geom = el.find("geometry")
            if geom is None or len(geom) == 0:
                continue
            g, origin = geom[0], el.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0))
            rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0))
            mat = el.find("material")
            rgba = (colour(mat) or named.get(mat.get("name"))) if mat is not None else None
            uri, size = None, ()
            if g.tag == "mesh":
                uri = g.get("filename")
            elif g.tag == "box":
                size = _floats(g.get("size"), (0.1, 0.1, 0.1))
            elif g.tag == "cylinder":
                size = (float(g.get("radius")), float(g.get("length")))
            elif g.tag == "sphere":
                size = (float(g.get("radius")),)
            else:
                continue
            out.append(Visual(f"{link.get('name')}_{i}", link.get("name"),
                              pin.SE3(pin.rpy.rpyToMatrix(np.array(rpy)), np.array(xyz)), g.tag, uri,
                              _floats(g.get("scale"), (1.0, 1.0, 1.0)), size, tuple(rgba or DEFAULT_RGBA)))
    _VISUALS[urdf] = out
    return out


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering simplification: merge the vertices of each ``cell``-sized voxel (their
    mean), drop the faces that collapse and the duplicates."""
    if cell <= 0 or len(faces) == 0:
        return vertices, faces
    k = np.floor(vertices / cell).astype(np.int64)
    k -= k.min(axis=0)
    span = k.max(axis=0) + 1
    _, inverse = np.unique((k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2], return_inverse=True)
    n = int(inverse.max()) + 1
    merged = np.zeros((n, 3))
    np.add.at(merged, inverse, vertices)
    merged /= np.bincount(inverse, minlength=n)[:, None]
    f = inverse[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    s = np.sort(f, axis=1).astype(np.int64)
    _, first = np.unique((s[:, 0] * n + s[:, 1]) * n + s[:, 2], return_index=True)
    return merged, f[np.sort(first)]


def _mesh(robot: str, uri: str, fetch: MeshSource, scale, cell: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The simplified mesh of ``uri`` (the file fetched once per robot and URI, simplified once per
    cell); None if unavailable (no answer: asked again next time; a file trimesh cannot read: not)."""
    key = (robot, uri, float(cell))
    if key not in _MESHES:
        if _BYTES.get((robot, uri)) is None:
            _BYTES[robot, uri] = fetch(uri)
        data = _BYTES[robot, uri]
        if data is None:
            return None
        loaded = None
        if data:
            try:
                loaded = trimesh.load(io.BytesIO(data), file_type=uri.rsplit(".", 1)[-1].lower(), force="mesh",
                                      process=False)
            except (ValueError, KeyError, IndexError, TypeError):
                loaded = None
        if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
            vertices = np.asarray(loaded.vertices, float) * np.asarray(scale, float)
            _MESHES[key] = cluster_vertices(vertices, np.asarray(loaded.faces, np.int64), cell)
        else:
            _MESHES[key] = None
    return _MESHES[key]


def _visual_meshes(robot, fetch: MeshSource, cell: float) -> list:
    """``(name, parent joint, placement in the joint frame, (vertices, faces) or None, visual)``."""
    out = []
    model = robot.model
    for v in urdf_visuals(robot.urdf):
        if not model.existFrame(v.link):
            continue
        frame = model.frames[model.getFrameId(v.link)]
        mesh = _mesh(robot.name, v.uri, fetch, v.scale, cell) if v.shape == "mesh" and v.uri else None
        out.append((v.name, int(frame.parentJoint), frame.placement * v.origin, mesh, v))
    return out


class RobotMeshes:
    """The robot's visual meshes under ``root``; :meth:`update` poses them from ``q``.

    The joint frames form the kinematic tree (``<root>/j1/j2/…``), each placed relative to its
    parent (``liMi``), so an update sends only the joints that moved (the free-flyer is ``j1``).
    ``color``/``opacity`` override the URDF colours (the translucent ghost of the desired posture).
    ``robot``: a :class:`web.robot_model.RobotView`; ``fetch``: the mesh bytes of a URI.
    """

    def __init__(self, server: viser.ViserServer, robot, fetch: MeshSource, root: str,
                 color: tuple[int, int, int] | None = None, opacity: float | None = None, cell: float = 0.01):
        model = self.model = robot.model
        self.data = model.createData()
        self.root = root
        self._last_q: np.ndarray | None = None
        self._root = server.scene.add_frame(root, show_axes=False)
        paths = {0: root}
        self._frames: dict[int, viser.FrameHandle] = {}
        self._q_slices: dict[int, slice] = {}
        for j in range(1, model.njoints):
            paths[j] = f"{paths[model.parents[j]]}/j{j}"
            self._frames[j] = server.scene.add_frame(paths[j], show_axes=False)
            jm = model.joints[j]
            self._q_slices[j] = slice(jm.idx_q, jm.idx_q + jm.nq)
        self.triangles = 0
        for name, joint, placement, mesh, visual in _visual_meshes(robot, fetch, cell):
            rgb = tuple(int(255 * min(max(c, 0.0), 1.0)) for c in visual.rgba[:3]) if color is None else color
            kw = dict(wxyz=mat_to_wxyz(placement.rotation), position=placement.translation)
            node = f"{paths[joint]}/{name}"
            if mesh is not None:
                server.scene.add_mesh_simple(node, np.asarray(mesh[0], np.float32), np.asarray(mesh[1], np.uint32),
                                             color=rgb, opacity=opacity, cast_shadow=False, receive_shadow=False,
                                             **kw)
                self.triangles += len(mesh[1])
            elif visual.shape == "box":
                server.scene.add_box(node, color=rgb, dimensions=visual.size, opacity=opacity,
                                     cast_shadow=False, receive_shadow=False, **kw)
            elif visual.shape == "cylinder":
                server.scene.add_cylinder(node, radius=visual.size[0], height=visual.size[1], color=rgb,
                                          opacity=opacity, cast_shadow=False, receive_shadow=False, **kw)
            elif visual.shape == "sphere":
                server.scene.add_icosphere(node, radius=visual.size[0], color=rgb, opacity=opacity,
                                           cast_shadow=False, receive_shadow=False, **kw)

    @property
    def visible(self) -> bool:
        return self._root.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self._root.visible = bool(value)

    def update(self, q) -> bool:
        """Pose the meshes from ``q`` (nq, Pinocchio layout). Returns False if ``q`` is unusable."""
        q = np.asarray(q, float)
        if q.shape != (self.model.nq,) or not np.all(np.isfinite(q)):
            return False
        last = self._last_q
        moved = np.ones(len(q), bool) if last is None else np.abs(q - last) > TOLERANCE
        if not moved.any():
            return True
        q = q.copy()
        q[3:7] /= max(np.linalg.norm(q[3:7]), 1e-12)
        pin.forwardKinematics(self.model, self.data, q)
        sent = last.copy() if last is not None else q.copy()
        for j, frame in self._frames.items():
            sl = self._q_slices[j]
            if last is not None and not moved[sl].any():
                continue
            M = self.data.liMi[j]
            frame.wxyz = mat_to_wxyz(M.rotation)
            frame.position = M.translation.copy()
            sent[sl] = q[sl]
        self._last_q = sent
        return True
