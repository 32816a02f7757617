"""load_robot: any URDF or MJCF (bundled name, file path or URDF XML string) -> RobotModel.

Steps: read + check the description (URDF: resolve mesh paths, package:// and relative, as
ROS does; MJCF: robots/mjcf.py), build the pinocchio model (free-flyer root for a floating
base, URDF mimic joints and MJCF couplings as JointModelMimic) and the coal collision
model, lock joints (MOVO torso/head, MJCF joints couplings leave no motion) with
buildReducedModel, make the meshes usable (outward-wound surfaces,
convex bodies for collision queries: robots/convex.py), pick the contact frames, sample
the surfaces. The sidecar's `joint_limit_margins` narrow the RobotModel's planning limits
(lower/upper), never the pinocchio model's own limits (RobotModel docstring). Results are
cached (keyed also by the description's and the sidecar's modification times): models are
immutable.
"""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np
import pinocchio as pin

from unicontact_perception.errors import RobotModelError, UnknownRobot

from .catalog import DATA_DIR, RobotSpec, bundled_specs, read_sidecar, spec_from_sidecar
from .convex import convex_geometry_model, prepared_collision_model
from .fingers import detect_fingertips, leaf_contact_links
from .mjcf import (apply_couplings, build_mjcf, excluded_body_pairs, is_mjcf_file,
                   loop_closures, mjcf_tree, reference_configuration)
from .model import ContactSurface, JointInfo, LinkSamples, RobotModel
from .samples import (SamplingConfig, contact_surface_points, distal_centroid,
                      distal_direction, link_samples)
from .surfaces import unit_or_none
from .urdf_text import (UrdfTree, default_package_dirs, parse_urdf, resolve_meshes, to_text,
                        urdf_tree)

HAND_RADIUS = 0.15  # [m] contact frames closer than this at mid-range belong to one hand
_CACHE: dict[tuple, RobotModel] = {}
_LOCK = threading.Lock()


def _resolve_source(name_or_urdf: str) -> tuple[str, str, RobotSpec]:
    """(urdf text, label for messages, spec with defaults)."""
    text_in = name_or_urdf.lstrip()
    if text_in.startswith("<mujoco"):
        raise RobotModelError("an MJCF description must be given as a file path (its mesh "
                              "paths are relative to the file)", source="robot_description")
    if text_in.startswith("<"):
        return text_in, "robot_description", RobotSpec(name="robot_description",
                                                       urdf=Path.cwd() / "robot_description")
    specs = bundled_specs()
    if name_or_urdf in specs:
        spec = specs[name_or_urdf]
    else:
        path = Path(name_or_urdf).expanduser()
        if not path.is_file():
            raise UnknownRobot(f"unknown robot '{name_or_urdf}': not a bundled robot "
                               f"({', '.join(specs)}) and not an existing URDF or MJCF file",
                               robot=name_or_urdf, bundled=list(specs))
        path = path.resolve()
        spec = spec_from_sidecar(path.stem, path, read_sidecar(path.with_suffix(".yaml")))
        spec = dataclasses.replace(spec, name=str(path), urdf=path)
    try:
        text = spec.urdf.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotModelError(f"cannot read robot description {spec.urdf}: {exc}",
                              urdf=str(spec.urdf)) from exc
    return text, str(spec.urdf), spec


def _build_pinocchio(text: str, source: str, floating: bool):
    try:
        if floating:
            model = pin.buildModelFromXML(text, pin.JointModelFreeFlyer(), mimic=True)
        else:
            model = pin.buildModelFromXML(text, mimic=True)
        gmodel = pin.buildGeomFromUrdfString(model, text, pin.COLLISION)
    except (ValueError, RuntimeError) as exc:
        raise RobotModelError(f"pinocchio cannot build URDF {source}: {exc}",
                              source=source) from exc
    return model, gmodel


