"""Joint couplings of an MJCF description, as MuJoCo defines them, for a pinocchio model.

MuJoCo's semantics (qpos coordinates; y0, x0, L0 are the values at qpos0, every joint at
its `ref`):
- `<equality><joint joint1=y joint2=x polycoef="a0..a4">`: y - y0 = a0 + a1 (x - x0) +
  a2 (x - x0)^2 + ...; without joint2, y = y0 + a0.
- `<equality><tendon tendon1=L1 tendon2=L2 polycoef>`: the same relation between tendon
  lengths, L1 - L1_0 = poly(L2 - L2_0); without tendon2, L1 = L1_0 + a0 (held at its
  length at qpos0). A fixed tendon's length is L = sum coef_i q_i.
- a limited fixed tendon keeps L inside its `range` (a limit constraint, as a joint's range).
Only `active` equalities count (MuJoCo's default).

What becomes of them here:
- Every linear equality (a2 = a3 = a4 = 0) and every limited fixed tendon whose range is
  narrower than ZERO_WIDTH (held at its midpoint) is one linear equation in the joints.
  The system is solved by Gaussian elimination: each joint it determines (a follower) is
  `scaling * leader + offset` of one free joint (a pinocchio JointModelMimic), or a
  constant (locked, pinocchio buildReducedModel). Chains (a follower of a follower)
  resolve to their root leader. The leader of a group is its first joint in the kinematic
  tree (pinocchio requires a mimic's leader to come before it; an actuated joint usually
  does). A follower determined by two or more free joints cannot be a mimic joint:
  refused (RobotModelError naming it), as is a non-linear polycoef (a linearization would
  put followers where the real hand does not), an equality on a spatial tendon (its length
  is not linear in the joints) and equations that contradict each other.
- Ranges: a leader's range becomes the part of it where every follower stays inside its
  own range and every limited fixed tendon depending on that leader alone stays inside its
  range (exact). An empty result means the description contradicts itself (MuJoCo can
  only simulate it by violating one of its own constraints): refused, naming the joints.
  A leader left with no motion (width < 1e-9) is locked there, with its followers.
- A limited fixed tendon depending on several free joints (Robotiq 2F-85: L = finger -
  3 inner_finger + inner_knuckle in [-1, 1]) is a polytope, not a box. When the joint box
  already satisfies it nothing changes; otherwise the ranges of its joints are shrunk to
  the largest box inside it (one common fraction of every range, actuated joints kept
  whole when that is possible, placed nearest the reference configuration): sound (every
  configuration the planner may pick satisfies the tendon's range) but conservative.
Not modelled: tendon stiffness/springs and damping (forces, not constraints),
`<connect>`/`<weld>` loop closures (robots/fingers.py reads them to find a four-bar's
passive bar), limits of spatial tendons.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from unicontact_perception.errors import RobotModelError

ZERO_WIDTH = 1e-3     # [rad or m] a tendon range this narrow is an equality at its midpoint
LOCK_WIDTH = 1e-9     # [rad or m] a leader range this narrow leaves no motion: locked
RANGE_TOL = 1e-9      # [rad or m] slack when intersecting ranges
PIVOT_TOL = 1e-10     # elimination: smaller coefficients are zero
ACTUATOR_TAGS = ("general", "motor", "position", "velocity", "intvelocity", "damper",
                 "cylinder", "muscle", "adhesion")


@dataclass(frozen=True)
class JointSlot:
    """A hinge or slide joint of the model: its pinocchio joint id (tree order), value at
    qpos0 and range, in MuJoCo's qpos coordinates [rad or m]."""

    name: str
    order: int
    ref: float
    lower: float
    upper: float


@dataclass(frozen=True)
class Mimic:
    """follower = scaling * leader + offset [rad or m]."""

    follower: str
    leader: str
    scaling: float
    offset: float


@dataclass(frozen=True)
class Couplings:
    """How an MJCF's couplings reduce its joints: mimic relations (followers after their
    leaders in tree order), joints left without motion (locked: {name: value}), narrowed
    leader ranges ({name: (lo, hi)}) and one line per coupling read or left out."""

    mimic: list[Mimic] = field(default_factory=list)
    locked: dict[str, float] = field(default_factory=dict)
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


