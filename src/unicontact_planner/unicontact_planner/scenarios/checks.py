"""An independent checker of synthesis results (interfaces.md §2 result JSON).

Shares no code with the pipeline: it reads joint limits and mimic relations from the URDF
XML itself, builds its own pinocchio model (without mimic support: every joint, mimic
ones too, is set from the reported joint_positions, and the mimic relation is checked),
sums the wrench itself, tests the circular friction cone itself, and measures penetration
of the robot's collision geometry (its own deterministic surface samples, ~1.5 mm apart)
against the TRUE object shape: a signed distance function supplied by the caller
(negative inside), not the point cloud.

Checks (a successful result must pass all): wrench error <= 0.01 N and 5e-4 N m; every
force in the cone of coefficient mu about its reported normal and ("true_cone") about the
TRUE surface normal where the contact is (minus the SDF's gradient there: a normal
estimated from a noisy view, or one kept across a facet edge, cannot hide a force outside
the object's own cone); reported normals point into
the true solid (1 mm along one is deeper than 1 mm against it); contacts within 2 mm of
the true surface; each link_point within 2 mm of its link's collision surface and, placed
by forward kinematics of base_pose + joint_positions, within 2 mm of its contact; joints
inside their URDF limits, mimic joints consistent; no collision geometry deeper than 2 mm
inside the object. For an MJCF description also its couplings, as MuJoCo defines them:
every active joint / tendon equality and every limited tendon's range, evaluated by
MuJoCo's own engine (mj_fwdPosition: equality rows' efc_pos, ten_length) at the reported
joint values, or, when MuJoCo refuses the file, from the XML read here (polynomials
evaluated in full, fixed tendon lengths sum coef * q, values at qpos0 from pinocchio's
MJCF parser); every hinge and slide joint must be reported.
"""

from __future__ import annotations

import os
import sys
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

FORCE_TOL = 0.01        # [N]
TORQUE_TOL = 5e-4       # [N m]
REACH_TOL = 2e-3        # [m] fingertip point to contact
LINK_SURFACE_TOL = 2e-3  # [m] link_point to its link's collision surface
PENETRATION_TOL = 2e-3  # [m]
SURFACE_TOL = 2e-3      # [m] contact to the true surface
LIMIT_TOL = 1e-6        # [rad] or [m]
MIMIC_TOL = 1e-4        # [rad] or [m]
COUPLING_TOL = 1e-4     # [rad] or [m] (tendon length: coef-weighted)
SAMPLE_SPACING = 1.5e-3  # [m] collision-surface sample spacing
CONE_ANGLE_TOL_DEG = 1e-4  # [deg] the force QP's precision
GRADIENT_STEP = 1e-4     # [m] central differences of the true SDF (float32 meshes)

SignedDistance = Callable[[np.ndarray], np.ndarray]
CHECK_NAMES = ("wrench", "cone", "true_cone", "normal", "surface", "limits", "mimic", "coupling",
               "link_point", "reach", "penetration", "structure")


@dataclass
class CheckReport:
    """failures: one line per failed check, each starting with its CHECK_NAMES tag."""

    failures: list[str] = field(default_factory=list)
    figures: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failures

    @property
    def failed_checks(self) -> list[str]:
        return sorted({f.split(":", 1)[0] for f in self.failures})

    def fail(self, check: str, message: str) -> None:
        self.failures.append(f"{check}: {message}")


@dataclass(frozen=True)
class UrdfJoints:
    limits: dict[str, tuple[float, float]]          # revolute / prismatic position limits
    mimic: dict[str, tuple[str, float, float]]      # follower: (leader, multiplier, offset)


def read_urdf_joints(urdf_path: str) -> UrdfJoints:
    """Limits of every revolute / prismatic joint and every mimic relation, from the XML."""
    limits, mimic = {}, {}
    for joint in ET.parse(urdf_path).getroot().iter("joint"):
        name = joint.get("name")
        if joint.get("type") in ("revolute", "prismatic"):
            lim = joint.find("limit")
            lim = {} if lim is None else lim.attrib
            limits[name] = (float(lim.get("lower", 0)), float(lim.get("upper", 0)))
        m = joint.find("mimic")
        if m is not None and joint.get("type") != "fixed":
            mimic[name] = (m.get("joint"), float(m.get("multiplier", 1)), float(m.get("offset", 0)))
    return UrdfJoints(limits, mimic)


