"""The MuJoCo model of the robot, built from the controller's own robot description.

:func:`build_model` reads the same URDF (``robot.urdf_path``) the Pinocchio model comes from and
places every effector element at the Pinocchio frame placement relative to its parent joint, so the
two models share joints, links and effector frames by construction:

- a free joint on the root link; the URDF's joints; URDF inertias (``balanceinertia``);
- one **position servo** per actuated joint: ``kp`` = configured stiffness K (× ``stiffness_scale``),
  ``kv`` = the config's ``[joints.damping]`` if it has one, else ``kp · servo_damping_time`` (or the
  damping ratio ``SimOptions.servo_dampratio``); a scenario's ``servo_damping_time`` overrides both,
  ``forcerange`` = ± URDF effort, rotor armature
  ``rotorInertia · gear²`` from the SRDF on the joint; joint dry friction off, URDF viscous damping kept;
- a thin **box** on each sole (``plane`` effector): the configured sole rectangle, between the sole
  plane and ``sole_thickness`` above it, so the sole frame is at the contact surface;
- a **sphere** (``contact_radius``) centred on each hand contact frame (``point`` effector), on a
  massless welded body of that frame's name;
- link collision meshes (unique mesh names) that collide with the floor only (fall detection);
  feet and hands use only their box / sphere; no self-collision;
- sensors: force + torque at each foot's F/T frame (``ft_sensor_frame``), force at each hand
  contact body, a base IMU (framequat, gyro), joint positions and velocities (see :mod:`sim.sensors`).

MuJoCo's quaternions are ``[w x y z]``; the conversion happens here and in :mod:`sim.sensors` only.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import mujoco
import numpy as np
import pinocchio as pin

from seiko_teleop.sim.options import SimOptions
from seiko_teleop.sim.plant import joint_table, link_table, resolve_model_error
from seiko_teleop.sim.spec import ModelError
from seiko_teleop.sim.urdf import find_srdf, kinematic_urdf_text, link_geometry, rotor_armature
from seiko_teleop.sim.world import BODY_BIT, CONTACT_BIT, add_environment, mat_to_mjquat

GEOM = mujoco.mjtGeom
SENS = mujoco.mjtSensor
OBJ = mujoco.mjtObj
IMU_SITE = "imu"


@dataclass
class SimEffector:
    """Where an effector lives in the MuJoCo model."""

    name: str
    kind: str                  # "plane" | "point"
    frame: str                 # Pinocchio frame (sole / hand contact)
    body: str                  # MuJoCo body carrying the sensor site
    geom: str                  # the contact geom (sole box / hand sphere)
    site: str                  # the sensor site
    #: plane: placement of the sensor site in the effector frame (moves the sensed wrench there)
    frame_from_site: pin.SE3 = field(default_factory=pin.SE3.Identity)


@dataclass
class SimModel:
    """A compiled model plus the index maps the simulation needs."""

    spec: mujoco.MjSpec
    model: mujoco.MjModel
    options: SimOptions
    joint_names: list[str]                 # Pinocchio order
    effectors: dict[str, SimEffector]
    #: every accepted body name -> (MuJoCo body id, link origin in that body's frame)
    links: dict[str, tuple[int, np.ndarray]]
    base_body: int
    geom_names_env: list[str]
    armature: np.ndarray                   # (n,) kg·m², Pinocchio order
    model_error: ModelError | None = None  # the resolved plant (preset filled in)
    qpos_adr: np.ndarray = field(init=False)
    dof_adr: np.ndarray = field(init=False)
    actuator_ids: np.ndarray = field(init=False)
    body_geom: np.ndarray = field(init=False)   # (ngeom,) bool: link geoms whose floor contact = fall

    def __post_init__(self):
        m = self.model
        jid = [mujoco.mj_name2id(m, OBJ.mjOBJ_JOINT, j) for j in self.joint_names]
        self.qpos_adr = np.array([m.jnt_qposadr[j] for j in jid])
        self.dof_adr = np.array([m.jnt_dofadr[j] for j in jid])
        self.actuator_ids = np.array([mujoco.mj_name2id(m, OBJ.mjOBJ_ACTUATOR, j) for j in self.joint_names])
        self.body_geom = (m.geom_contype & BODY_BIT).astype(bool)

    @property
    def free_qpos(self) -> int:
        return int(self.model.jnt_qposadr[self.model.body_jntadr[self.base_body]])

    def sensor_slice(self, name: str) -> slice:
        s = self.model.sensor(name)
        return slice(int(s.adr[0]), int(s.adr[0] + s.dim[0]))


def _quat(R: np.ndarray) -> np.ndarray:
    return mat_to_mjquat(R)


def _joint_body(spec: mujoco.MjSpec, model: pin.Model, joint_id: int) -> mujoco.MjsBody:
    """The MuJoCo spec body whose frame is Pinocchio joint ``joint_id``'s frame."""
    if joint_id == 1:                                  # the free flyer: the URDF root link
        return spec.worldbody.first_body()
    return spec.joint(model.names[joint_id]).parent