# ----- reading the XML -----------------------------------------------------------------
def mjcf_elements(path: Path) -> list[ET.Element]:
    """The root element of an MJCF file and of each file it <include>s."""
    root = ET.parse(path).getroot()
    out = [root]
    for inc in root.iter("include"):
        ref = inc.get("file", "")
        out.append(ET.parse(path.parent / ref if not Path(ref).is_absolute() else ref).getroot())
    return out


def class_defaults(elements: list[ET.Element]) -> dict[str, dict[str, dict[str, str]]]:
    """{default class: {element tag: attributes}} with MJCF inheritance (a nested
    <default class=..> starts from its parent's); the top-level class is "main"."""
    out: dict[str, dict[str, dict[str, str]]] = {}

    def walk(node: ET.Element, name: str, inherited: dict[str, dict[str, str]]) -> None:
        own = {tag: dict(attrs) for tag, attrs in inherited.items()}
        for child in node:
            if child.tag != "default":
                own.setdefault(child.tag, {}).update(child.attrib)
        out[name] = own
        for child in node.findall("default"):
            walk(child, child.get("class", "main"), own)

    for element in elements:
        for top in element.findall("default"):
            walk(top, top.get("class", "main"), out.get("main", {}))
    return out


def _attrs(element: ET.Element, tag: str, defaults: dict) -> dict[str, str]:
    """An element's attributes over its class's defaults for `tag`."""
    base = defaults.get(element.get("class", "main"), {}).get(tag, {})
    return {**base, **element.attrib}


def _floats(text: str | None, default: list[float]) -> list[float]:
    if text is None:
        return list(default)
    values = [float(v) for v in text.split()]
    return values + list(default[len(values):])


def _autolimits(elements: list[ET.Element]) -> bool:
    compiler = next((c for e in elements for c in e.iter("compiler")), None)
    return compiler is None or compiler.get("autolimits", "true") == "true"


@dataclass(frozen=True)
class _Tendon:
    name: str
    kind: str                        # "fixed" | "spatial"
    coefs: dict[str, float]          # fixed: joint -> coef
    limited: bool
    range: tuple[float, float]


def _tendons(elements: list[ET.Element], defaults: dict) -> dict[str, _Tendon]:
    auto = _autolimits(elements)
    out = {}
    for element in elements:
        for section in element.iter("tendon"):
            for t in section:
                if t.tag not in ("fixed", "spatial"):
                    continue
                a = _attrs(t, "tendon", defaults)
                rng = _floats(a.get("range"), [0.0, 0.0])
                limited = a.get("limited", "auto")
                on = limited == "true" or (limited == "auto" and auto and "range" in a)
                coefs: dict[str, float] = {}
                if t.tag == "fixed":
                    for j in t.findall("joint"):
                        coefs[j.get("joint")] = coefs.get(j.get("joint"), 0.0) + float(
                            j.get("coef", "1"))
                name = t.get("name") or f"tendon{len(out)}"
                out[name] = _Tendon(name, t.tag, coefs, on, (rng[0], rng[1]))
    return out


def _actuated(elements: list[ET.Element], tendons: dict[str, _Tendon]) -> set[str]:
    """Joints an actuator drives: named by joint= / jointinparent=, or in its tendon."""
    out: set[str] = set()
    for element in elements:
        for section in element.iter("actuator"):
            for act in section:
                if act.tag not in ACTUATOR_TAGS:
                    continue
                for key in ("joint", "jointinparent"):
                    if act.get(key):
                        out.add(act.get(key))
                if act.get("tendon") in tendons:
                    out.update(tendons[act.get("tendon")].coefs)
    return out


# ----- the linear system ---------------------------------------------------------------
@dataclass
class _Equation:
    coefs: dict[str, float]
    rhs: float
    label: str


