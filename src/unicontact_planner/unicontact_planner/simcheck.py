"""MuJoCo outcome check of claimed successes (interfaces.md §6, `unicontact simcheck`).

Each successful result is dropped into MuJoCo (ROS-free; no planner code decides the
outcome):
- the robot from its URDF (MuJoCo's own URDF compiler: every link a body, visuals dropped,
  `package://` and relative meshes resolved as the planner resolves them) or its MJCF
  (`.xml`), its root body welded at the result's base pose (a floating hand is held by its
  arm), every hinge / slide joint at the returned value with a position actuator (the
  description's joint friction and damping dropped: the servo is the joint's controller);
- each actuator's target is the returned value plus the offset its stiffness needs to
  press every contact link by its planned force: tau = sum_i J_i^T f_i (J_i the
  translational Jacobian of contact i's link point), target = q + tau / kp. The stiffness
  kp_j = SimConfig.contact_stiffness x (largest lever of joint j to a contact)^2, so a
  contact force f of the plan corresponds to about f / contact_stiffness of travel;
- the object from the task's true shape (`object_geoms`: a mesh file, convex or split by
  CoACD into convex parts cached on disk; or a bench shape: MuJoCo's own sphere, box and
  cylinder, a hull's mesh, a union's parts), on a free joint, uniform density;
- gravity off, elliptic (circular) friction cones of the task's mu on every robot-object
  contact and the torsional friction of a 5 mm soft pad (SimConfig.patch_radius),
  several points per flat contact patch (multi-CCD; robot-robot contacts off:
  the planner checked self-collision), and the task's
  external wrench applied to the object as -w (xfrc_applied, torque moved from the task's
  com to MuJoCo's centre of mass). Squeeze and wrench ramp up together over `ramp_s`, then
  hold for `hold_s`.
Held = the object's com point moved < max_displacement and its orientation < max_rotation
at every step, and no robot geometry deeper than max_penetration in it.

Python API: `simulate(result, robot, geoms, wrench, mu, com)` -> SimOutcome;
`check_files(results.jsonl, tasks.jsonl)` -> the JSON of the command.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from unicontact_perception.errors import (InvalidInput, RobotModelError, UniContactError,
                                          UnknownRobot)

OBJECT_BODY = "unicontact_object"
ROBOT_CONTYPE, OBJECT_CONAFFINITY = 1, 1   # robot-object pairs only (module docstring)
CACHE_ENV = "UNICONTACT_CACHE"
ROBOT_RGBA, OBJECT_RGBA = [0.6, 0.6, 0.65, 1.0], [0.95, 0.55, 0.15, 1.0]


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings. Times [s], lengths [m], angles [deg]."""

    hold_s: float = 1.0
    ramp_s: float = 0.2
    timestep: float = 1e-3
    contact_stiffness: float = 1000.0    # [N/m] per contact, through the joints
    damping_time: float = 0.02           # actuator kv = damping_time x kp [s]
    max_displacement: float = 0.01
    max_rotation_deg: float = 10.0
    max_penetration: float = 0.002
    object_density: float = 500.0        # [kg/m^3]
    solref_timeconst: float = 0.002      # contact stiffness (MuJoCo solref[0]) [s] ...
    initial_timeconst: float = 0.05      # ... from this (soft) at t = 0, over the ramp
    noslip_iterations: int = 10          # friction without creep under a held load
    penetration_every: int = 5           # steps between penetration readings
    frame_rate: float = 30.0             # --render images per simulated second
    # Fingertips are not points: a soft pad's contact patch of this radius [m] resists
    # twisting about the normal by up to (2/3) mu radius f_n (MuJoCo condim 4). 0: point
    # contacts only (condim 3), where a two-finger pinch turns freely about its chord.
    patch_radius: float = 0.005
    # Contact impedance (MuJoCo solimp): nearly rigid bodies. MuJoCo's default (0.9, 0.95)
    # let a 15 g Panda finger sink 3.4 mm into a sphere under a planned 17 N.
    solimp: tuple = (0.99, 0.999, 0.001, 0.5, 2.0)

    def __post_init__(self) -> None:
        positive = [self.hold_s, self.ramp_s, self.timestep, self.contact_stiffness,
                    self.damping_time, self.max_displacement, self.max_rotation_deg,
                    self.max_penetration, self.object_density, self.solref_timeconst,
                    self.initial_timeconst, self.frame_rate]
        if not all(np.isfinite(v) and v > 0 for v in positive) or self.noslip_iterations < 0 \
                or not (np.isfinite(self.patch_radius) and self.patch_radius >= 0):
            raise InvalidInput(f"SimConfig: every setting must be finite and > 0, got {self!r}")
        if self.solref_timeconst < 2 * self.timestep:
            raise InvalidInput("SimConfig: solref_timeconst must be >= 2 x timestep (MuJoCo)")