def _lock(model, gmodel, locked: dict[str, float], source: str):
    """Freeze `locked` joints (buildReducedModel). Mimic followers of a locked joint are
    locked with it; their value (scaling * leader + offset) is added to `locked`."""
    if not locked:
        return model, gmodel
    missing = [j for j in locked if not model.existJointName(j)]
    if missing:
        raise RobotModelError(f"URDF {source}: joints to lock {missing} do not exist",
                              joints=missing)
    q_ref = pin.neutral(model)
    for name, value in locked.items():
        joint = model.joints[model.getJointId(name)]
        if joint.shortname() != "JointModelMimic":
            q_ref[joint.idx_q] = value
    leaders = {model.joints[model.getJointId(n)].idx_q: n for n in locked
               if model.joints[model.getJointId(n)].shortname() != "JointModelMimic"}
    for jid in range(1, model.njoints):
        joint, name = model.joints[jid], model.names[jid]
        if joint.shortname() == "JointModelMimic" and joint.idx_q in leaders:
            mim = joint.extract()
            value = mim.scaling * q_ref[joint.idx_q] + mim.offset
            if name in locked and abs(locked[name] - value) > 1e-9:
                raise RobotModelError(f"URDF {source}: locked mimic joint '{name}' = "
                                      f"{locked[name]} disagrees with its leader "
                                      f"'{leaders[joint.idx_q]}' (gives {value})", joint=name)
            locked[name] = float(value)
        elif joint.shortname() == "JointModelMimic" and name in locked:
            raise RobotModelError(f"URDF {source}: mimic joint '{name}' can only be locked "
                                  "with its leader", joint=name)
    ids = sorted(model.getJointId(n) for n in locked)
    return pin.buildReducedModel(model, gmodel, ids, q_ref)


def _joint_infos(model: pin.Model, locked: dict[str, float]) -> list[JointInfo]:
    by_q: dict[int, str] = {}
    infos: list[JointInfo] = []
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        if joint.shortname() in ("JointModelFreeFlyer",):
            continue
        if joint.shortname() != "JointModelMimic":
            by_q[joint.idx_q] = model.names[jid]
    for jid in range(1, model.njoints):
        joint, name = model.joints[jid], model.names[jid]
        kind = joint.shortname()
        if kind == "JointModelFreeFlyer":
            continue
        if kind == "JointModelMimic":
            mim = joint.extract()
            infos.append(JointInfo(name, joint.idx_q, 1, by_q[joint.idx_q],
                                   float(mim.scaling), float(mim.offset)))
        else:
            if joint.nv != 1:
                raise RobotModelError(f"joint '{name}' ({kind}) is not supported; only "
                                      "revolute, continuous and prismatic joints are")
            infos.append(JointInfo(name, joint.idx_q, joint.nq))
    infos += [JointInfo(name, locked_value=value) for name, value in locked.items()]
    return infos


def _description_limits(model: pin.Model) -> dict[str, tuple[float, float]]:
    """{joint: (lower, upper)} of every 1-DOF joint with its own q in `model` (call it
    before mimic joints replace followers: their own ranges are then still there)."""
    out = {}
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        if joint.nq == 1 and joint.nv == 1 and joint.shortname() != "JointModelMimic":
            out[model.names[jid]] = (float(model.lowerPositionLimit[joint.idx_q]),
                                     float(model.upperPositionLimit[joint.idx_q]))
    return out


def _urdf_limits(root) -> dict[str, tuple[float, float]]:
    """{joint: (lower, upper)} of every revolute / prismatic URDF joint, from its <limit>
    (absent attributes are 0, as pinocchio and urdfdom read them); mimic followers too."""
    out = {}
    for joint in root.findall("joint"):
        if joint.get("type") in ("revolute", "prismatic"):
            lim = joint.find("limit")
            attrs = {} if lim is None else lim.attrib
            out[joint.get("name")] = (float(attrs.get("lower", 0.0)),
                                      float(attrs.get("upper", 0.0)))
    return out


def _stamp(path: Path | None) -> int | None:
    """Modification time [ns] of an existing file, else None (never raises)."""
    try:
        return path.stat().st_mtime_ns if path is not None and path.is_file() else None
    except (OSError, ValueError):
        return None


def _sidecar_of(name_or_urdf: str, path: Path | None) -> Path | None:
    """The YAML sidecar a name or description path is read with (it may not exist)."""
    if path is None:
        return None
    try:
        if path.is_file():
            return path.with_suffix(".yaml")
    except (OSError, ValueError):
        return None
    if len(name_or_urdf) < 200 and all(c.isalnum() or c in "_-." for c in name_or_urdf):
        return DATA_DIR / f"{name_or_urdf}.yaml"    # a bundled name
    return None