def _tendon_length(t: _Tendon, joints: dict[str, JointSlot], source: str, label: str
                   ) -> tuple[dict[str, float], float]:
    """(coefs, length at qpos0) of a fixed tendon; a spatial one is refused."""
    if t.kind != "fixed":
        raise RobotModelError(f"MJCF {source}: {label} constrains spatial tendon '{t.name}', "
                              "whose length is not linear in the joints: not supported",
                              source=source, tendon=t.name)
    for j in t.coefs:
        _slot(joints, j, source, label)
    return dict(t.coefs), sum(c * joints[j].ref for j, c in t.coefs.items())


def _slot(joints: dict[str, JointSlot], name: str | None, source: str, label: str
          ) -> JointSlot:
    if name not in joints:
        raise RobotModelError(f"MJCF {source}: {label} names joint '{name}', which is not a "
                              "hinge or slide joint of the model", source=source, joint=name)
    return joints[name]


def _linear(poly: list[float], source: str, label: str, names: list[str]) -> None:
    if any(abs(c) > 0 for c in poly[2:5]):
        raise RobotModelError(
            f"MJCF {source}: {label} couples {' and '.join(names)} by a non-linear polynomial "
            f"(polycoef {' '.join(f'{c:g}' for c in poly[:5])}); only linear couplings "
            "(a2 = a3 = a4 = 0) can be modelled as mimic joints", source=source, joints=names)


def _equations(elements: list[ET.Element], defaults: dict, tendons: dict[str, _Tendon],
               joints: dict[str, JointSlot], source: str, notes: list[str]
               ) -> list[_Equation]:
    out: list[_Equation] = []
    for element in elements:
        for section in element.iter("equality"):
            for eq in section:
                a = _attrs(eq, "equality", defaults)
                label = f"<equality><{eq.tag} {a.get('name', '')}>".replace(" >", ">")
                if a.get("active", "true") == "false":
                    notes.append(f"{label}: inactive, ignored (as MuJoCo does)")
                    continue
                poly = _floats(a.get("polycoef"), [0.0, 1.0, 0.0, 0.0, 0.0])
                if eq.tag == "joint":
                    y = _slot(joints, a.get("joint1"), source, label)
                    coefs = {y.name: 1.0}
                    rhs = y.ref + poly[0]
                    if a.get("joint2"):
                        x = _slot(joints, a.get("joint2"), source, label)
                        _linear(poly, source, label, [y.name, x.name])
                        coefs[x.name] = coefs.get(x.name, 0.0) - poly[1]
                        rhs -= poly[1] * x.ref
                    out.append(_Equation(coefs, rhs, label))
                elif eq.tag == "tendon":
                    t1 = tendons.get(a.get("tendon1"))
                    if t1 is None:
                        raise RobotModelError(f"MJCF {source}: {label} names unknown tendon "
                                              f"'{a.get('tendon1')}'", source=source)
                    coefs, rhs = _tendon_length(t1, joints, source, label)
                    rhs += poly[0]
                    if a.get("tendon2"):
                        t2 = tendons.get(a.get("tendon2"))
                        if t2 is None:
                            raise RobotModelError(f"MJCF {source}: {label} names unknown "
                                                  f"tendon '{a.get('tendon2')}'", source=source)
                        _linear(poly, source, label, [t1.name, t2.name])
                        c2, l2 = _tendon_length(t2, joints, source, label)
                        for j, c in c2.items():
                            coefs[j] = coefs.get(j, 0.0) - poly[1] * c
                        rhs -= poly[1] * l2
                    out.append(_Equation(coefs, rhs, label))
                elif eq.tag in ("connect", "weld"):
                    notes.append(f"{label}: loop closure, not modelled (joints stay a tree)")
                else:
                    notes.append(f"{label}: not modelled")
    for t in tendons.values():
        if t.kind == "fixed" and t.limited and t.range[1] - t.range[0] < ZERO_WIDTH:
            label = f"<tendon><fixed {t.name}> range [{t.range[0]:g}, {t.range[1]:g}]"
            for j in t.coefs:
                _slot(joints, j, source, label)
            out.append(_Equation(dict(t.coefs), 0.5 * (t.range[0] + t.range[1]), label))
    return out