@dataclass(frozen=True)
class Geom:
    """One collision body of the object, in the object frame: kind "sphere" (size [r]),
    "box" (half sizes [3]), "cylinder" ([r, half height], axis z) or "mesh" (a convex
    mesh: vertices [V, 3] m, faces [F, 3]); pos [3] m and quat (w, x, y, z) place it."""

    kind: str
    size: tuple = ()
    pos: tuple = (0.0, 0.0, 0.0)
    quat: tuple = (1.0, 0.0, 0.0, 0.0)
    vertices: np.ndarray | None = field(default=None, repr=False, compare=False)
    faces: np.ndarray | None = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class SimOutcome:
    """held, the worst object motion [m, deg] and robot penetration [m] over the run, and
    the penetration MuJoCo reads at the returned configuration before any squeeze
    (start_penetration_m: its convex hulls of the robot's meshes and the object's convex
    parts can read deeper than the true shapes; the squeeze's own sinking is the
    difference)."""

    id: object
    held: bool
    displacement_m: float
    rotation_deg: float
    max_penetration_m: float
    message: str = ""
    frames: int = 0
    start_penetration_m: float = float("nan")

    def to_json(self) -> dict:
        """The §6 entry; a non-finite figure (a diverged run) is null, so the file stays
        strict JSON."""
        return {"id": self.id, "held": bool(self.held),
                "displacement_m": _finite_or_none(self.displacement_m),
                "rotation_deg": _finite_or_none(self.rotation_deg),
                "max_penetration_m": _finite_or_none(self.max_penetration_m),
                "start_penetration_m": _finite_or_none(self.start_penetration_m),
                "message": self.message}


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


# --- the object ------------------------------------------------------------------------

def _quat_wxyz(R: np.ndarray) -> tuple:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat()
    return (float(w), float(x), float(y), float(z))


def _placed(geoms: list[Geom], R: np.ndarray, t: np.ndarray) -> list[Geom]:
    """Geoms moved by p -> R p + t."""
    from scipy.spatial.transform import Rotation

    out = []
    for g in geoms:
        w, x, y, z = g.quat
        Rg = Rotation.from_quat([x, y, z, w]).as_matrix()
        out.append(Geom(g.kind, g.size, tuple(R @ np.asarray(g.pos) + t), _quat_wxyz(R @ Rg),
                        g.vertices, g.faces))
    return out


def shape_geoms(shape) -> list[Geom]:
    """MuJoCo geoms of a bench shape (unicontact_perception.shapes, bench.objects_shapes),
    by class name: exact primitives where MuJoCo has them, a hull's own mesh, a union's
    parts, a superquadric's hull of dense surface samples (convex for exponents <= 2, which
    the bench draws)."""
    kind = type(shape).__name__
    if kind == "Placed":
        return _placed(shape_geoms(shape.shape), shape.R, shape.t)
    if kind == "Union":
        return [g for part in shape.parts for g in shape_geoms(part)]
    if kind == "Sphere":
        return [Geom("sphere", (shape.radius,))]
    if kind == "Box":
        return [Geom("box", tuple(float(h) for h in shape.half))]
    if kind == "Cylinder":
        return [Geom("cylinder", (shape.radius, shape.half_height))]
    if kind == "ConvexHull":
        return [_hull_geom(shape.vertices)]
    if kind == "Superquadric":
        points, _ = shape.sample(4000, np.random.default_rng(0))
        return [_hull_geom(points)]
    raise InvalidInput(f"simcheck has no MuJoCo geometry for shape {kind}", shape=kind)