def _placement(model: pin.Model, frame: str) -> tuple[int, pin.SE3]:
    """Parent joint and placement in that joint's frame of a Pinocchio frame."""
    if not model.existFrame(frame):
        raise ValueError(f"frame {frame!r} is not in the robot model")
    f = model.frames[model.getFrameId(frame)]
    return f.parentJoint, f.placement


def _add_link_geometry(spec: mujoco.MjSpec, robot, opts: SimOptions, no_collide: set[str]) -> None:
    """URDF collision (and optionally visual) geometry with unique mesh names."""
    for i, lg in enumerate(link_geometry(robot.urdf_path, robot.package_dir)):
        if lg.kind == "visual" and not opts.visual_meshes:
            continue
        if lg.kind == "collision" and (not opts.body_collisions or lg.link in no_collide):
            continue
        body = spec.body(lg.link)
        if body is None:
            continue
        g = body.add_geom()
        g.name = f"{lg.link}_{lg.kind}_{i}"
        g.pos = lg.xyz
        g.quat = _quat(pin.rpy.rpyToMatrix(*lg.rpy))
        if lg.shape == "mesh":
            mesh = spec.add_mesh()
            mesh.name = g.name                      # unique: MuJoCo would merge equal basenames
            mesh.file = str(lg.file)
            mesh.scale = lg.scale
            g.type = GEOM.mjGEOM_MESH
            g.meshname = mesh.name
        elif lg.shape == "box":
            g.type, g.size = GEOM.mjGEOM_BOX, [0.5 * s for s in lg.size]
        elif lg.shape == "cylinder":
            g.type, g.size = GEOM.mjGEOM_CYLINDER, [lg.size[0], 0.5 * lg.size[1], 0]
        else:
            g.type, g.size = GEOM.mjGEOM_SPHERE, [lg.size[0], 0, 0]
        if lg.kind == "collision":
            g.contype, g.conaffinity, g.group = BODY_BIT, 0, 3
            g.condim = 3
            g.rgba = [0.5, 0.5, 0.9, 0.3]
        else:
            g.contype, g.conaffinity, g.group = 0, 0, 2


def _subtree_links(robot, joint_id: int) -> set[str]:
    """URDF links (Pinocchio BODY frames) attached to joint ``joint_id`` or any joint below it."""
    model = robot.model
    joints = set(model.subtrees[joint_id])
    return {f.name for f in model.frames if f.type == pin.FrameType.BODY and f.parentJoint in joints}


def _contact_geom(g: mujoco.MjsGeom, opts: SimOptions) -> None:
    g.contype, g.conaffinity, g.condim, g.group = CONTACT_BIT, 0, opts.contact_condim, 1
    g.friction = [opts.floor_friction, 0.005, 0.0001]   # the environment geom decides (priority)
    g.rgba = [0.9, 0.3, 0.2, 1.0]


