"""MJCF (MuJoCo XML) descriptions -> pinocchio model + collision geometry + link tree.

pinocchio's MJCF parser builds the model (compiler angle/eulerseq, default classes,
meshdir, mesh scale, joint `ref`: its kinematics at q equal MuJoCo's at qpos = q; a test
compares them with mj_kinematics). Before it runs, the XML is read here so that a
missing <include> file is a `RobotModelError` naming it, and a missing mesh file is named
when the parser fails. After it, the joint limits are put right:
- they are MuJoCo's compiled ranges when MuJoCo accepts the file (pinocchio 4.1 reports
  some ranges shifted by the joint's `ref`, depending on where the attributes are
  written, while its kinematics use qpos itself);
- a hinge without a range gets [-pi, pi] (the planner samples joint ranges); a slide
  without one is refused.
Collision bodies are the geoms pinocchio classes as collision (contype or conaffinity
non-zero); a mesh geom collides as its convex hull in MuJoCo, so it becomes one
(robots/convex.py). Equality constraints and tendons are not modelled: joints are
independent inside their ranges. The root body sits at the model's origin (its pos/quat
in <worldbody> is dropped, as for a URDF root link); `base_pose` is that body's pose.
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin

from unicontact_perception.errors import RobotModelError

from .urdf_text import UrdfTree

REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")
PRISMATIC = ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")


def is_mjcf_file(path: Path) -> bool:
    """True when the file's root element is <mujoco> (read from its first bytes)."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(4096).decode("utf-8", "replace")
    except OSError:
        return False
    body = head.split("?>", 1)[-1] if head.lstrip().startswith("<?xml") else head
    while "<!--" in body and body.lstrip().startswith("<!--"):
        body = body.split("-->", 1)[-1]
    return body.lstrip().startswith("<mujoco")