def _hull_geom(points: np.ndarray) -> Geom:
    from scipy.spatial import ConvexHull

    hull = ConvexHull(np.asarray(points, dtype=float))
    return Geom("mesh", vertices=hull.points[hull.vertices],
                faces=np.searchsorted(hull.vertices, hull.simplices))


def cache_dir() -> Path:
    """Where convex decompositions are kept: $UNICONTACT_CACHE or ~/.cache/unicontact."""
    return Path(os.environ.get(CACHE_ENV, Path.home() / ".cache" / "unicontact"))


def mesh_geoms(path: str | Path, convex_tolerance: float = 0.01,
               coacd_threshold: float = 0.05) -> list[Geom]:
    """Convex MuJoCo meshes of the object mesh file `path` (.obj, .stl, .ply, ...; metres,
    the object frame): the mesh itself when its volume is within `convex_tolerance` of its
    convex hull's, else its CoACD decomposition (threshold = concavity), cached in
    cache_dir()/coacd by a hash of the mesh and the settings."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InvalidInput(f"object mesh not found: {path}", path=str(path))
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # noqa: BLE001 - any reader error is bad input
        raise InvalidInput(f"cannot read object mesh {path}: {exc}", path=str(path)) from exc
    if len(mesh.faces) == 0:
        raise InvalidInput(f"object mesh {path} has no faces", path=str(path))
    return _trimesh_geoms(mesh, convex_tolerance, coacd_threshold)


def convex_parts(mesh, threshold: float = 0.05) -> list[tuple[np.ndarray, np.ndarray]]:
    """CoACD convex parts [(vertices, faces)] of a trimesh, cached on disk."""
    key = hashlib.sha256()
    key.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    key.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    key.update(f"coacd threshold {threshold}".encode())
    file = cache_dir() / "coacd" / f"{key.hexdigest()[:32]}.npz"
    if file.is_file():
        data = np.load(file)
        return [(data[f"v{i}"], data[f"f{i}"]) for i in range(int(data["count"]))]
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, int)),
                            threshold=threshold, seed=0)
    parts = [(np.asarray(v, float), np.asarray(f, int)) for v, f in parts]
    file.parent.mkdir(parents=True, exist_ok=True)
    tmp = file.with_suffix(".tmp.npz")
    np.savez(tmp, count=len(parts), **{f"v{i}": v for i, (v, _) in enumerate(parts)},
             **{f"f{i}": f for i, (_, f) in enumerate(parts)})
    tmp.replace(file)
    return parts


def object_geoms(source) -> list[Geom]:
    """Geoms of an object: a mesh file path, an Open3D / trimesh mesh, a bench shape or a
    list of Geom."""
    if isinstance(source, (str, Path)):
        return mesh_geoms(source)
    if isinstance(source, list) and all(isinstance(g, Geom) for g in source):
        return source
    import trimesh

    if type(source).__name__ == "TriangleMesh":   # Open3D
        return _trimesh_geoms(trimesh.Trimesh(np.asarray(source.vertices), np.asarray(source.triangles)))
    if isinstance(source, trimesh.Trimesh):
        return _trimesh_geoms(source)
    return shape_geoms(source)


def _trimesh_geoms(mesh, convex_tolerance: float = 0.01, coacd_threshold: float = 0.05
                   ) -> list[Geom]:
    """The mesh as one convex geom if it is convex (volume test), else its CoACD parts."""
    hull = mesh.convex_hull
    if mesh.is_watertight and abs(hull.volume - abs(mesh.volume)) <= convex_tolerance * hull.volume:
        return [Geom("mesh", vertices=np.asarray(hull.vertices), faces=np.asarray(hull.faces))]
    return [Geom("mesh", vertices=v, faces=f) for v, f in convex_parts(mesh, coacd_threshold)]


# --- the robot -------------------------------------------------------------------------

def robot_description(robot: str) -> Path:
    """The URDF or MJCF file of a robot as load_robot finds it: a bundled name first
    (robots.catalog, its sidecar's `urdf`), else a file path. Raises UnknownRobot."""
    from .robots.catalog import bundled_specs

    specs = bundled_specs()
    if robot in specs:
        return Path(specs[robot].urdf)
    path = Path(robot).expanduser()
    if path.is_file():
        return path.resolve()
    raise UnknownRobot(f"unknown robot '{robot}': not a bundled robot ({', '.join(specs)}) "
                       "and not an existing URDF or MJCF file", robot=robot, bundled=list(specs))


def robot_spec(robot: str):
    """mujoco.MjSpec of the robot (module docstring): an MJCF file (root element <mujoco>,
    robots.mjcf.is_mjcf_file) as it is, a URDF through MuJoCo's URDF compiler with every
    link kept as a body (fusestatic off) and its mesh references resolved to absolute
    paths as load_robot resolves them (robots.urdf_text). Raises UnknownRobot or
    RobotModelError."""
    import mujoco

    from .robots.mjcf import is_mjcf_file

    path = robot_description(robot)
    if is_mjcf_file(path):
        try:
            return mujoco.MjSpec.from_file(str(path))
        except Exception as exc:  # noqa: BLE001 - MuJoCo's parser errors are ValueErrors
            raise RobotModelError(f"MuJoCo cannot load MJCF {path}: {exc}", source=str(path)) from exc
    text = _mujoco_urdf(str(path), path.stat().st_mtime_ns)   # RobotModelError as the planner's
    try:
        return mujoco.MjSpec.from_string(text)
    except Exception as exc:  # noqa: BLE001
        raise RobotModelError(f"MuJoCo cannot compile URDF {path}: {exc}", source=str(path)) from exc


@functools.lru_cache(maxsize=16)
def _mujoco_urdf(path_text: str, mtime_ns: int) -> str:
    """The URDF text MuJoCo compiles (robot_spec), once per file version: mesh paths
    resolved from the file's folder, then the ROS / example-robot-data package folders
    (robots.loader does the same)."""
    from .robots.urdf_text import default_package_dirs, parse_urdf, resolve_meshes, to_text

    path = Path(path_text)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotModelError(f"cannot read robot description {path}: {exc}",
                              urdf=str(path)) from exc
    root = parse_urdf(text, str(path))
    resolve_meshes(root, str(path), path.parent, [path.parent] + default_package_dirs())
    for old in root.findall("mujoco"):
        root.remove(old)
    extension = ET.Element("mujoco")
    ET.SubElement(extension, "compiler", discardvisual="true", fusestatic="false",
                  strippath="false", balanceinertia="true", boundmass="1e-4",
                  boundinertia="1e-9")
    root.insert(0, extension)
    return to_text(root)


# --- the scene -------------------------------------------------------------------------

_GEOM_TYPES = {"sphere": "mjGEOM_SPHERE", "box": "mjGEOM_BOX", "cylinder": "mjGEOM_CYLINDER",
               "mesh": "mjGEOM_MESH"}


def _base_pose(result: dict) -> tuple[np.ndarray, np.ndarray]:
    pose = result.get("base_pose") or {}
    p = np.asarray(pose.get("position", [0.0, 0.0, 0.0]), dtype=float)
    x, y, z, w = np.asarray(pose.get("orientation_xyzw", [0.0, 0.0, 0.0, 1.0]), dtype=float)
    q = np.array([w, x, y, z])
    if p.shape != (3,) or not np.all(np.isfinite(p)) or not np.isfinite(q).all() or \
            np.linalg.norm(q) < 1e-9:
        raise InvalidInput("result base_pose must be a finite position and quaternion")
    return p, q / np.linalg.norm(q)


def build_scene(result: dict, robot: str, geoms: list[Geom], mu: float,
                config: SimConfig = SimConfig()):
    """(MjModel, MjData at the returned configuration, object body id) of one result."""
    import mujoco

    spec = robot_spec(robot)
    position, quat = _base_pose(result)
    for body in list(spec.worldbody.bodies):
        for joint in list(body.joints):   # an MJCF hand's free joint: its arm holds it
            if joint.type == mujoco.mjtJoint.mjJNT_FREE:
                spec.delete(joint)
        body.pos, body.quat = position, quat
    friction = [float(mu), 2.0 / 3.0 * float(mu) * config.patch_radius, 0.0]
    condim = 4 if config.patch_radius > 0 else 3
    solref = [config.solref_timeconst, 1.0]
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = ROBOT_CONTYPE, 0
        geom.friction, geom.condim, geom.solref = friction, condim, solref
        geom.solimp = list(config.solimp)
        geom.rgba = ROBOT_RGBA
    joints = [j for j in spec.joints if j.type in (mujoco.mjtJoint.mjJNT_HINGE,
                                                   mujoco.mjtJoint.mjJNT_SLIDE)]
    for j in joints:
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE   # the servo holds the returned value
        j.armature = max(j.armature, 1e-4)
        # The servo is the joint's controller: a URDF's joint friction (the Allegro's
        # 10 N m) would lock the fingers, its damping is the servo's kv.
        j.frictionloss, j.damping = 0.0, 0.0
        actuator = spec.add_actuator(name=f"servo_{j.name}", target=j.name,
                                     trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_position(kp=1.0, kv=config.damping_time)   # gains set per result below
    body = spec.worldbody.add_body(name=OBJECT_BODY)
    body.add_freejoint()
    for k, g in enumerate(geoms):
        kwargs = dict(type=getattr(mujoco.mjtGeom, _GEOM_TYPES[g.kind]), pos=list(g.pos),
                      quat=list(g.quat), density=config.object_density, friction=friction,
                      condim=condim, solref=solref, solimp=list(config.solimp), contype=0, conaffinity=OBJECT_CONAFFINITY,
                      rgba=OBJECT_RGBA)
        if g.kind == "mesh":
            name = f"{OBJECT_BODY}_part{k}"
            spec.add_mesh(name=name, uservert=np.asarray(g.vertices, float).ravel(),
                          userface=np.asarray(g.faces, int).ravel())
            kwargs["meshname"] = name
        else:
            size = list(g.size) + [0.0] * (3 - len(g.size))
            kwargs["size"] = size
        body.add_geom(**kwargs)
    spec.worldbody.add_light(pos=[0.0, 0.0, 1.0], dir=[0.0, 0.0, -1.0],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.option.timestep = config.timestep
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.noslip_iterations = config.noslip_iterations
    # Several contact points where a flat pad meets a mesh facet (as box-box pairs get):
    # one point per pair would leave a pinch free to turn about its chord.
    spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_MULTICCD
    try:
        model = spec.compile()
    except Exception as exc:  # noqa: BLE001
        raise RobotModelError(f"MuJoCo cannot compile the scene of {robot}: {exc}",
                              robot=str(robot)) from exc
    data = mujoco.MjData(model)
    values = result.get("joint_positions") or {}
    for j in joints:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j.name)
        data.qpos[model.jnt_qposadr[jid]] = float(values.get(j.name, 0.0))
    mujoco.mj_forward(model, data)
    return model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)


def actuator_targets(model, data, result: dict, config: SimConfig) -> tuple[np.ndarray, np.ndarray]:
    """(offsets [nu] added to the returned joint values, kp [nu]) that press each contact
    link's point by its planned force (module docstring)."""
    import mujoco

    tau = np.zeros(model.nv)
    lever = np.zeros(model.nv)
    for contact in result.get("contacts") or []:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, str(contact.get("link", "")))
        if bid < 0:
            raise InvalidInput(f"contact link {contact.get('link')!r} is not a body of the robot")
        point = data.xpos[bid] + data.xmat[bid].reshape(3, 3) @ np.asarray(contact["link_point"], float)
        jacp = np.zeros((3, model.nv))
        mujoco.mj_jac(model, data, jacp, None, point, bid)
        tau += jacp.T @ np.asarray(contact["force"], dtype=float)
        lever = np.maximum(lever, np.linalg.norm(jacp, axis=0))
    offsets, kp = np.zeros(model.nu), np.zeros(model.nu)
    for a in range(model.nu):
        dof = model.jnt_dofadr[model.actuator_trnid[a, 0]]
        # Joints that move no contact still hold: the stiffness of a 5 cm lever.
        kp[a] = config.contact_stiffness * max(lever[dof], 0.05) ** 2
        offsets[a] = tau[dof] / kp[a]
    return offsets, kp