def urdf_joint_limits(urdf_path: str) -> dict[str, tuple[float, float]]:
    return read_urdf_joints(urdf_path).limits


def package_dirs(urdf_path: str) -> list[str]:
    """Where `package://` meshes may live: the URDF's parents, ROS paths, cmeel's share."""
    dirs = [str(p) for p in list(Path(urdf_path).resolve().parents)[:5]]
    dirs += [p for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        dirs += [str(Path(p) / "share") for p in os.environ.get(var, "").split(os.pathsep) if p]
    dirs += [str(Path(p) / "cmeel.prefix" / "share") for p in sys.path
             if (Path(p) / "cmeel.prefix" / "share").is_dir()]
    return dirs


def _fibonacci(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5 ** 0.5) * i
    r = np.sqrt(1 - z ** 2)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _grid(lo: float, hi: float, spacing: float) -> np.ndarray:
    return np.linspace(lo, hi, max(2, int(np.ceil((hi - lo) / spacing)) + 1))


def sample_triangles(verts: np.ndarray, tris: np.ndarray, spacing: float = SAMPLE_SPACING
                     ) -> np.ndarray:
    """Vertices plus seeded points filling each triangle ~`spacing` apart [n,3]."""
    pts = [verts]
    if len(tris):
        a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        count = np.minimum(200, np.ceil(area / spacing ** 2)).astype(int)
        rng = np.random.default_rng(0)
        rep = np.repeat(np.arange(len(tris)), count)
        u, v = rng.uniform(size=len(rep)), rng.uniform(size=len(rep))
        flip = u + v > 1
        u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
        pts.append(a[rep] + u[:, None] * (b - a)[rep] + v[:, None] * (c - a)[rep])
    return np.concatenate(pts)


def hull_triangles(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points, triangles) of the convex hull of points [n,3] (scipy's qhull)."""
    from scipy.spatial import ConvexHull

    try:
        hull = ConvexHull(points)
    except Exception:   # flat or degenerate: joggled
        hull = ConvexHull(points, qhull_options="QJ")
    return np.asarray(points, float), np.asarray(hull.simplices, int)


def sample_geometry(geometry, spacing: float = SAMPLE_SPACING) -> np.ndarray:
    """Deterministic surface samples [n,3] of a coal shape in its own frame, ~`spacing` apart."""
    kind = type(geometry).__name__
    if kind == "Sphere":
        r = geometry.radius
        return r * _fibonacci(max(50, int(4 * np.pi * r ** 2 / spacing ** 2)))
    if kind == "Box":
        h = np.asarray(geometry.halfSide, float)
        faces = []
        for axis in range(3):
            u, v = [a for a in range(3) if a != axis]
            gu, gv = np.meshgrid(_grid(-h[u], h[u], spacing), _grid(-h[v], h[v], spacing))
            for sign in (-1.0, 1.0):
                f = np.zeros((gu.size, 3))
                f[:, u], f[:, v], f[:, axis] = gu.ravel(), gv.ravel(), sign * h[axis]
                faces.append(f)
        return np.concatenate(faces)
    if kind in ("Cylinder", "Capsule"):
        r, hl = geometry.radius, geometry.halfLength
        theta = np.linspace(0, 2 * np.pi, max(12, int(2 * np.pi * r / spacing)), endpoint=False)
        z = _grid(-hl, hl, spacing)
        tt, zz = np.meshgrid(theta, z)
        parts = [np.stack([r * np.cos(tt.ravel()), r * np.sin(tt.ravel()), zz.ravel()], axis=1)]
        if kind == "Cylinder":
            for zc in (-hl, hl):
                for rad in _grid(0, r, spacing)[:-1]:
                    k = max(1, int(2 * np.pi * rad / spacing))
                    a = np.linspace(0, 2 * np.pi, k, endpoint=False)
                    parts.append(np.stack([rad * np.cos(a), rad * np.sin(a), np.full(k, zc)], 1))
        else:
            d = _fibonacci(max(50, int(4 * np.pi * r ** 2 / spacing ** 2)))
            parts.append(r * d + np.where(d[:, 2:3] >= 0, [0, 0, hl], [0, 0, -hl]))
        return np.concatenate(parts)
    if kind == "Ellipsoid":
        radii = np.asarray(geometry.radii, float)
        n = max(50, int(4 * np.pi * radii.max() ** 2 / spacing ** 2))
        return radii * _fibonacci(n)
    if hasattr(geometry, "vertices"):  # a triangle mesh (BVHModel): vertices + triangle fill
        verts = np.asarray(geometry.vertices(), float)
        idx = np.array([[t[0], t[1], t[2]] for t in
                        (geometry.tri_indices(i) for i in range(geometry.num_tris))], dtype=int)
        return sample_triangles(verts, idx, spacing)
    if hasattr(geometry, "points"):   # a convex polytope: its hull's triangles
        return sample_triangles(*hull_triangles(np.asarray(geometry.points(), float)), spacing)
    raise TypeError(f"checker cannot sample collision shape {kind}")


def _is_mjcf(path: str) -> bool:
    """The description's root element is <mujoco>."""
    try:
        for _, element in ET.iterparse(path, events=("start",)):
            return element.tag == "mujoco"
    except (ET.ParseError, OSError):
        return False
    return False


def _matrix(rotation, translation) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation, translation
    return out


class _Placed:
    """Collision samples and link poses of one placed configuration, object frame."""

    def __init__(self, samples: list[np.ndarray], body_links: list[str], body_names: list[str],
                 link_poses: dict[str, np.ndarray]) -> None:
        self.samples, self.body_links, self.body_names = samples, body_links, body_names
        self.link_poses = link_poses      # link name -> 4x4 pose in the object frame


class _RobotGeometry:
    """The checker's own model of one URDF: pinocchio model + collision samples per object."""

    _cache: dict[tuple[str, bool], object] = {}

    def __init__(self, urdf_path: str, floating_base: bool) -> None:
        import pinocchio as pin

        root = pin.JointModelFreeFlyer() if floating_base else None
        self.model = (pin.buildModelFromUrdf(urdf_path, root) if root
                      else pin.buildModelFromUrdf(urdf_path))
        with warnings.catch_warnings():  # pinocchio warns about package_dirs by keyword
            warnings.simplefilter("ignore")
            self.geom = pin.buildGeomFromUrdf(self.model, urdf_path, pin.COLLISION,
                                              package_dirs(urdf_path))
        self.samples = [sample_geometry(g.geometry) for g in self.geom.geometryObjects]
        self.joints = read_urdf_joints(urdf_path)
        self.floating_base = floating_base

    @classmethod
    def get(cls, urdf_path: str, floating_base: bool):
        """The checker model of a URDF, or of an MJCF file (MuJoCo's compiler, else
        pinocchio's MJCF parser when MuJoCo refuses the file)."""
        key = (str(Path(urdf_path).resolve()), bool(floating_base))
        if key not in cls._cache:
            if _is_mjcf(key[0]):
                try:
                    cls._cache[key] = _MujocoGeometry(key[0])
                except ValueError:   # MuJoCo refuses it (e.g. repeated asset names)
                    cls._cache[key] = _PinocchioMjcfGeometry(*key)
            else:
                cls._cache[key] = cls(*key)
        return cls._cache[key]

    def _q(self, joints: dict[str, float], base: np.ndarray) -> np.ndarray:
        import pinocchio as pin

        model = self.model
        q = pin.neutral(model)
        for jid in range(1, model.njoints):
            jname = model.names[jid]
            idx, nq = model.joints[jid].idx_q, model.joints[jid].nq
            if jname in joints and nq == 1:
                q[idx] = joints[jname]
            elif jname in joints and nq == 2:  # continuous joint: cos, sin
                q[idx:idx + 2] = np.cos(joints[jname]), np.sin(joints[jname])
        if self.floating_base:
            q[:7] = pin.SE3ToXYZQUAT(pin.SE3(base[:3, :3], base[:3, 3]))
        return q

    def coupling_violations(self, joints: dict[str, float]) -> list[str]:
        """A URDF's only couplings are its mimic joints (checked from `joints.mimic`)."""
        return []

    def place(self, joints: dict[str, float], base: np.ndarray) -> _Placed:
        """Own forward kinematics: every joint set explicitly from the result; the root
        link at `base` (4x4, object frame)."""
        import pinocchio as pin

        model, geom = self.model, self.geom
        data, gdata = model.createData(), pin.GeometryData(geom)
        pin.forwardKinematics(model, data, self._q(joints, base))
        pin.updateFramePlacements(model, data)
        pin.updateGeometryPlacements(model, data, geom, gdata)
        offset = np.eye(4) if self.floating_base else base   # fixed base: its root at base
        world, links = [], []
        for local, placement, obj in zip(self.samples, gdata.oMg, geom.geometryObjects):
            M = offset @ _matrix(placement.rotation, placement.translation)
            world.append(local @ M[:3, :3].T + M[:3, 3])
            links.append(model.frames[obj.parentFrame].name)
        poses = {f.name: offset @ _matrix(data.oMf[i].rotation, data.oMf[i].translation)
                 for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY}
        return _Placed(world, links, [o.name for o in geom.geometryObjects], poses)


class _PinocchioMjcfGeometry(_RobotGeometry):
    """An MJCF file MuJoCo refuses, through pinocchio's MJCF parser: its joint ranges,
    mesh geoms as their hulls."""

    def __init__(self, path: str, floating_base: bool) -> None:
        import pinocchio as pin

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.model = (pin.buildModelFromMJCFAndRootJoint(path, pin.JointModelFreeFlyer())
                          if floating_base else pin.buildModelFromMJCF(path))
            self.geom = pin.buildGeomFromMJCF(self.model, path, pin.COLLISION)
        self.floating_base = floating_base
        self.samples = []
        for g in self.geom.geometryObjects:
            shape = g.geometry
            if hasattr(shape, "vertices"):
                self.samples.append(sample_triangles(*hull_triangles(
                    np.asarray(shape.vertices(), float))))
            else:
                self.samples.append(sample_geometry(shape))
        limits = {}
        for jid in range(1, self.model.njoints):
            joint = self.model.joints[jid]
            if joint.nq == 1 and joint.shortname() != "JointModelMimic":
                i = joint.idx_q
                lo, hi = self.model.lowerPositionLimit[i], self.model.upperPositionLimit[i]
                if abs(lo) < 1e100 and abs(hi) < 1e100:
                    limits[self.model.names[jid]] = (lo, hi)
        self.joints = UrdfJoints(limits, {})
        self.path = path
        qpos0 = next((np.array(it.data(), float) for it in self.model.referenceConfigurations
                      if it.key() == "qpos0"), pin.neutral(self.model))
        self.refs = {self.model.names[j]: float(qpos0[self.model.joints[j].idx_q])
                     for j in range(1, self.model.njoints) if self.model.joints[j].nq == 1}

    def coupling_violations(self, joints: dict[str, float]) -> list[str]:
        """The MJCF's couplings read from its XML (MuJoCo refuses the file)."""
        missing = sorted(set(self.refs) - set(joints))
        if missing:
            return [f"joints {missing} missing from joint_positions"]
        return _xml_coupling_violations(self.path, joints, self.refs)


def _xml_elements(path: str) -> list:
    root = ET.parse(path).getroot()
    out = [root]
    for inc in root.iter("include"):
        out.append(ET.parse(Path(path).parent / inc.get("file", "")).getroot())
    return out


def _xml_defaults(elements: list) -> dict:
    """{class: {tag: attributes}}, nested <default> classes inheriting their parent's."""
    out: dict = {}

    def walk(node, name, parent):
        mine = {tag: dict(a) for tag, a in parent.items()}
        for child in node:
            if child.tag != "default":
                mine.setdefault(child.tag, {}).update(child.attrib)
        out[name] = mine
        for child in node.findall("default"):
            walk(child, child.get("class", "main"), mine)

    for element in elements:
        for top in element.findall("default"):
            walk(top, top.get("class", "main"), out.get("main", {}))
    return out


def _xml_coupling_violations(path: str, joints: dict[str, float],
                             refs: dict[str, float]) -> list[str]:
    """MuJoCo's equality (joint, tendon) and tendon-limit relations, straight from the
    XML: y - y0 = sum_k a_k (x - x0)^k (x absent: x = x0), a fixed tendon's length
    sum coef * q, a limited tendon inside its range (autolimits: a range given limits it)."""
    elements = _xml_elements(path)
    defaults = _xml_defaults(elements)

    def attrs(e, tag):
        return {**defaults.get(e.get("class", "main"), {}).get(tag, {}), **e.attrib}

    compiler = next((c for e in elements for c in e.iter("compiler")), None)
    auto = compiler is None or compiler.get("autolimits", "true") == "true"
    tendons = {}
    for element in elements:
        for section in element.iter("tendon"):
            for t in section.findall("fixed"):
                a = attrs(t, "tendon")
                coef = [(j.get("joint"), float(j.get("coef", "1"))) for j in t.findall("joint")]
                limited = a.get("limited", "auto")
                on = limited == "true" or (limited == "auto" and auto and "range" in a)
                tendons[t.get("name")] = (coef, on, [float(v) for v in
                                                     a.get("range", "0 0").split()])
    out = []

    def length(name, values):
        return sum(c * values.get(j, 0.0) for j, c in tendons[name][0])

    for element in elements:
        for section in element.iter("equality"):
            for eq in section:
                a = attrs(eq, "equality")
                if a.get("active", "true") == "false" or eq.tag not in ("joint", "tendon"):
                    continue
                poly = [float(v) for v in a.get("polycoef", "0 1 0 0 0").split()]
                poly += [0.0] * (5 - len(poly))
                if eq.tag == "joint":
                    y = joints.get(a["joint1"], 0.0) - refs.get(a["joint1"], 0.0)
                    x = (joints.get(a["joint2"], 0.0) - refs.get(a["joint2"], 0.0)
                         if a.get("joint2") else 0.0)
                    what = f"joint {a['joint1']}"
                else:
                    if a["tendon1"] not in tendons or (a.get("tendon2")
                                                       and a["tendon2"] not in tendons):
                        out.append(f"equality on a tendon the checker cannot evaluate "
                                   f"({a.get('tendon1')}, {a.get('tendon2')})")
                        continue
                    y = length(a["tendon1"], joints) - length(a["tendon1"], refs)
                    x = (length(a["tendon2"], joints) - length(a["tendon2"], refs)
                         if a.get("tendon2") else 0.0)
                    what = f"tendon {a['tendon1']}"
                residual = y - sum(c * x ** k for k, c in enumerate(poly[:5]))
                if abs(residual) > COUPLING_TOL:
                    out.append(f"{what} off its <equality> by {residual:.2e}")
    for name, (coef, on, rng) in tendons.items():
        value = length(name, joints)
        if on and not rng[0] - COUPLING_TOL <= value <= rng[1] + COUPLING_TOL:
            out.append(f"tendon {name} length {value:.4f} outside its range {rng}")
    return out


class _MujocoGeometry:
    """The checker's model of an MJCF file: MuJoCo's compiler and mj_kinematics. Collision
    geoms: contype or conaffinity non-zero; a mesh geom as its convex hull (as MuJoCo
    collides it). The root body (the first child of the world) is placed at base_pose."""

    def __init__(self, path: str) -> None:
        import mujoco

        self.mj = mujoco
        self.m = mujoco.MjModel.from_xml_path(path)
        m = self.m
        limits = {}
        for j in range(m.njnt):
            if m.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE) \
                    and m.jnt_limited[j]:
                limits[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)] = tuple(
                    float(v) for v in m.jnt_range[j])
        self.joints = UrdfJoints(limits, {})
        self.geoms = [g for g in range(m.ngeom)
                      if (m.geom_contype[g] or m.geom_conaffinity[g]) and m.geom_bodyid[g] > 0]
        self.samples = [self._geom_samples(g) for g in self.geoms]
        self.root = int(next(b for b in range(1, m.nbody) if m.body_parentid[b] == 0))

    def _qpos(self, joints: dict[str, float]) -> np.ndarray:
        mujoco, m = self.mj, self.m
        qpos = np.array(m.qpos0, float)
        for j in range(m.njnt):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
            if name in joints and m.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE,
                                                    mujoco.mjtJoint.mjJNT_SLIDE):
                qpos[m.jnt_qposadr[j]] = joints[name]
            elif m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                qpos[m.jnt_qposadr[j]:m.jnt_qposadr[j] + 7] = [0, 0, 0, 1, 0, 0, 0]
        return qpos

    def coupling_violations(self, joints: dict[str, float]) -> list[str]:
        """MuJoCo's own evaluation at the reported joint values (mj_fwdPosition): the
        residual (efc_pos) of every active joint / tendon equality row, and every limited
        tendon's length against its range. Every hinge and slide joint must be reported."""
        mujoco, m = self.mj, self.m
        scalar = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)
                 if m.jnt_type[j] in scalar]
        missing = sorted(n for n in names if n not in joints)
        if missing:
            return [f"joints {missing} missing from joint_positions"]
        data = mujoco.MjData(m)
        data.qpos[:] = self._qpos(joints)
        mujoco.mj_fwdPosition(m, data)
        out = []
        kinds = {int(mujoco.mjtEq.mjEQ_JOINT): "joint", int(mujoco.mjtEq.mjEQ_TENDON): "tendon"}
        for r in range(data.nefc):
            if data.efc_type[r] != mujoco.mjtConstraint.mjCNSTR_EQUALITY:
                continue
            e = int(data.efc_id[r])
            kind = kinds.get(int(m.eq_type[e]))
            if kind is not None and abs(data.efc_pos[r]) > COUPLING_TOL:
                obj = mujoco.mjtObj.mjOBJ_JOINT if kind == "joint" else mujoco.mjtObj.mjOBJ_TENDON
                out.append(f"{kind} {mujoco.mj_id2name(m, obj, m.eq_obj1id[e])} off its "
                           f"<equality> by {data.efc_pos[r]:.2e}")
        for t in range(m.ntendon):
            lo, hi = m.tendon_range[t]
            if m.tendon_limited[t] and not lo - COUPLING_TOL <= data.ten_length[t] <= \
                    hi + COUPLING_TOL:
                out.append(f"tendon {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TENDON, t)} "
                           f"length {data.ten_length[t]:.4f} outside its range [{lo}, {hi}]")
        return out

    def _geom_samples(self, g: int) -> np.ndarray:
        import coal

        m, mujoco = self.m, self.mj
        kind, size = m.geom_type[g], np.asarray(m.geom_size[g], float)
        if kind == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = m.geom_dataid[g]
            start, count = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            return sample_triangles(*hull_triangles(np.asarray(m.mesh_vert[start:start + count],
                                                               float)))
        shape = {mujoco.mjtGeom.mjGEOM_SPHERE: lambda: coal.Sphere(size[0]),
                 mujoco.mjtGeom.mjGEOM_CAPSULE: lambda: coal.Capsule(size[0], 2 * size[1]),
                 mujoco.mjtGeom.mjGEOM_CYLINDER: lambda: coal.Cylinder(size[0], 2 * size[1]),
                 mujoco.mjtGeom.mjGEOM_BOX: lambda: coal.Box(*(2 * size)),
                 mujoco.mjtGeom.mjGEOM_ELLIPSOID: lambda: coal.Ellipsoid(*size)}.get(kind)
        if shape is None:
            raise TypeError(f"checker cannot sample MuJoCo geom type {int(kind)}")
        return sample_geometry(shape())

    def place(self, joints: dict[str, float], base: np.ndarray) -> _Placed:
        mujoco, m = self.mj, self.m
        data = mujoco.MjData(m)
        data.qpos[:] = self._qpos(joints)
        mujoco.mj_kinematics(m, data)
        root = _matrix(data.xmat[self.root].reshape(3, 3), data.xpos[self.root])
        to_object = base @ np.linalg.inv(root)
        world, links, names = [], [], []
        for g, local in zip(self.geoms, self.samples):
            M = to_object @ _matrix(data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g])
            world.append(local @ M[:3, :3].T + M[:3, 3])
            links.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g]))
            names.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}")
        poses = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b):
                 to_object @ _matrix(data.xmat[b].reshape(3, 3), data.xpos[b])
                 for b in range(1, m.nbody)}
        return _Placed(world, links, names, poses)


