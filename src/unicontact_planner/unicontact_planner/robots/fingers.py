"""Contact frames of an unseen hand: the fingertip links of its finger chains.

Start: the leaf links that carry collision geometry below at least one movable joint
(`leaf_contact_links`). Two kinds of description need more than that, and both are
decided from the description's own structure and geometry, never from names:

- Closed linkages (four-bar fingers: Robotiq 2F, xArm gripper). A kinematic tree cuts
  the loop, leaving the passive bar (inner knuckle) as a leaf. A leaf L is such a bar,
  not a fingertip, when another leaf chain F is tied to it, by a loop closure the
  description states (MJCF <equality><connect|weld> between bodies of the two branches)
  or by overlapping it by more than LINKAGE_OVERLAP at the reference configuration (the
  pose the parts were assembled in, where the loop is closed), and F reaches farther
  from the hand's root, by more than LINKAGE_REACH_MARGIN: the bar ends on the finger,
  the finger goes on to its tip. Two opposed parallel-jaw fingers that touch when
  closed reach equally far, so both stay.
- A single moving jaw (a one-finger gripper closing against its body): the nearest link
  with collision geometry above the jaw's first movable joint is its opposing contact
  frame.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .urdf_text import UrdfTree

LINKAGE_OVERLAP = 1e-3        # [m] branches this deep into each other are one finger
LINKAGE_REACH_MARGIN = 0.010  # [m] a finger reaches this much farther than its bar


def leaf_contact_links(tree: UrdfTree, locked: dict[str, float]) -> list[str]:
    """Leaf links of finger chains: links without children that carry collision geometry
    and move relative to the root through at least one non-locked joint."""
    out = []
    for link in tree.leaf_links():
        movable = [j for j in tree.ancestors_joints(link)
                   if tree.joint_type[j] != "fixed" and j not in locked]
        if movable and tree.has_collision.get(link, False):
            out.append(link)
    return out


def _path_to_root(tree: UrdfTree, link: str) -> list[str]:
    out = [link]
    while link in tree.parent_joint:
        link = tree.joint_parent[tree.parent_joint[link]]
        out.append(link)
    return out


def _branches(tree: UrdfTree, a: str, b: str) -> tuple[list[str], list[str]]:
    """The links of a's and b's chains below their lowest common ancestor."""
    path_a, path_b = _path_to_root(tree, a), _path_to_root(tree, b)
    common = set(path_a) & set(path_b)
    return ([ln for ln in path_a if ln not in common],
            [ln for ln in path_b if ln not in common])


class _Bodies:
    """World poses of the convex bodies at one configuration, grouped by link."""

    def __init__(self, model: pin.Model, convex_model: pin.GeometryModel, q: np.ndarray):
        data, gdata = model.createData(), pin.GeometryData(convex_model)
        pin.updateGeometryPlacements(model, data, convex_model, gdata, q)
        self.model, self.objs = model, convex_model.geometryObjects
        self.poses = [m.copy() for m in gdata.oMg]
        self.by_frame: dict[int, list[int]] = {}
        for i, obj in enumerate(self.objs):
            self.by_frame.setdefault(int(obj.parentFrame), []).append(i)

    def of_link(self, link: str) -> list[int]:
        if not self.model.existFrame(link, pin.FrameType.BODY):
            return []
        return self.by_frame.get(int(self.model.getFrameId(link, pin.FrameType.BODY)), [])

    def distance(self, a: list[int], b: list[int]) -> float:
        """Smallest signed distance [m] between two sets of bodies."""
        import coal

        req = coal.DistanceRequest()
        req.enable_signed_distance = True
        best = np.inf
        for i in a:
            for k in b:
                best = min(best, coal.distance(
                    self.objs[i].geometry, coal.Transform3s(self.poses[i].rotation,
                                                           self.poses[i].translation),
                    self.objs[k].geometry, coal.Transform3s(self.poses[k].rotation,
                                                           self.poses[k].translation),
                    req, coal.DistanceResult()))
        return float(best)

    def reach(self, link: str) -> float:
        """Farthest point [m] of the link's bodies from the root origin."""
        from .surfaces import sample_shape

        rng = np.random.default_rng(0)
        best = 0.0
        for i in self.of_link(link):
            pts, _ = sample_shape(self.objs[i].geometry, 400, rng)
            world = pts @ self.poses[i].rotation.T + self.poses[i].translation
            best = max(best, float(np.linalg.norm(world, axis=1).max()))
        return best


def linkage_bars(tree: UrdfTree, leaves: list[str], model: pin.Model,
                 convex_model: pin.GeometryModel, q_ref: np.ndarray,
                 loop_closures: set[frozenset[str]] = frozenset()) -> list[str]:
    """The leaves that are passive bars of another leaf's closed linkage (module doc)."""
    bodies = _Bodies(model, convex_model, q_ref)
    reach = {leaf: bodies.reach(leaf) for leaf in leaves}
    bars = []
    for bar in leaves:
        for finger in leaves:
            if finger == bar or reach[finger] <= reach[bar] + LINKAGE_REACH_MARGIN:
                continue
            own, other = _branches(tree, bar, finger)
            tied = any(frozenset((x, y)) in loop_closures for x in own for y in other)
            if not tied:
                own_bodies = [i for ln in own for i in bodies.of_link(ln)]
                other_bodies = [i for ln in other for i in bodies.of_link(ln)]
                tied = bool(own_bodies and other_bodies) and \
                    bodies.distance(own_bodies, other_bodies) < -LINKAGE_OVERLAP
            if tied:
                bars.append(bar)
                break
    return bars


def opposing_link(tree: UrdfTree, tip: str, locked: dict[str, float]) -> str | None:
    """For a single moving jaw ending at `tip`: the nearest link with collision geometry
    above the chain's first movable joint (what the jaw closes against), or None."""
    path = _path_to_root(tree, tip)
    first_movable = None
    for link in path[:-1]:
        joint = tree.parent_joint[link]
        if tree.joint_type[joint] != "fixed" and joint not in locked:
            first_movable = link
    if first_movable is None:
        return None
    for link in path[path.index(first_movable) + 1:]:
        if tree.has_collision.get(link, False):
            return link
    return None


def detect_fingertips(tree: UrdfTree, locked: dict[str, float], model: pin.Model,
                      convex_model: pin.GeometryModel, q_ref: np.ndarray,
                      loop_closures: set[frozenset[str]] = frozenset()) -> list[str]:
    """Contact frames of a hand without given ones (module doc), in tree order."""
    leaves = leaf_contact_links(tree, locked)
    bars = set(linkage_bars(tree, leaves, model, convex_model, q_ref, loop_closures)) \
        if len(leaves) > 1 else set()
    tips = [leaf for leaf in leaves if leaf not in bars]
    if len(tips) == 1:
        jaw = opposing_link(tree, tips[0], locked)
        if jaw is not None:
            tips.append(jaw)
    return tips