def _parse(path: Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise RobotModelError(f"malformed MJCF {path}: {exc}", source=str(path)) from exc
    except OSError as exc:
        raise RobotModelError(f"cannot read MJCF {path}: {exc}", source=str(path)) from exc


def check_mjcf(path: Path) -> tuple[ET.Element, list[tuple[str, Path]]]:
    """Parse the MJCF file, check every <include> file exists and that it has one root
    body; returns the root element and the (reference, path looked for) of each mesh file
    that is missing (a visual-only mesh may be, so only a failed build reports them).
    Raises RobotModelError."""
    root = _parse(path)
    if root.tag != "mujoco":
        raise RobotModelError(f"malformed MJCF {path}: root element is <{root.tag}>, "
                              "expected <mujoco>", source=str(path))
    elements = [root]
    base = path.parent
    for inc in list(root.iter("include")):
        ref = inc.get("file", "")
        target = (base / ref) if not Path(ref).is_absolute() else Path(ref)
        if not target.is_file():
            raise RobotModelError(f"MJCF {path}: included file '{ref}' not found "
                                  f"(looked for {target})", source=str(path), file=ref)
        elements.append(_parse(target))
    compiler = next((c for e in elements for c in e.iter("compiler")), None)
    meshdir = (compiler.get("meshdir") or compiler.get("assetdir") or "") if compiler is not None \
        else ""
    mesh_base = base / meshdir if not Path(meshdir).is_absolute() else Path(meshdir)
    missing = []
    for element in elements:
        for mesh in element.iter("mesh"):
            ref = mesh.get("file")
            if ref is None:
                continue   # inline vertices, or a <mesh> reference elsewhere
            target = mesh_base / ref if not Path(ref).is_absolute() else Path(ref)
            if not target.is_file():
                missing.append((ref, target))
    worldbody = [w for e in elements for w in e.findall("worldbody")]
    bodies = [b for w in worldbody for b in w.findall("body")]
    if len(bodies) != 1:
        raise RobotModelError(f"MJCF {path}: <worldbody> holds {len(bodies)} top-level "
                              "bodies; a manipulator description needs exactly one root "
                              "body", source=str(path), bodies=len(bodies))
    return root, missing


def has_free_joint(root: ET.Element) -> bool:
    """The root body carries a <freejoint/> or joint type="free" (its own floating base)."""
    body = root.find("worldbody/body")
    if body is None:
        return False
    return body.find("freejoint") is not None or any(
        j.get("type") == "free" for j in body.findall("joint"))


def build_mjcf(path: Path, floating: bool):
    """(pinocchio Model, collision GeometryModel) of an MJCF file; a free-flyer root joint
    when `floating` (unless the root body has its own free joint)."""
    root, missing = check_mjcf(path)
    own_free = has_free_joint(root)
    try:
        with warnings.catch_warnings():   # pinocchio deprecation chatter
            warnings.simplefilter("ignore")
            if floating and not own_free:
                model = pin.buildModelFromMJCFAndRootJoint(str(path), pin.JointModelFreeFlyer())
            else:
                model = pin.buildModelFromMJCF(str(path))
            gmodel = pin.buildGeomFromMJCF(model, str(path), pin.COLLISION)
    except (ValueError, RuntimeError, IndexError, KeyError) as exc:
        if missing:
            listed = "; ".join(f"'{ref}' (looked for {target})" for ref, target in missing)
            raise RobotModelError(f"MJCF {path}: mesh file(s) not found: {listed}",
                                  source=str(path), meshes=[r for r, _ in missing]) from exc
        raise RobotModelError(f"pinocchio cannot build MJCF {path}: {exc}",
                              source=str(path)) from exc
    if own_free and not floating:
        raise RobotModelError(f"MJCF {path}: the root body has a free joint, so the robot "
                              "cannot have a fixed base", source=str(path))
    _fix_limits(model, str(path), _mujoco_ranges(path))
    return model, gmodel


def _mujoco_ranges(path: Path) -> dict[str, tuple[float, float] | None] | None:
    """{joint: (lo, hi) in qpos coordinates, or None when unlimited} from MuJoCo's own
    compiler; None when MuJoCo refuses the file."""
    try:
        import mujoco

        m = mujoco.MjModel.from_xml_path(str(path))
    except (ImportError, ValueError):
        return None
    out = {}
    for j in range(m.njnt):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        if name:
            out[name] = tuple(float(v) for v in m.jnt_range[j]) if m.jnt_limited[j] else None
    return out


def _fix_limits(model: pin.Model, source: str, ranges: dict | None) -> None:
    """Joint limits in MuJoCo's joint coordinates (qpos): MuJoCo's compiled ranges when
    it accepts the file (pinocchio 4.1 shifts some ranges by the joint's `ref`, depending
    on where the attributes are written), else pinocchio's; an unlimited hinge gets
    [-pi, pi]; an unlimited slide is refused."""
    lower = np.array(model.lowerPositionLimit, float)
    upper = np.array(model.upperPositionLimit, float)
    for jid in range(1, model.njoints):
        joint, name = model.joints[jid], model.names[jid]
        kind = joint.shortname()
        if kind not in REVOLUTE + PRISMATIC:
            continue
        i = joint.idx_q
        lo, hi = lower[i], upper[i]
        unlimited = not (np.isfinite(lo) and np.isfinite(hi)) or abs(lo) > 1e100 \
            or abs(hi) > 1e100
        if ranges is not None and name in ranges:
            unlimited = ranges[name] is None
            if not unlimited:
                lo, hi = ranges[name]
        if unlimited:
            if kind in PRISMATIC:
                raise RobotModelError(f"MJCF {source}: slide joint '{name}' has no range",
                                      source=source, joint=name)
            lo, hi = -math.pi, math.pi
        lower[i], upper[i] = lo, hi
    model.lowerPositionLimit, model.upperPositionLimit = lower, upper


def mjcf_tree(model: pin.Model, gmodel: pin.GeometryModel, source: str) -> UrdfTree:
    """The body/joint topology of a pinocchio model built from MJCF, as a UrdfTree: links
    are bodies, a body welded to its parent hangs on a "fixed" joint (pinocchio's
    FIXED_JOINT frame), the added root free-flyer is left out; a body jointed to the
    world (a fixed-base model) hangs below the link "universe"."""
    frames = model.frames
    bodies = [i for i, f in enumerate(frames) if f.type == pin.FrameType.BODY]
    tree = UrdfTree(root_link="", children={frames[b].name: [] for b in bodies})
    with_geometry = {int(o.parentFrame) for o in gmodel.geometryObjects}
    roots = set()
    for b in bodies:
        name = frames[b].name
        tree.has_collision[name] = b in with_geometry
        via = int(frames[b].parentFrame)
        if frames[via].type == pin.FrameType.JOINT:
            kind = model.joints[frames[via].parentJoint].shortname()
            jtype = ("revolute" if kind in REVOLUTE else "prismatic" if kind in PRISMATIC
                     else "floating")
        else:
            kind, jtype = "fixed", "fixed"
        parent = int(frames[via].parentFrame) if via != 0 else 0
        while parent != 0 and frames[parent].type != pin.FrameType.BODY:
            parent = int(frames[parent].parentFrame)
        if via == 0 or kind == "JointModelFreeFlyer" or (parent == 0 and jtype == "fixed"):
            roots.add(name)
            continue
        parent_name = frames[parent].name if parent != 0 else "universe"
        if parent == 0:
            tree.children.setdefault("universe", [])
            tree.has_collision.setdefault("universe", False)
            roots.add("universe")
        joint_name = frames[via].name if frames[via].type in (
            pin.FrameType.JOINT, pin.FrameType.FIXED_JOINT) else f"{name}_fixed"
        tree.parent_joint[name] = joint_name
        tree.joint_parent[joint_name] = parent_name
        tree.joint_child[joint_name] = name
        tree.joint_type[joint_name] = jtype
        tree.children[parent_name].append(name)
    if len(roots) != 1:
        raise RobotModelError(f"MJCF {source}: expected one root body, found {sorted(roots)}",
                              source=source)
    tree.root_link = roots.pop()
    return tree


def loop_closures(path: Path) -> set[frozenset[str]]:
    """Body pairs an MJCF <equality> ties together (connect / weld between body1 and
    body2): the cut edges of closed linkages."""
    root, _ = check_mjcf(path)
    elements = [root] + [_parse(path.parent / inc.get("file", ""))
                         for inc in root.iter("include")]
    out = set()
    for element in elements:
        for eq in element.iter("equality"):
            for tie in list(eq.findall("connect")) + list(eq.findall("weld")):
                a, b = tie.get("body1"), tie.get("body2")
                if a and b:
                    out.add(frozenset((a, b)))
    return out


def reference_configuration(model: pin.Model) -> np.ndarray | None:
    """MuJoCo's qpos0 (every joint at its `ref`: the pose the XML describes), if given."""
    for item in model.referenceConfigurations:
        if item.key() == "qpos0":
            return np.array(item.data(), float)
    return None


def excluded_body_pairs(path: Path) -> set[frozenset[str]]:
    """Body pairs the MJCF never lets collide: named in <contact><exclude>, or (from
    MuJoCo's compiled model) with no pair of colliding geoms whose contype/conaffinity
    bitmasks match ((contype_a & conaffinity_b) | (contype_b & conaffinity_a) == 0).
    When MuJoCo refuses the file, only the <exclude> elements count."""
    root, _ = check_mjcf(path)
    elements = [root] + [_parse(path.parent / inc.get("file", ""))
                         for inc in root.iter("include")]
    out = {frozenset((e.get("body1"), e.get("body2"))) for element in elements
           for contact in element.iter("contact") for e in contact.findall("exclude")
           if e.get("body1") and e.get("body2")}
    try:
        import mujoco

        m = mujoco.MjModel.from_xml_path(str(path))
    except (ImportError, ValueError):
        return out
    geoms = [g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]]
    by_body: dict[int, list[int]] = {}
    for g in geoms:
        by_body.setdefault(int(m.geom_bodyid[g]), []).append(g)
    bodies = sorted(by_body)
    for i, a in enumerate(bodies):
        for b in bodies[i + 1:]:
            if not any((m.geom_contype[x] & m.geom_conaffinity[y])
                       or (m.geom_contype[y] & m.geom_conaffinity[x])
                       for x in by_body[a] for y in by_body[b]):
                out.add(frozenset((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, a),
                                   mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b))))
    return out