def _eliminate(equations: list[_Equation], joints: dict[str, JointSlot], source: str
               ) -> tuple[dict[str, tuple[dict[str, float], float]], list[str]]:
    """Reduced row echelon form with the tree's latest joints as pivots first.
    Returns {follower: ({free joint: coefficient}, constant)} (follower = sum coef * free
    + constant) and the free joints involved."""
    if not equations:
        return {}, []
    names = sorted({j for e in equations for j in e.coefs}, key=lambda n: -joints[n].order)
    col = {n: i for i, n in enumerate(names)}
    A = np.zeros((len(equations), len(names)))
    b = np.array([e.rhs for e in equations], float)
    for r, e in enumerate(equations):
        for j, c in e.coefs.items():
            A[r, col[j]] += c
    scale = np.maximum(np.abs(A).max(axis=1), 1e-300)
    A, b = A / scale[:, None], b / scale
    pivots: list[tuple[int, int]] = []
    row = 0
    for c in range(len(names)):
        if row == len(A):
            break
        best = row + int(np.argmax(np.abs(A[row:, c])))
        if abs(A[best, c]) < PIVOT_TOL:
            continue
        A[[row, best]], b[[row, best]] = A[[best, row]], b[[best, row]]
        b[row] /= A[row, c]
        A[row] /= A[row, c]
        for r in range(len(A)):
            if r != row and abs(A[r, c]) > 0:
                b[r] -= A[r, c] * b[row]
                A[r] -= A[r, c] * A[row]
        pivots.append((row, c))
        row += 1
    for r in range(row, len(A)):
        if abs(b[r]) > 1e-9:
            labels = sorted({e.label for e in equations})
            raise RobotModelError(f"MJCF {source}: the couplings {labels} contradict each "
                                  "other (no joint values satisfy them all)", source=source,
                                  couplings=labels)
    pivot_cols = {c for _, c in pivots}
    out = {}
    for r, c in pivots:
        terms = {names[k]: -float(A[r, k]) for k in range(len(names))
                 if k not in pivot_cols and abs(A[r, k]) > PIVOT_TOL}
        out[names[c]] = (terms, float(b[r]))
    free = [n for i, n in enumerate(names) if i not in pivot_cols]
    return out, free


# ----- ranges --------------------------------------------------------------------------
def intersect_range(rng: tuple[float, float], lo: float, hi: float) -> tuple[float, float]:
    return max(rng[0], min(lo, hi)), min(rng[1], max(lo, hi))


def _express(coefs: dict[str, float], followers: dict, consts: dict[str, float]
             ) -> tuple[dict[str, float], float]:
    """sum coef_j q_j in the free joints: ({leader: d}, e)."""
    out: dict[str, float] = {}
    e = 0.0
    for j, c in coefs.items():
        if j in consts:
            e += c * consts[j]
        elif j in followers:
            leader, s, o = followers[j]
            out[leader] = out.get(leader, 0.0) + c * s
            e += c * o
        else:
            out[j] = out.get(j, 0.0) + c
    return {k: v for k, v in out.items() if abs(v) > PIVOT_TOL}, e