def _penetration(model, data, object_body: int) -> float:
    """Deepest robot-object contact [m] (only those pairs collide)."""
    if data.ncon == 0:
        return 0.0
    bodies = model.geom_bodyid[data.contact.geom[:data.ncon]]          # [ncon, 2]
    mine = (bodies == object_body).sum(axis=1) == 1
    return float(max(0.0, -data.contact.dist[:data.ncon][mine].min())) if mine.any() else 0.0


def simulate(result: dict, robot: str, geoms: list[Geom], wrench, mu: float, com,
             config: SimConfig = SimConfig(), render_dir: Path | None = None,
             result_id=None) -> SimOutcome:
    """Drop one result (interfaces.md §2 JSON) into MuJoCo and apply -wrench [6] (about
    com [3], object frame) to the object (module docstring). render_dir: PNG frames there
    (needs an offscreen GL backend; RenderUnavailable otherwise)."""
    import mujoco

    w = np.asarray(wrench, dtype=float).reshape(6)
    com = np.asarray(com, dtype=float).reshape(3)
    # MuJoCo's own warnings go to MUJOCO_LOG.TXT in the working directory; a diverging
    # run is read from data.warning instead.
    mujoco.set_mju_user_warning(_ignore_warning)
    model, data, obj = build_scene(result, robot, geoms, mu, config)
    offsets, kp = actuator_targets(model, data, result, config)
    model.actuator_gainprm[:, 0] = kp
    model.actuator_biasprm[:, 1] = -kp
    model.actuator_biasprm[:, 2] = -config.damping_time * kp
    q0 = np.array([data.qpos[model.jnt_qposadr[model.actuator_trnid[a, 0]]] for a in range(model.nu)])
    R0 = data.xmat[obj].reshape(3, 3).copy()
    start_pen = _penetration(model, data, obj)
    com_local = R0.T @ (com - data.xpos[obj])   # the task's com, carried by the object
    renderer = _Renderer(model, render_dir, config) if render_dir is not None else None
    steps = int(round((config.ramp_s + config.hold_s) / config.timestep))
    worst_disp = worst_rot = worst_pen = 0.0
    message = ""
    for step in range(steps):
        t = step * config.timestep
        s = min(1.0, t / config.ramp_s)
        s = s * s * (3.0 - 2.0 * s)   # smooth start and end of the ramp
        data.ctrl[:] = q0 + s * offsets
        if t <= config.ramp_s + config.timestep:
            # Soft contacts first: the plan's own (accepted) interpenetration, up to ~1 mm,
            # must not kick the object away before the squeeze holds it.
            model.geom_solref[:, 0] = np.exp((1.0 - s) * np.log(config.initial_timeconst)
                                             + s * np.log(config.solref_timeconst))
        # -w, fixed in the world, its torque about the task's com moved to MuJoCo's
        # centre of mass of the object (where xfrc_applied acts).
        com_world = data.xpos[obj] + data.xmat[obj].reshape(3, 3) @ com_local
        force = -s * w[:3]
        data.xfrc_applied[obj, :3] = force
        data.xfrc_applied[obj, 3:] = -s * w[3:] + np.cross(com_world - data.xipos[obj], force)
        mujoco.mj_step(model, data)
        if not np.isfinite(data.qpos).all() or data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
            message = f"simulation diverged at t = {t:.3f} s"
            worst_disp = worst_rot = float("inf")
            break
        R = data.xmat[obj].reshape(3, 3)
        worst_disp = max(worst_disp, float(np.linalg.norm(data.xpos[obj] + R @ com_local - com)))
        cos = (np.trace(R @ R0.T) - 1.0) / 2.0
        worst_rot = max(worst_rot, float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))
        if step % config.penetration_every == 0 or step == steps - 1:
            worst_pen = max(worst_pen, _penetration(model, data, obj))
        if renderer is not None:
            renderer.maybe_capture(data, t, com)
    frames = renderer.close() if renderer is not None else 0
    held = (not message and worst_disp < config.max_displacement
            and worst_rot < config.max_rotation_deg and worst_pen <= config.max_penetration)
    if not held and not message:
        reasons = []
        if worst_disp >= config.max_displacement:
            reasons.append(f"object moved {worst_disp * 1e3:.1f} mm")
        if worst_rot >= config.max_rotation_deg:
            reasons.append(f"object turned {worst_rot:.1f} deg")
        if worst_pen > config.max_penetration:
            reasons.append(f"robot {worst_pen * 1e3:.2f} mm inside the object")
        message = "; ".join(reasons)
    return SimOutcome(result_id, bool(held), worst_disp, worst_rot, worst_pen, message, frames,
                      start_pen)


