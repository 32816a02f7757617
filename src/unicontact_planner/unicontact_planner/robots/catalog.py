"""The bundled robots: every `data/<name>.urdf`, `data/<name>.xml` (MJCF) and/or
`data/<name>.yaml`.

A YAML sidecar is optional and may hold:
  urdf: path relative to data/, absolute, or package://PKG/...  (default: <name>.urdf)
  floating_base: bool          (default true: a hand alone)
  contact_frames: [link, ...]  (default: detected leaf links of finger chains)
  locked_joints: {joint: value} (joints frozen out of the model, e.g. MOVO torso/head)
  description: one line
  pad_direction: [x, y, z]     (fingertip pad normal in each contact link's frame; or
  pad_directions: {link: [x, y, z]}; default: toward the centroid of the contact frames)
  joint_limit_margins: {pattern: margin}  (fnmatch glob over joint names -> margin [rad, or
      m for a prismatic joint] kept from both of that joint's limits while planning, e.g.
      {"*": 0.06, "*gripper_finger*": 0.03}; the LAST matching pattern in file order wins;
      a joint no pattern matches keeps its full range. Quote the patterns: a bare * is a
      YAML alias. Applied by RobotModel to its planning limits lower/upper; see there.)
See robots/README.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path

from unicontact_perception.errors import RobotModelError

from .urdf_text import default_package_dirs, resolve_mesh_path

DATA_DIR = Path(__file__).resolve().parent / "data"


@dataclass(frozen=True)
class RobotSpec:
    name: str
    urdf: Path
    floating_base: bool = True
    contact_frames: tuple[str, ...] | None = None
    locked_joints: dict[str, float] = field(default_factory=dict)
    description: str = ""
    pad_directions: dict[str, tuple[float, ...]] = field(default_factory=dict)  # "*" = all
    # (fnmatch pattern, margin [rad or m]) in sidecar order: joint_limit_margins
    limit_margins: tuple[tuple[str, float], ...] = ()


def joint_margin(margins: tuple[tuple[str, float], ...], joint: str) -> float | None:
    """The margin of `joint`: that of the last pattern in `margins` matching its name
    (fnmatch, case-sensitive), or None when none matches."""
    found = None
    for pattern, margin in margins:
        if fnmatchcase(joint, pattern):
            found = margin
    return found


def read_sidecar(path: Path) -> dict:
    """Parsed YAML sidecar (empty dict when absent)."""
    if not path.is_file():
        return {}
    import yaml

    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise RobotModelError(f"robot sidecar {path} is not valid YAML: {exc}",
                              path=str(path)) from exc
    if not isinstance(data, dict):
        raise RobotModelError(f"robot sidecar {path} must be a mapping", path=str(path))
    return data


def spec_from_sidecar(name: str, urdf_default: Path, side: dict) -> RobotSpec:
    urdf = urdf_default
    if "urdf" in side:
        ref = str(side["urdf"])
        found = resolve_mesh_path(ref, urdf_default.parent, default_package_dirs())
        if found is None:
            raise RobotModelError(f"robot '{name}': URDF '{ref}' not found", urdf=ref)
        urdf = found
    frames = side.get("contact_frames")
    return RobotSpec(
        name=name, urdf=urdf.resolve(),
        floating_base=bool(side.get("floating_base", True)),
        contact_frames=tuple(frames) if frames else None,
        locked_joints={str(k): float(v) for k, v in (side.get("locked_joints") or {}).items()},
        description=str(side.get("description", "")),
        pad_directions=_pad_directions(name, side),
        limit_margins=_limit_margins(name, side))


def _limit_margins(name: str, side: dict) -> tuple[tuple[str, float], ...]:
    """`joint_limit_margins` of a sidecar, checked: a mapping of non-empty str patterns to
    finite margins >= 0 (absent or null: none)."""
    raw = side.get("joint_limit_margins")
    if raw is None:
        return ()
    key = "joint_limit_margins"
    if not isinstance(raw, dict):
        raise RobotModelError(f"robot '{name}': {key} must be a mapping of joint-name "
                              f"pattern to margin [rad or m], got {raw!r}", robot=name,
                              key=key)
    out = []
    for pattern, value in raw.items():
        if not isinstance(pattern, str) or not pattern:
            raise RobotModelError(f"robot '{name}': {key} pattern {pattern!r} must be a "
                                  "non-empty string (a joint-name glob)", robot=name, key=key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(float(value)) or float(value) < 0:
            raise RobotModelError(f"robot '{name}': {key}['{pattern}'] must be a finite "
                                  f"number >= 0 [rad or m], got {value!r}", robot=name,
                                  key=key, pattern=pattern)
        out.append((pattern, float(value)))
    return tuple(out)


def _pad_directions(name: str, side: dict) -> dict[str, tuple[float, ...]]:
    raw = dict(side.get("pad_directions") or {})
    if "pad_direction" in side:
        raw["*"] = side["pad_direction"]
    out = {}
    for link, vec in raw.items():
        if not (isinstance(vec, (list, tuple)) and len(vec) == 3):
            raise RobotModelError(f"robot '{name}': pad direction of '{link}' must be "
                                  f"[x, y, z], got {vec!r}", link=link)
        out[str(link)] = tuple(float(v) for v in vec)
    return out


def bundled_specs() -> dict[str, RobotSpec]:
    names = sorted({p.stem for p in DATA_DIR.glob("*.urdf")}
                   | {p.stem for p in DATA_DIR.glob("*.xml")}
                   | {p.stem for p in DATA_DIR.glob("*.yaml")})

    def default(n: str) -> Path:
        urdf = DATA_DIR / f"{n}.urdf"
        return urdf if urdf.is_file() or not (DATA_DIR / f"{n}.xml").is_file() \
            else DATA_DIR / f"{n}.xml"

    return {n: spec_from_sidecar(n, default(n), read_sidecar(DATA_DIR / f"{n}.yaml"))
            for n in names}
