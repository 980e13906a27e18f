"""A robot drawn in viser from its URDF meshes, posed by a Pinocchio configuration ``q``.

viser's ``ViserUrdf`` needs yourdfpy (an optional extra of viser 1.1, not installed here) and its
actuated-joint order; posing the meshes with Pinocchio's own forward kinematics takes the
project's ``q`` (``[x y z, qx qy qz qw, joints…]``, Pinocchio layout) as it is, floating base
included, so there is no joint-order map to get wrong.

Scene layout: ``<root>/j<joint id>`` is a frame per joint placed in the world (``oMi``); each
visual geometry is a child mesh at its fixed placement in that joint's frame. One update moves only
the joint frames (33 on Talos), and only when the posture moved by more than ``TOLERANCE``: viser
renders on demand, so an idle robot costs the browser nothing.

The meshes are simplified by vertex clustering (``cell`` m): Talos' 159 k triangles become ≈ 71 k at
1 cm, which keeps software WebGL (headless Chromium, machines without a GPU) responsive; the
translucent ghost uses 2 cm (28 k).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh
import viser

from web.frames import mat_to_wxyz

TOLERANCE = 1e-3          # rad or m: smaller posture changes are not sent to the browsers
_CACHE: dict[tuple[str, str, float], list] = {}


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering simplification: merge the vertices of each ``cell``-sized voxel (their
    mean), drop the faces that collapse and the duplicates."""
    if cell <= 0 or len(faces) == 0:
        return vertices, faces
    keys = np.floor(vertices / cell).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    merged = np.zeros((inverse.max() + 1, 3))
    np.add.at(merged, inverse, vertices)
    merged /= np.bincount(inverse)[:, None]
    f = inverse[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return merged, f[np.sort(first)]


def _visual_meshes(model: pin.Model, urdf_path: Path, package_dir: Path, cell: float) -> list:
    """``(name, parent joint, placement, (vertices, faces) or None, primitive, rgba)`` per visual geometry."""
    key = (str(urdf_path), str(package_dir), float(cell))
    if key in _CACHE:
        return _CACHE[key]
    visual = pin.buildGeomFromUrdf(model, str(urdf_path), pin.GeometryType.VISUAL,
                                   package_dirs=[str(package_dir)])
    out = []
    for g in visual.geometryObjects:
        rgba = np.clip(np.asarray(g.meshColor, float), 0, 1)
        mesh, prim = None, None
        path = Path(g.meshPath)
        if path.suffix and path.exists():
            loaded = trimesh.load(str(path), force="mesh")
            if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
                vertices = np.asarray(loaded.vertices, float) * np.asarray(g.meshScale, float)
                mesh = cluster_vertices(vertices, np.asarray(loaded.faces), cell)
        else:
            prim = g.geometry
        out.append((g.name, int(g.parentJoint), pin.SE3(g.placement), mesh, prim, rgba))
    _CACHE[key] = out
    return out


class RobotMeshes:
    """The robot's visual meshes under ``root``; :meth:`update` poses them from ``q``.

    The joint frames form the kinematic tree (``<root>/j1/j2/…``), each placed relative to its
    parent (``liMi``), so an update sends only the joints that moved (the free-flyer is ``j1``).
    ``color``/``opacity`` override the URDF colours (the translucent ghost of the desired posture).
    """

    def __init__(self, server: viser.ViserServer, model: pin.Model, urdf_path: Path, package_dir: Path,
                 root: str, color: tuple[int, int, int] | None = None, opacity: float | None = None,
                 cell: float = 0.01):
        self.model = model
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
        for name, joint, placement, mesh, prim, rgba in _visual_meshes(model, urdf_path, package_dir, cell):
            rgb = tuple(int(255 * c) for c in rgba[:3]) if color is None else color
            kw = dict(wxyz=mat_to_wxyz(placement.rotation), position=placement.translation)
            node = f"{paths[joint]}/{name}"
            if mesh is not None:
                server.scene.add_mesh_simple(node, np.asarray(mesh[0], np.float32), np.asarray(mesh[1], np.uint32),
                                             color=rgb, opacity=opacity, cast_shadow=False, receive_shadow=False,
                                             **kw)
                self.triangles += len(mesh[1])
            elif prim is not None and hasattr(prim, "halfSide"):
                server.scene.add_box(node, color=rgb, dimensions=2 * np.asarray(prim.halfSide), opacity=opacity,
                                     cast_shadow=False, receive_shadow=False, **kw)
            elif prim is not None and hasattr(prim, "halfLength"):
                server.scene.add_cylinder(node, radius=float(prim.radius), height=2 * float(prim.halfLength),
                                          color=rgb, opacity=opacity, cast_shadow=False, receive_shadow=False,
                                          **kw)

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