def _ignore_warning(message: str) -> None:
    return None


# --- rendering -------------------------------------------------------------------------

class RenderUnavailable(UniContactError, RuntimeError):
    """No offscreen OpenGL backend (MUJOCO_GL=egl / osmesa) works on this machine (an
    environment fault, INTERNAL_ERROR: `--render` then simulates without images)."""


class _Renderer:
    def __init__(self, model, out_dir: Path, config: SimConfig, size=(480, 640)) -> None:
        import mujoco

        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        try:
            self.renderer = mujoco.Renderer(model, *size)
        except Exception as exc:  # noqa: BLE001 - each GL backend fails its own way
            raise RenderUnavailable(
                f"no offscreen OpenGL for MuJoCo (MUJOCO_GL={os.environ.get('MUJOCO_GL', 'unset')}: "
                f"{type(exc).__name__}: {exc}); set MUJOCO_GL=egl or osmesa where available") from exc
        self.camera = mujoco.MjvCamera()
        extent = float(np.max(model.stat.extent)) if np.ndim(model.stat.extent) else float(model.stat.extent)
        self.camera.distance = max(0.25, 1.2 * extent)
        self.camera.azimuth, self.camera.elevation = 135.0, -25.0
        self.period = 1.0 / config.frame_rate
        self.next_t, self.count = 0.0, 0

    def maybe_capture(self, data, t: float, centre: np.ndarray) -> None:
        if t + 1e-12 < self.next_t:
            return
        from PIL import Image

        self.camera.lookat[:] = centre
        self.renderer.update_scene(data, self.camera)
        Image.fromarray(self.renderer.render()).save(self.out / f"frame_{self.count:04d}.png")
        self.count += 1
        self.next_t += self.period

    def close(self) -> int:
        self.renderer.close()
        return self.count