def detect_contact_frames(tree: UrdfTree, locked: dict[str, float]) -> list[str]:
    """Leaf links of finger chains: links without children that carry collision geometry
    and move relative to the root through at least one non-locked joint (the structural
    first step; load_robot then applies robots/fingers.py's linkage and single-jaw rules)."""
    return leaf_contact_links(tree, locked)


def _contact_surfaces(model, gmodel, frames: list[str], cfg: SamplingConfig,
                      q_mid: np.ndarray, pad_directions: dict[str, tuple[float, ...]]
                      ) -> dict[str, ContactSurface]:
    """Fingertip surface per contact link. The pad faces `pad_directions[link]` (link frame,
    from the sidecar); by default, on a rounded tip, halfway between the direction from
    its fingertip surface to the hand's centre (the centroid of the fingertip surfaces of
    the same hand, those within `HAND_RADIUS`, at the mid-range configuration) and the
    finger's distal direction, on a flat one the direction to that centre. Fingertip
    surfaces, not frame origins: a link's frame may sit far from its pad (a jaw hinged
    at the wrist)."""
    fids = [model.getFrameId(f) for f in frames]
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_mid)
    tips = np.stack([data.oMf[f].act(distal_centroid(model, gmodel, f, cfg)) for f in fids])
    rng = np.random.default_rng(cfg.seed + 2)
    out = {}
    for i, (name, fid) in enumerate(zip(frames, fids)):
        pad = pad_directions.get(name, pad_directions.get("*"))
        same_hand = np.linalg.norm(tips - tips[i], axis=1) < HAND_RADIUS
        flat_pad = None
        if pad is None and same_hand.sum() > 1:
            # Default: a rounded fingertip touches halfway between the hand's centre and
            # its own end (the distal link then stays off the surface; bench numbers in
            # data/kinova_kg3.yaml); a flat pad (no normal near that) faces the centre.
            flat_pad = unit_or_none(data.oMf[fid].rotation.T
                                    @ (tips[same_hand].mean(axis=0) - tips[i]))
            if flat_pad is not None:
                pad = unit_or_none(flat_pad + distal_direction(model, gmodel, fid))
        pad = unit_or_none(pad) if pad is not None else None
        pts, nrm, tip = contact_surface_points(model, gmodel, fid, pad, cfg, rng,
                                               flat_pad_direction=flat_pad)
        out[name] = ContactSurface(name, int(fid), pts, nrm, tip)
    return out