def true_inward_normals(signed_distance: SignedDistance, points: np.ndarray,
                        step: float = GRADIENT_STEP) -> np.ndarray:
    """Inward unit normals [K, 3] of the true shape at `points` [K, 3] [m]: minus the
    central-difference gradient of its signed distance (at an edge: the direction from
    the nearest surface point, or inside, to the nearest face)."""
    points = np.asarray(points, dtype=float)
    grad = np.stack([signed_distance(points + step * e) - signed_distance(points - step * e)
                     for e in np.eye(3)], axis=1)
    return -grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)


def cone_margin_deg(force: np.ndarray, inward_normal: np.ndarray, mu: float) -> float:
    """Angle [deg] by which `force` [3] [N] lies inside the circular cone of coefficient
    mu about `inward_normal` [3] (negative: outside; 0 for a zero force)."""
    f = np.asarray(force, dtype=float)
    norm = float(np.linalg.norm(f))
    if norm < 1e-12:
        return 0.0
    cos = float(np.clip(np.asarray(inward_normal, dtype=float) @ f / norm, -1.0, 1.0))
    return float(np.degrees(np.arctan(mu)) - np.degrees(np.arccos(cos)))


def check_result(result: dict, urdf_path: str, floating_base: bool, signed_distance: SignedDistance,
                 mu: float = 0.5, com=(0.0, 0.0, 0.0), seed: int = 0,
                 num_contacts: int | None = None) -> CheckReport:
    """Every physical check of interfaces.md §2 on one result claimed successful.
    `seed` is accepted for compatibility (the samples are deterministic)."""
    import pinocchio as pin

    report = CheckReport()
    com = np.asarray(com, dtype=float)
    contacts = result.get("contacts") or []
    if not contacts or (num_contacts is not None and len(contacts) != num_contacts):
        report.fail("structure", f"{len(contacts)} contacts, expected {num_contacts or '>= 1'}")
        return report
    positions = np.array([c["position"] for c in contacts], dtype=float)
    normals = np.array([c["normal"] for c in contacts], dtype=float)
    forces = np.array([c["force"] for c in contacts], dtype=float)

    # Wrench: own sum of [f; (p - com) x f].
    achieved = np.concatenate([forces.sum(0), np.cross(positions - com, forces).sum(0)])
    target = np.asarray(result["wrench_target"], dtype=float)
    force_err = float(np.linalg.norm(achieved[:3] - target[:3]))
    torque_err = float(np.linalg.norm(achieved[3:] - target[3:]))
    report.figures.update(force_error=force_err, torque_error=torque_err)
    if force_err > FORCE_TOL or torque_err > TORQUE_TOL:
        report.fail("wrench", f"error {force_err:.2e} N / {torque_err:.2e} N m")

    # Forces in the circular cone about the reported normal; that normal points into the
    # true solid; contacts on the true surface.
    unit_n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    fn = np.einsum("ij,ij->i", forces, unit_n)
    ft = np.linalg.norm(forces - fn[:, None] * unit_n, axis=1)
    if np.any(fn < -1e-9) or np.any(ft > mu * fn + 1e-6):
        report.fail("cone", f"force outside the friction cone: fn={fn}, ft={ft}")
    true_normals = true_inward_normals(signed_distance, positions)
    margins = np.array([cone_margin_deg(f, n, mu) for f, n in zip(forces, true_normals)])
    report.figures["true_cone_margin_deg_min"] = float(margins.min())
    for k in np.flatnonzero(margins < -CONE_ANGLE_TOL_DEG):
        report.fail("true_cone", f"contact {k}: force {-margins[k]:.2f} deg outside the friction "
                                 "cone of the true surface normal")
    # Inward test by finite steps (robust at edges and creases, where the gradient is
    # not defined): 1 mm along the normal must be deeper than 1 mm against it.
    step = 1e-3
    ahead = signed_distance(positions + step * unit_n)
    behind = signed_distance(positions - step * unit_n)
    report.figures["normal_depth_gain_min"] = float(((behind - ahead) / (2 * step)).min())
    if np.any(ahead >= behind):
        report.fail("normal", "reported normal does not point into the object "
                              f"(depth gain {((behind - ahead) / (2 * step)).min():.2f})")
    surface = np.abs(signed_distance(positions))
    report.figures["surface_distance_max"] = float(surface.max())
    if surface.max() > SURFACE_TOL:
        report.fail("surface", f"contact {surface.max() * 1e3:.2f} mm off the true surface")

    # Joints inside the URDF limits; mimic followers consistent with their leaders.
    robot = _RobotGeometry.get(urdf_path, floating_base)
    joints = result["joint_positions"]
    for name, (lo, hi) in robot.joints.limits.items():
        if name not in joints:
            report.fail("limits", f"joint {name} missing from joint_positions")
        elif not lo - LIMIT_TOL <= joints[name] <= hi + LIMIT_TOL:
            report.fail("limits", f"joint {name}={joints[name]:.4f} outside [{lo}, {hi}]")
    for name, (leader, mult, off) in robot.joints.mimic.items():
        if name in joints and leader in joints and abs(
                joints[name] - (mult * joints[leader] + off)) > MIMIC_TOL:
            report.fail("mimic", f"joint {name}={joints[name]:.4f} != {mult} * {leader} + {off}")
    for message in robot.coupling_violations(joints):
        report.fail("coupling", message)

    # Own forward kinematics: every joint set explicitly from the result.
    pose = result["base_pose"]
    quat = np.asarray(pose["orientation_xyzw"], dtype=float)
    if abs(np.linalg.norm(quat) - 1.0) > 1e-3:
        report.fail("structure", f"base orientation quaternion has norm {np.linalg.norm(quat):.4f}")
    base = pin.XYZQUATToSE3(np.concatenate([pose["position"], quat / np.linalg.norm(quat)]))
    placed = robot.place(joints, _matrix(base.rotation, base.translation))
    world_samples = placed.samples

    reach, on_link = [], []
    for contact, position in zip(contacts, positions):
        if contact["link"] not in placed.link_poses:
            report.fail("structure", f"link {contact['link']} not in the robot description")
            continue
        M = placed.link_poses[contact["link"]]
        world = M[:3, :3] @ np.asarray(contact["link_point"], dtype=float) + M[:3, 3]
        reach.append(float(np.linalg.norm(world - position)))
        own = [w for w, link in zip(world_samples, placed.body_links) if link == contact["link"]]
        on_link.append(min((float(np.linalg.norm(w - world, axis=1).min()) for w in own),
                           default=np.inf))
    report.figures["reach_error_max"] = max(reach, default=float("nan"))
    report.figures["link_point_surface_max"] = max(on_link, default=float("nan"))
    if reach and max(reach) > REACH_TOL:
        report.fail("reach", f"fingertip point {max(reach) * 1e3:.2f} mm from its contact")
    if on_link and max(on_link) > LINK_SURFACE_TOL:
        report.fail("link_point", f"link_point {max(on_link) * 1e3:.2f} mm from its link's "
                                  "collision surface")

    # Penetration of every collision body into the true object.
    depth = [float(-signed_distance(w).min()) if len(w) else -np.inf for w in world_samples]
    worst = int(np.argmax(depth)) if depth else -1
    deepest = depth[worst] if depth else 0.0
    report.figures["penetration_max"] = max(deepest, 0.0)
    if deepest > PENETRATION_TOL:
        report.fail("penetration", f"robot geometry {placed.body_names[worst]} "
                                   f"{deepest * 1e3:.2f} mm inside the object")
    return report
