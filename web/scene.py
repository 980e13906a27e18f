"""The 3D scene: the simulated robot, the retargeted ghost, the world, contact forces, CoPs, targets.

Everything is created once; :meth:`SceneView.update` mutates ``.position`` / ``.wxyz`` / ``.points``
/ ``.visible`` from the latest bus payloads. Nodes live on the server's shared scene, so every
browser sees the same thing.

Forces are drawn at 1 mm/N (``FORCE_SCALE``) as arrows whose head is on the contact point (the force
the environment applies on the robot there; a foot's arrow comes up from under the floor, which is
see-through, instead of hiding inside the leg). The control state gives them
in the contact frame (sole frame for feet, the world-fixed contact frame for hands) with that
frame's world ``rotation``; the contact point is taken from the simulated robot (``truth`` q).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import viser

from seiko_teleop.server.messages import WorldShape
from seiko_teleop.web.frames import as_rotation, xyzw_to_wxyz
from seiko_teleop.web.robot_meshes import MeshSource, RobotMeshes
from seiko_teleop.web.robot_model import RobotView
from seiko_teleop.web.targets import TargetGizmos

FORCE_SCALE = 0.001           # m per N
DESIRED_RGB = (40, 110, 235)  # desired force / CoP: blue
MEASURED_RGB = (245, 140, 20) # measured force / CoP: orange
GHOST_RGB = (90, 170, 255)
UPDATE_TOL = 0.002            # m: smaller changes of an arrow are not sent (the browser renders on demand)
WORLD_RGB = (170, 160, 140)

#: A contact is drawn with forces while in one of these phases.
ACTIVE_PHASES = ("enabling", "enabled", "disabling")


class SceneView:
    """Owns every scene node; ``send`` queues a teleop command (the gizmos use it); ``fetch`` gives
    a mesh's bytes by URI (``P/robot/mesh``)."""

    def __init__(self, server: viser.ViserServer, robot: RobotView, fetch: MeshSource, send,
                 ghost_opacity: float = 0.25):
        self.server = server
        self.robot = robot
        scene = server.scene
        scene.set_up_direction("+z")
        scene.configure_default_lights(enabled=True, cast_shadow=False)   # shadows cost software WebGL a lot
        scene.add_grid("/floor", width=6.0, height=6.0, plane="xy", cell_size=0.25, section_size=1.0)
        self.body = RobotMeshes(server, robot, fetch, "/robot")
        self.ghost = RobotMeshes(server, robot, fetch, "/ghost", color=GHOST_RGB, opacity=ghost_opacity, cell=0.02)
        self.ghost.visible = False
        self._data = robot.model.createData()
        self._world_nodes: list = []
        self.world: list[dict] = []           # the P/robot/world entries (docs/scenarios.md)
        self._arrows: dict[tuple[str, str], viser.SceneNodeHandle] = {}
        self._cops: dict[tuple[str, str], viser.SceneNodeHandle] = {}
        for name, eff in robot.effectors.items():
            for kind, rgb, radius in (("desired", DESIRED_RGB, 0.006), ("measured", MEASURED_RGB, 0.010)):
                self._arrows[name, kind] = scene.add_arrows(
                    f"/forces/{name}/{kind}", np.zeros((1, 2, 3)) + [[[0, 0, 0], [0, 0, 0.01]]], rgb,
                    shaft_radius=radius, head_radius=2.5 * radius, head_length=0.03, visible=False)
                if eff.kind == "plane":
                    self._cops[name, kind] = scene.add_icosphere(
                        f"/cop/{name}/{kind}", radius=0.012 if kind == "measured" else 0.009, color=rgb,
                        visible=False, cast_shadow=False)
        self.targets = TargetGizmos(server, list(robot.effectors), send)
        # the camera frames the robot at its size: the view is set for a base 1.05 m above the soles
        s = float(robot.q_default[2]) / 1.05
        server.initial_camera.position = (2.1 * s, -1.7 * s, 1.55 * s)
        server.initial_camera.look_at = (0.15 * s, 0.0, 0.75 * s)

    # --- world -------------------------------------------------------------------------------------
    def set_world(self, objects: list[dict], shapes: list[WorldShape]) -> None:
        """Replace the environment objects (``P/robot/world``: the entries and, in the same order,
        the boxes the simulator builds for them)."""
        for node in self._world_nodes:
            node.remove()
        self.world = list(objects)
        self._world_nodes = [self.server.scene.add_box(
            f"/world/{i}_{shape.type}", color=WORLD_RGB, opacity=0.6 if shape.type == "wall" else 0.85,
            dimensions=shape.size, wxyz=xyzw_to_wxyz(shape.quaternion), position=shape.position)
            for i, shape in enumerate(shapes)]

    # --- per frame ---------------------------------------------------------------------------------
    def update(self, truth: dict | None, state: dict | None, show_ghost: bool = True) -> None:
        with self.server.atomic():
            q = None
            if truth is not None and truth.get("q") is not None:
                q = np.asarray(truth["q"], float)
                if not self.body.update(q):
                    q = None
            if state is not None and show_ghost and state.get("q_desired") is not None:
                self.ghost.visible = self.ghost.update(state["q_desired"])
            else:
                self.ghost.visible = False
            self._update_forces(q, state)
            self.targets.update(state)

    def _frame_poses(self, q: np.ndarray | None) -> dict[str, pin.SE3]:
        if q is None:
            return {}
        q = q.copy()
        q[3:7] /= max(np.linalg.norm(q[3:7]), 1e-12)
        pin.forwardKinematics(self.robot.model, self._data, q)
        return self.robot.frame_poses(self._data)

    def _update_forces(self, q: np.ndarray | None, state: dict | None) -> None:
        poses = self._frame_poses(q)
        contacts = (state or {}).get("contacts") or {}
        for name in self.robot.effectors:
            c = contacts.get(name) or {}
            pose = poses.get(name)
            active = pose is not None and c.get("phase", "enabled" if c.get("enabled") else "disabled") in ACTIVE_PHASES
            R = as_rotation(c.get("rotation"))
            if R is None and pose is not None:
                R = pose.rotation
            for kind in ("desired", "measured"):
                arrow = self._arrows[name, kind]
                f = c.get(f"force_{kind}")
                ok = active and f is not None and len(f) >= 3 and np.all(np.isfinite(f[:3]))
                if ok:      # drawn ending at the contact point: the environment pushes the robot there
                    end = pose.translation
                    start = end - FORCE_SCALE * (R @ np.asarray(f[:3], float))
                    ok = np.linalg.norm(end - start) > 1e-4
                    if ok:
                        points = np.array([[start, end]], np.float32)
                        if not np.allclose(arrow.points, points, atol=UPDATE_TOL):
                            arrow.points = points
                arrow.visible = bool(ok)
                cop_node = self._cops.get((name, kind))
                if cop_node is not None:
                    cop = c.get(f"cop_{kind}")
                    show = active and cop is not None and len(cop) == 2 and np.all(np.isfinite(cop))
                    if show:
                        p = pose.translation + R @ np.array([cop[0], cop[1], 0.0])
                        if not np.allclose(cop_node.position, p, atol=UPDATE_TOL / 2):
                            cop_node.position = p
                    cop_node.visible = bool(show)