def load_robot(name_or_urdf: str, contact_frames: list[str] | None = None,
               floating_base: bool | None = None, *,
               locked_joints: dict[str, float] | None = None) -> RobotModel:
    """A RobotModel from a bundled name, a URDF path or a robot_description XML string.

    A URDF path or string defaults to a floating base and detected contact frames (or what
    a `<stem>.yaml` sidecar next to the file says). `locked_joints` overrides the joints a
    bundled robot freezes (e.g. {"linear_joint": 0.35} for a raised MOVO torso).
    Raises UnknownRobot (name neither bundled nor a file) or RobotModelError.
    """
    if not isinstance(name_or_urdf, str) or not name_or_urdf.strip():
        raise UnknownRobot(f"robot must be a name, URDF path or URDF string, got "
                           f"{name_or_urdf!r}")
    path = Path(name_or_urdf).expanduser() if len(name_or_urdf) < 4096 else None
    stamp = _stamp(path)
    # The sidecar (locked joints, contact frames, joint_limit_margins, ...) changes the model.
    side_stamp = _stamp(_sidecar_of(name_or_urdf, path))
    key = (name_or_urdf, stamp, side_stamp,
           tuple(contact_frames) if contact_frames is not None else None,
           floating_base, tuple(sorted((locked_joints or {}).items())))
    with _LOCK:
        if key in _CACHE:
            return _CACHE[key]
    text, source, spec = _resolve_source(name_or_urdf)
    floating = spec.floating_base if floating_base is None else bool(floating_base)
    locked = dict(spec.locked_joints)
    locked.update(locked_joints or {})

    is_string = name_or_urdf.lstrip().startswith("<")
    mjcf = not is_string and is_mjcf_file(spec.urdf)
    if mjcf:
        model, gmodel = build_mjcf(spec.urdf, floating)
        if model.njoints > 1 and model.joints[1].shortname() == "JointModelFreeFlyer":
            floating = True     # the root body's own free joint
        tree = mjcf_tree(model, gmodel, source)
        own_limits = _description_limits(model)     # followers' ranges, before couplings
        model, still, _ = apply_couplings(model, spec.urdf)
        for joint, value in still.items():
            if joint in locked and abs(locked[joint] - value) > 1e-9:
                raise RobotModelError(f"MJCF {source}: joint '{joint}' is locked at "
                                      f"{locked[joint]}, but its couplings hold it at "
                                      f"{value}", joint=joint)
            locked[joint] = value
        robot_label = spec.name
    else:
        root = parse_urdf(text, source)
        base_dir = spec.urdf.parent if not is_string else None
        resolve_meshes(root, source, base_dir, [base_dir] * (base_dir is not None)
                       + default_package_dirs())
        tree = urdf_tree(root, source)
        own_limits = _urdf_limits(root)
        model, gmodel = _build_pinocchio(to_text(root), source, floating)
        robot_label = (root.get("name") or "robot_description") if is_string else spec.name
    model, gmodel = _lock(model, gmodel, locked, source)
    gmodel = prepared_collision_model(gmodel, "hull" if mjcf else "triangles")
    convex = convex_geometry_model(gmodel)

    if contact_frames:
        frames = list(contact_frames)
    elif spec.contact_frames:
        frames = list(spec.contact_frames)
    else:
        q_ref = reference_configuration(model) if mjcf else None
        q_ref = pin.neutral(model) if q_ref is None or len(q_ref) != model.nq else q_ref
        q_ref = np.clip(q_ref, model.lowerPositionLimit, model.upperPositionLimit)
        frames = detect_fingertips(tree, locked, model, convex, pin.normalize(model, q_ref),
                                   loop_closures(spec.urdf) if mjcf else set())
    bad = [f for f in frames if f not in tree.children]
    if bad:
        raise RobotModelError(f"robot {spec.name}: contact frame(s) {bad} do not exist; "
                              f"links are {sorted(tree.children)}", frames=bad)
    if not frames:
        raise RobotModelError(f"robot {spec.name}: no contact frames given and none detected "
                              "(no leaf link with collision geometry below a movable joint)")

    joints = _joint_infos(model, locked)
    name = robot_label
    urdf_path = "" if is_string else str(spec.urdf)   # a robot_description has no file
    fmt = "mjcf" if mjcf else "urdf"
    excluded = frozenset(excluded_body_pairs(spec.urdf)) if mjcf else frozenset()
    cfg = SamplingConfig()
    limits = dict(limit_margins=spec.limit_margins, description_limits=own_limits)
    probe = RobotModel(name, urdf_path, floating, model, gmodel, frames, {},
                       LinkSamples(np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3)), [],
                                   np.zeros(0, bool)), joints, spec.description,
                       convex_model=convex, description_format=fmt, excluded_pairs=excluded,
                       **limits)
    surfaces = _contact_surfaces(model, gmodel, frames, cfg, probe.mid_configuration(),
                                 spec.pad_directions)
    samples = LinkSamples(*link_samples(model, gmodel,
                                        {s.frame_id for s in surfaces.values()}, cfg))
    robot = RobotModel(name, urdf_path, floating, model, gmodel, frames, surfaces,
                       samples, joints, spec.description, convex_model=convex,
                       description_format=fmt, excluded_pairs=excluded, **limits)
    with _LOCK:
        _CACHE[key] = robot
    return robot


def bundled_robots() -> list[dict]:
    """interfaces.md §2 listing: name, urdf (absolute), floating_base, contact_frames,
    dof, description. Loads each robot (cached) to report its detected frames and dof."""
    out = []
    for name, spec in bundled_specs().items():
        robot = load_robot(name)
        out.append({"name": name, "urdf": str(spec.urdf),
                    "floating_base": robot.floating_base,
                    "contact_frames": list(robot.contact_frames), "dof": robot.dof,
                    "description": spec.description})
    return out