def _shrink_boxes(tendons: list[tuple[_Tendon, dict[str, float], float]],
                  ranges: dict[str, tuple[float, float]], refs: dict[str, float],
                  actuated: set[str], source: str, notes: list[str]) -> None:
    """Largest box inside the joint ranges where every tendon in `tendons` (each: tendon,
    {joint: d}, e with L = sum d q + e) stays inside its range: every range of the joints
    to shrink becomes the same fraction t of itself (t maximal; the passive joints first,
    all of them when the actuated joints' full ranges leave no room), then is placed as
    near its reference value as the tendons allow (a second LP). Mutates `ranges`."""
    from scipy.optimize import linprog

    joints = sorted({j for _, d, _ in tendons for j in d})
    widths = {j: ranges[j][1] - ranges[j][0] for j in joints}

    def solve(shrink: list[str]):
        n = len(shrink)
        idx = {j: i for i, j in enumerate(shrink)}
        rows, rhs = [], []
        for i, j in enumerate(shrink):           # a_j + t W_j <= B_j
            r = np.zeros(n + 1)
            r[i], r[n] = 1.0, widths[j]
            rows.append(r)
            rhs.append(ranges[j][1])
        for t, d, e in tendons:
            up, down = np.zeros(n + 1), np.zeros(n + 1)
            up_c, down_c = e, e
            for j, c in d.items():
                lo, hi = ranges[j]
                if j in idx:
                    up[idx[j]] += c
                    down[idx[j]] += c
                    if c > 0:
                        up[n] += c * widths[j]
                    else:
                        down[n] += c * widths[j]
                else:
                    up_c += max(c * lo, c * hi)
                    down_c += min(c * lo, c * hi)
            rows += [up, -down]
            rhs += [t.range[1] - up_c, -(t.range[0] - down_c)]
        bounds = [(ranges[j][0], None) for j in shrink] + [(0.0, 1.0)]
        cost = np.zeros(n + 1)
        cost[n] = -1.0
        first = linprog(cost, A_ub=np.array(rows), b_ub=np.array(rhs), bounds=bounds,
                        method="highs")
        if first.status != 0:
            return None
        t = float(first.x[n]) * (1 - 1e-9)
        # Placement: minimise sum |a_j + t W_j / 2 - ref_j| / W_j at that t.
        m = n
        c2 = np.concatenate([np.zeros(n), [0.0], 1.0 / np.maximum([widths[j] for j in shrink],
                                                                   1e-12)])
        A2, b2 = [], []
        for r, v in zip(rows, rhs):
            A2.append(np.concatenate([r, np.zeros(m)]))
            b2.append(v)
        for i, j in enumerate(shrink):            # |a + tW/2 - ref| <= s
            ref = float(np.clip(refs[j], *ranges[j]))
            r = np.zeros(n + 1 + m)
            r[i], r[n + 1 + i] = 1.0, -1.0
            A2.append(r)
            b2.append(ref - t * widths[j] / 2)
            r = np.zeros(n + 1 + m)
            r[i], r[n + 1 + i] = -1.0, -1.0
            A2.append(r)
            b2.append(-(ref - t * widths[j] / 2))
        second = linprog(c2, A_ub=np.array(A2), b_ub=np.array(b2),
                         bounds=bounds[:n] + [(t, t)] + [(0.0, None)] * m, method="highs")
        x = second.x if second.status == 0 else first.x
        return t, {j: (float(x[idx[j]]), float(x[idx[j]] + t * widths[j])) for j in shrink}

    passive = [j for j in joints if j not in actuated]
    found = solve(passive) if passive else None
    if found is None or found[0] <= 0.0:
        found = solve(joints)
    if found is None:
        names = [t.name for t, _, _ in tendons]
        raise RobotModelError(f"MJCF {source}: no joint values inside the ranges keep the "
                              f"tendons {names} inside theirs", source=source, tendons=names)
    t, boxes = found
    for j, (lo, hi) in boxes.items():
        notes.append(f"joint {j}: range [{ranges[j][0]:.4g}, {ranges[j][1]:.4g}] shrunk to "
                     f"[{lo:.4g}, {hi:.4g}] (fraction {t:.3f}) to keep tendons "
                     f"{[x.name for x, d, _ in tendons if j in d]} inside their ranges")
        ranges[j] = (lo, max(lo, hi))