def prepare_offscreen_gl() -> None:
    """Pick an offscreen GL backend before mujoco is imported (MUJOCO_GL, default egl)."""
    os.environ.setdefault("MUJOCO_GL", "egl")


# --- files: the command ----------------------------------------------------------------

def read_jsonl(path: Path, what: str) -> list[dict]:
    path = Path(path)
    if not path.is_file():
        raise InvalidInput(f"{what} file not found: {path}", path=str(path))
    out = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            item = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InvalidInput(f"{path}:{number} is not JSON: {exc.msg}") from exc
        if isinstance(item, dict):
            out.append(item)
    return out


def check_results(results: list[dict], tasks: dict, config: SimConfig = SimConfig(),
                  render_dir: Path | None = None, log=None) -> dict:
    """{"sim_SR", "n", "results", "skipped"} over the claimed successes of `results`
    (result JSON lines with "id"); `tasks` maps id -> task (its "mesh", "wrench", "mu",
    "com", "robot"). A success whose task gives no mesh, or whose scene cannot be built,
    is listed under "skipped" with the reason and not counted in n."""
    outcomes, skipped = [], []
    for result in results:
        if not result.get("success"):
            continue
        rid = result.get("id")
        task = tasks.get(rid) if rid is not None else None
        if task is None or not task.get("mesh"):
            skipped.append({"id": rid, "reason": "no task with a \"mesh\" for this id"})
            continue
        try:
            geoms = object_geoms(str(_task_path(task["mesh"], task)))
            frames_dir = None if render_dir is None else Path(render_dir) / _safe_name(rid)
            outcome = simulate(result, str(task.get("robot") or result.get("robot")), geoms,
                               task.get("wrench", result.get("wrench_target")),
                               float(task.get("mu", 0.5)), task.get("com") or [0.0, 0.0, 0.0],
                               config, frames_dir, rid)
        except RenderUnavailable:
            raise
        except (InvalidInput, UnknownRobot, OSError, ValueError, KeyError) as exc:
            skipped.append({"id": rid, "reason": f"{type(exc).__name__}: {exc}"})
            continue
        outcomes.append(outcome)
        if log is not None:
            log(f"{rid}: {'held' if outcome.held else 'NOT held'} (moved "
                f"{outcome.displacement_m * 1e3:.2f} mm, turned {outcome.rotation_deg:.2f} deg, "
                f"penetration {outcome.max_penetration_m * 1e3:.2f} mm, "
                f"{outcome.start_penetration_m * 1e3:.2f} mm at the start)"
                f"{' ' + outcome.message if outcome.message else ''}")
    n = len(outcomes)
    return {"sim_SR": float(np.mean([o.held for o in outcomes])) if n else float("nan"), "n": n,
            "results": [o.to_json() for o in outcomes], "skipped": skipped}