def _add_effectors(spec: mujoco.MjSpec, robot, opts: SimOptions, payload) -> dict[str, SimEffector]:
    model = robot.model
    out: dict[str, SimEffector] = {}
    for e in robot.effectors.values():
        jid, X = _placement(model, e.frame)
        body = _joint_body(spec, model, jid)
        if e.kind == "plane":
            hx, hy = e.sole_half_size
            hz = 0.5 * opts.sole_thickness
            g = body.add_geom()
            g.name = f"{e.name}_sole"
            g.type, g.size = GEOM.mjGEOM_BOX, [hx, hy, hz]
            g.pos = X.translation + X.rotation @ np.array([0.0, 0.0, hz])
            g.quat = _quat(X.rotation)
            _contact_geom(g, opts)
            sjid, Xs = _placement(model, e.ft_sensor_frame)
            if sjid != jid:
                raise ValueError(f"effectors[{e.name}].ft_sensor_frame {e.ft_sensor_frame!r} must be on the "
                                 f"same joint as {e.frame!r} (the foot is one rigid body below its sensor)")
            site = body.add_site()
            site.name = f"{e.name}_ft"
            site.pos, site.quat = Xs.translation, _quat(Xs.rotation)
            for kind, suffix in ((SENS.mjSENS_FORCE, "force"), (SENS.mjSENS_TORQUE, "torque")):
                s = spec.add_sensor()
                s.name, s.type, s.objtype, s.objname = f"{e.name}_{suffix}", kind, OBJ.mjOBJ_SITE, site.name
            out[e.name] = SimEffector(e.name, e.kind, e.frame, body.name, g.name, site.name,
                                       frame_from_site=X.inverse() * Xs)
        else:
            cb = body.add_body()
            cb.name = e.frame
            cb.pos, cb.quat = X.translation, _quat(X.rotation)
            cb.mass = 0.0
            g = cb.add_geom()
            g.name = f"{e.name}_sphere"
            g.type, g.size = GEOM.mjGEOM_SPHERE, [e.contact_radius, 0, 0]
            _contact_geom(g, opts)
            site = cb.add_site()
            site.name = f"{e.name}_contact"
            s = spec.add_sensor()
            s.name, s.type, s.objtype, s.objname = f"{e.name}_force", SENS.mjSENS_FORCE, OBJ.mjOBJ_SITE, site.name
            out[e.name] = SimEffector(e.name, e.kind, e.frame, cb.name, g.name, site.name)
        if payload is not None and payload.effector == e.name:
            pb = body.add_body()
            pb.name = f"payload_{e.name}"
            # at the contact point, or at the body's origin (the joint that carries the effector)
            pb.pos = X.translation if payload.at == "contact" else np.zeros(3)
            pb.quat = _quat(X.rotation)
            pb.explicitinertial = True
            # the mass at the body's origin: left unset, MuJoCo's compiler places the inertial frame
            # at ``pos`` *inside* the body, i.e. at twice the offset from the parent (the contact
            # payload hung 0.445 m below the wrist instead of 0.222 m)
            pb.ipos, pb.iquat = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
            pb.mass = payload.mass
            r = 0.02                                    # m, inertia of a 2 cm ball of that mass
            pb.inertia = [0.4 * payload.mass * r * r] * 3
    return out


def _add_servos(spec: mujoco.MjSpec, robot, opts: SimOptions, err: ModelError) -> np.ndarray:
    armature = rotor_armature(find_srdf(robot), robot.joint_names, opts.default_armature)
    scale = err.stiffness_scale * joint_table(err.joint_stiffness_scale, robot.joint_names, 1.0,
                                              "model_error.joint_stiffness_scale")
    damping_time = err.servo_damping_time if err.servo_damping_time is not None else opts.servo_damping_time
    for i, j in enumerate(robot.joint_names):
        joint = spec.joint(j)
        if joint is None:
            raise ValueError(f"joint {j!r} of the robot model is not in the MuJoCo model")
        joint.armature = float(armature[i])
        joint.frictionloss = 0.0
        a = spec.add_actuator()
        a.name, a.target, a.trntype = j, j, mujoco.mjtTrn.mjTRN_JOINT
        kp = float(robot.stiffness[i] * scale[i])
        if err.servo_damping_time is None and robot.damping is not None:
            a.set_to_position(kp=kp, kv=float(robot.damping[i]))      # the config's servo D gain
        elif damping_time is not None:
            a.set_to_position(kp=kp, kv=kp * damping_time)
        else:
            a.set_to_position(kp=kp, dampratio=opts.servo_dampratio)
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-float(robot.effort_limit[i]), float(robot.effort_limit[i])]
        # MuJoCo's URDF import also clamps the joint's total actuator force at the URDF effort
        # (jnt_actfrcrange); left alone, a [joints.effort] override raised the actuator's range only:
        # the sensor read 70 N·m on arm_left_4 while 17.9 N·m reached the joint
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actfrcrange = a.forcerange
    return armature


