"""An independent checker of synthesis results (interfaces.md §2 result JSON).

Shares no code with the pipeline: it parses the URDF itself (XML for limits, pinocchio
built here without mimic support, every joint set from the reported joint_positions), sums
the wrench itself, tests the circular friction cone itself, and measures penetration of
the robot's collision geometry against the TRUE object shape (a signed distance function
supplied by the test, negative inside), not the point cloud.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

FORCE_TOL = 0.01       # [N]
TORQUE_TOL = 5e-4      # [N m]
REACH_TOL = 2e-3       # [m] fingertip point to contact
PENETRATION_TOL = 2e-3  # [m]
SURFACE_TOL = 2e-3     # [m] contact to the true surface
LIMIT_TOL = 1e-6       # [rad] or [m]

SignedDistance = Callable[[np.ndarray], np.ndarray]


@dataclass
class CheckReport:
    failures: list[str] = field(default_factory=list)
    figures: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failures


def urdf_joint_limits(urdf_path: str) -> dict[str, tuple[float, float]]:
    """Position limits of every non-fixed, non-continuous joint, read from the XML."""
    limits = {}
    for joint in ET.parse(urdf_path).getroot().iter("joint"):
        if joint.get("type") in ("revolute", "prismatic"):
            lim = joint.find("limit")
            limits[joint.get("name")] = (float(lim.get("lower", 0)), float(lim.get("upper", 0)))
    return limits


def _package_dirs(urdf_path: str) -> list[str]:
    path = Path(urdf_path).resolve()
    return [str(p) for p in list(path.parents)[:4]]


def _sample_geometry(geometry, rng: np.random.Generator, n: int = 200) -> np.ndarray:
    """Surface samples [n,3] of a coal shape in its own frame."""
    kind = type(geometry).__name__
    if kind == "Sphere":
        d = rng.normal(size=(n, 3))
        return geometry.radius * d / np.linalg.norm(d, axis=1, keepdims=True)
    if kind == "Box":
        h = np.asarray(geometry.halfSide)
        pts = rng.uniform(-1, 1, size=(n, 3)) * h
        axis = rng.integers(0, 3, size=n)
        pts[np.arange(n), axis] = np.sign(rng.uniform(-1, 1, size=n)) * h[axis]
        return pts
    if kind in ("Cylinder", "Capsule"):
        r, hl = geometry.radius, geometry.halfLength
        theta = rng.uniform(0, 2 * np.pi, n)
        z = rng.uniform(-hl, hl, n)
        pts = np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=1)
        if kind == "Capsule":  # plus the hemispherical caps
            d = rng.normal(size=(n, 3))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            caps = r * d + np.where(d[:, 2:3] >= 0, [0, 0, hl], [0, 0, -hl])
            pts = np.concatenate([pts, caps])
        return pts
    if hasattr(geometry, "vertices"):
        return np.asarray(geometry.vertices())
    if hasattr(geometry, "points"):
        return np.asarray(geometry.points())
    raise TypeError(f"checker cannot sample collision shape {kind}")


def check_result(result: dict, urdf_path: str, floating_base: bool, signed_distance: SignedDistance,
                 mu: float = 0.5, com=(0.0, 0.0, 0.0), seed: int = 0) -> CheckReport:
    """Every physical check of interfaces.md §2 on one successful result."""
    import pinocchio as pin

    report = CheckReport()
    com = np.asarray(com, dtype=float)
    contacts = result["contacts"]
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
        report.failures.append(f"wrench error {force_err:.2e} N / {torque_err:.2e} N m")

    # Contacts on the true surface; forces in the circular cone about the reported normal.
    surface = np.abs(signed_distance(positions))
    report.figures["surface_distance_max"] = float(surface.max())
    if surface.max() > SURFACE_TOL:
        report.failures.append(f"contact {surface.max() * 1e3:.1f} mm off the surface")
    unit_n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    fn = np.einsum("ij,ij->i", forces, unit_n)
    ft = np.linalg.norm(forces - fn[:, None] * unit_n, axis=1)
    if np.any(fn < -1e-9) or np.any(ft > mu * fn + 1e-6):
        report.failures.append(f"force outside the friction cone: fn={fn}, ft={ft}")

    # Joints inside the URDF limits.
    limits = urdf_joint_limits(urdf_path)
    joints = result["joint_positions"]
    for name, (lo, hi) in limits.items():
        if name not in joints:
            report.failures.append(f"joint {name} missing from joint_positions")
        elif not lo - LIMIT_TOL <= joints[name] <= hi + LIMIT_TOL:
            report.failures.append(f"joint {name}={joints[name]:.4f} outside [{lo}, {hi}]")

    # Own forward kinematics: every joint set explicitly (mimic joints from the result too).
    root = pin.JointModelFreeFlyer() if floating_base else None
    model = pin.buildModelFromUrdf(urdf_path, root) if root else pin.buildModelFromUrdf(urdf_path)
    geom = pin.buildGeomFromUrdf(model, urdf_path, pin.COLLISION, _package_dirs(urdf_path))
    data, gdata = model.createData(), pin.GeometryData(geom)
    q = pin.neutral(model)
    for jid in range(1, model.njoints):
        jname = model.names[jid]
        idx, nq = model.joints[jid].idx_q, model.joints[jid].nq
        if jname in joints and nq == 1:
            q[idx] = joints[jname]
        elif jname in joints and nq == 2:  # continuous joint: cos, sin
            q[idx:idx + 2] = np.cos(joints[jname]), np.sin(joints[jname])
    pose = result["base_pose"]
    base = pin.XYZQUATToSE3(np.concatenate([pose["position"], pose["orientation_xyzw"]]))
    if floating_base:
        q[:7] = pin.SE3ToXYZQUAT(base)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    pin.updateGeometryPlacements(model, data, geom, gdata)
    offset = pin.SE3.Identity() if floating_base else base  # fixed base: the model's root at base_pose
    reach = []
    for contact in contacts:
        frame = model.getFrameId(contact["link"])
        if frame >= model.nframes:
            report.failures.append(f"link {contact['link']} not in the URDF")
            continue
        world = offset.act(data.oMf[frame].act(np.asarray(contact["link_point"], dtype=float)))
        reach.append(float(np.linalg.norm(world - np.asarray(contact["position"]))))
    report.figures["reach_error_max"] = max(reach) if reach else float("nan")
    if reach and max(reach) > REACH_TOL:
        report.failures.append(f"fingertip {max(reach) * 1e3:.2f} mm from its contact")

    # Penetration of every collision body into the true object.
    rng = np.random.default_rng(seed)
    deepest = 0.0
    for gobj, placement in zip(geom.geometryObjects, gdata.oMg):
        local = _sample_geometry(gobj.geometry, rng)
        M = offset * placement
        world = local @ M.rotation.T + M.translation
        if len(world):
            deepest = max(deepest, float(-signed_distance(world).min()))
    report.figures["penetration_max"] = deepest
    if deepest > PENETRATION_TOL:
        report.failures.append(f"robot geometry {deepest * 1e3:.1f} mm inside the object")
    return report