def _task_path(value, task: dict) -> Path:
    path = Path(str(value)).expanduser()
    base = task.get("_base_dir")
    return path if path.is_absolute() or base is None else Path(base) / path


def _safe_name(value) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(value)) or "result"


def check_files(results_path: Path, tasks_path: Path, config: SimConfig = SimConfig(),
                render_dir: Path | None = None, log=None) -> dict:
    """The `unicontact simcheck` JSON for two JSONL files (relative mesh paths: from the
    tasks file's folder)."""
    tasks = {}
    for task in read_jsonl(tasks_path, "tasks"):
        if "id" in task:
            tasks[task["id"]] = {**task, "_base_dir": str(Path(tasks_path).resolve().parent)}
    return check_results(read_jsonl(results_path, "results"), tasks, config, render_dir, log)


# --- benches ---------------------------------------------------------------------------

def simulate_claim(result: dict, robot: str, source, wrench, mu: float, com,
                   config: SimConfig = SimConfig(), result_id=None) -> SimOutcome:
    """simulate() for a bench: `source` as object_geoms takes it; a scene that cannot be
    built counts as not held (message says why) instead of raising."""
    try:
        return simulate(result, robot, object_geoms(source), wrench, mu, com, config,
                        result_id=result_id)
    except (InvalidInput, UnknownRobot, ValueError) as exc:
        return SimOutcome(result_id, False, float("nan"), float("nan"), float("nan"),
                          f"not simulated: {type(exc).__name__}: {exc}")