def resolve_couplings(path: Path, joints: dict[str, JointSlot], source: str) -> Couplings:
    """The couplings of the MJCF file at `path` over the model's hinge/slide `joints`
    (module docstring). Raises RobotModelError for what cannot be modelled faithfully."""
    elements = mjcf_elements(path)
    defaults = class_defaults(elements)
    tendons = _tendons(elements, defaults)
    notes: list[str] = []
    equations = _equations(elements, defaults, tendons, joints, source, notes)
    solved, _ = _eliminate(equations, joints, source)
    followers: dict[str, tuple[str, float, float]] = {}
    consts: dict[str, float] = {}
    for name, (terms, const) in solved.items():
        if not terms:
            consts[name] = const
        elif len(terms) == 1:
            (leader, s), = terms.items()
            followers[name] = (leader, s, const)
        else:
            expr = " + ".join(f"{c:.4g} * {j}" for j, c in terms.items())
            raise RobotModelError(
                f"MJCF {source}: the couplings make joint '{name}' = {expr} + {const:.4g}, "
                f"a function of {len(terms)} joints; a pinocchio mimic joint follows one",
                source=source, joint=name, leaders=sorted(terms))
    ranges = {n: (s.lower, s.upper) for n, s in joints.items()
              if n not in followers and n not in consts}
    why: dict[str, list[str]] = {n: [f"its range [{r[0]:.4g}, {r[1]:.4g}]"]
                                 for n, r in ranges.items()}
    for name, value in consts.items():
        s = joints[name]
        if not s.lower - RANGE_TOL <= value <= s.upper + RANGE_TOL:
            raise RobotModelError(f"MJCF {source}: the couplings hold joint '{name}' at "
                                  f"{value:.4g}, outside its range [{s.lower:.4g}, "
                                  f"{s.upper:.4g}]", source=source, joint=name)
    for name, (leader, s, o) in followers.items():
        f = joints[name]
        ranges[leader] = intersect_range(ranges[leader], (f.lower - o) / s, (f.upper - o) / s)
        why[leader].append(f"{name} = {s:.4g} * {leader} + {o:.4g} in [{f.lower:.4g}, "
                           f"{f.upper:.4g}]")
    multi = []
    for t in tendons.values():
        if t.kind != "fixed" or not t.limited or t.range[1] - t.range[0] < ZERO_WIDTH:
            continue
        for j in t.coefs:
            _slot(joints, j, source, f"<tendon><fixed {t.name}>")
        d, e = _express(t.coefs, followers, consts)
        if not d:
            if not t.range[0] - RANGE_TOL <= e <= t.range[1] + RANGE_TOL:
                raise RobotModelError(f"MJCF {source}: the couplings hold tendon '{t.name}' "
                                      f"at length {e:.4g}, outside its range {t.range}",
                                      source=source, tendon=t.name)
        elif len(d) == 1:
            (leader, c), = d.items()
            ranges[leader] = intersect_range(ranges[leader], (t.range[0] - e) / c,
                                        (t.range[1] - e) / c)
            why[leader].append(f"tendon {t.name} = {c:.4g} * {leader} + {e:.4g} in "
                               f"[{t.range[0]:.4g}, {t.range[1]:.4g}]")
        else:
            multi.append((t, d, e))
    for name, (lo, hi) in ranges.items():
        if lo > hi + RANGE_TOL:
            raise RobotModelError(
                f"MJCF {source}: the couplings contradict the joint ranges: no value of "
                f"joint '{name}' satisfies {'; '.join(why[name])}", source=source,
                joint=name, constraints=why[name])
        ranges[name] = (lo, max(lo, hi))
    if multi:
        violated = [(t, d, e) for t, d, e in multi
                    if e + sum(max(c * ranges[j][0], c * ranges[j][1]) for j, c in d.items())
                    > t.range[1] + RANGE_TOL
                    or e + sum(min(c * ranges[j][0], c * ranges[j][1]) for j, c in d.items())
                    < t.range[0] - RANGE_TOL]
        if violated:
            refs = {n: s.ref for n, s in joints.items()}
            _shrink_boxes(violated, ranges, refs, _actuated(elements, tendons), source, notes)
    locked = dict(consts)
    for name, (lo, hi) in ranges.items():
        if name in why and len(why[name]) > 1 and hi - lo < LOCK_WIDTH:
            locked[name] = 0.5 * (lo + hi)
            notes.append(f"joint {name}: no motion left ({'; '.join(why[name])}), locked "
                         f"at {locked[name]:.4g}")
    mimic = [Mimic(f, leader, s, o) for f, (leader, s, o) in
             sorted(followers.items(), key=lambda kv: joints[kv[0]].order)]
    for m in mimic:
        notes.append(f"joint {m.follower} = {m.scaling:.6g} * {m.leader} + {m.offset:.6g}")
    changed = {n: r for n, r in ranges.items()
               if n not in locked and r != (joints[n].lower, joints[n].upper)}
    return Couplings(mimic, locked, changed, notes)