def _link_map(model_mj: mujoco.MjModel, robot, opts: SimOptions, effectors) -> dict[str, tuple[int, np.ndarray]]:
    """Every URDF link (and effector frame) -> compiled body id and its origin in that body."""
    pm = robot.model
    root = model_mj.body(1).name
    out: dict[str, tuple[int, np.ndarray]] = {}
    for f in pm.frames:
        if f.type != pin.FrameType.BODY and f.name not in {e.frame for e in effectors.values()}:
            continue
        if f.parentJoint == 1:
            bid = model_mj.body(root).id
        else:
            bid = int(model_mj.joint(pm.names[f.parentJoint]).bodyid[0])
        out[f.name] = (bid, np.array(f.placement.translation))
    for alias, link in opts.body_aliases.items():
        if link in out:
            out[alias] = out[link]
    return out


def _scale_body(b: mujoco.MjsBody, s: float) -> None:
    """Mass and inertia of one spec body × ``s``."""
    b.mass = b.mass * s
    b.inertia = np.asarray(b.inertia) * s
    fi = np.asarray(b.fullinertia)
    if np.all(np.isfinite(fi)):
        b.fullinertia = fi * s


def _scale_masses(spec: mujoco.MjSpec, s: float) -> None:
    if s == 1.0:
        return
    for b in spec.bodies:
        if b.name != "world":
            _scale_body(b, s)


def _link_mass_errors(spec: mujoco.MjSpec, err: ModelError) -> None:
    """Per-link mass scales (after ``mass_scale``) and centre-of-mass offsets (link body frame)."""
    bodies = [b for b in spec.bodies if b.name != "world"]
    names = [b.name for b in bodies]
    if err.link_mass_scale:
        scale = link_table(err.link_mass_scale, names, 1.0, "model_error.link_mass_scale")
        for b, s in zip(bodies, scale):
            if s != 1.0:
                _scale_body(b, s)
    for link, offset in err.com_offset.items():
        b = spec.body(link)
        if b is None or link == "world":
            raise ValueError(f"model_error.com_offset.{link}: not a body of the simulated robot "
                             f"(links fused into their parent are not bodies)")
        b.ipos = np.asarray(b.ipos) + np.asarray(offset, float)


def build_model(robot, world: Iterable = (), model_error: ModelError | None = None,
                options: SimOptions | None = None) -> SimModel:
    """Build and compile the MuJoCo model of ``robot`` in ``world`` with ``model_error`` applied."""
    opts = options or SimOptions.from_robot(robot)
    err = resolve_model_error(robot, model_error)
    if err.payload is not None and err.payload.effector not in robot.effectors:
        raise ValueError(f"payload.effector: unknown effector {err.payload.effector!r}; "
                         f"known: {', '.join(robot.effectors)}")

    spec = mujoco.MjSpec.from_string(kinematic_urdf_text(robot.urdf_path))
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.discardvisual = False       # the geometry is ours (the URDF text had none)
    spec.modelname = robot.name
    o = spec.option
    o.timestep = opts.timestep
    o.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    o.impratio = opts.impratio
    o.gravity = [0.0, 0.0, -9.81]

    base = spec.worldbody.first_body()
    base.add_freejoint()
    site = base.add_site()
    site.name = IMU_SITE

    _scale_masses(spec, err.mass_scale)
    _link_mass_errors(spec, err)
    # feet and hands touch the world only through their box / sphere
    no_collide: set[str] = set()
    for e in robot.effectors.values():
        no_collide |= _subtree_links(robot, _placement(robot.model, e.frame)[0])
    _add_link_geometry(spec, robot, opts, no_collide)
    effectors = _add_effectors(spec, robot, opts, err.payload)
    armature = _add_servos(spec, robot, opts, err)

    for name in ("jointpos", "jointvel"):
        for j in robot.joint_names:
            s = spec.add_sensor()
            s.name = f"{name}_{j}"
            s.type = SENS.mjSENS_JOINTPOS if name == "jointpos" else SENS.mjSENS_JOINTVEL
            s.objtype, s.objname = OBJ.mjOBJ_JOINT, j
    for name, kind in (("imu_quat", SENS.mjSENS_FRAMEQUAT), ("imu_gyro", SENS.mjSENS_GYRO)):
        s = spec.add_sensor()
        s.name, s.type, s.objtype, s.objname = name, kind, OBJ.mjOBJ_SITE, IMU_SITE

    env = add_environment(spec, world, opts)
    m = spec.compile()
    links = _link_map(m, robot, opts, effectors)
    return SimModel(spec=spec, model=m, options=opts, joint_names=list(robot.joint_names), effectors=effectors,
                    links=links, base_body=m.body(base.name).id, geom_names_env=env, armature=armature,
                    model_error=err)
