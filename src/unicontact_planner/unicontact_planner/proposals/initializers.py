"""Contact proposals: one contact point per region of a region set (paper §3.2's role).

An initializer maps (cloud, regions, region set, wrench) to proposals: arrays [K] of cloud
point indices, the i-th inside the i-th region of the set. They are chosen by name:
    "random"    uniform within each region (the paper's non-learned baseline, seeded)
    "heuristic" robot-aware, non-learned (the default): many uniform tuples, ranked by how
                well one of the hand's shape templates matches them (proposals/hand_templates.py)
                and by the wrench residual of the best forces at them (force_qp); region
                sets no template can match give no proposals
    "network"   UniContactNet (unicontact_planner.learning), when trained weights exist:
                tuples sampled from the network, ranked by the same wrench residual
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.segmentation import Regions

from .hand_templates import hand_templates, matcher, place, placed_penetration
from ..ik.potential_field import PotentialField
from ..refine.trust_region import RegionSurfaces
from ..refine.config import RefineConfig
from .residual_ranking import wrench_residual

INITIALIZERS = ("heuristic", "random", "network")
# Floating hands with fewer joints than this to spare once the K contacts are held
# (nv - 3K: the Panda gripper 1, the KG-3 0, the Allegros >= 10) get no proposal whose
# placed template lies deeper than max_rigid_depth in the object: such templates rarely
# reach a valid IK, and dropping them keeps SR at less cost (docs/tuning.md).
MIN_SPARE_JOINTS = 3


class Initializer(Protocol):
    def propose(self, cloud: ObjectCloud, regions: Regions, region_set: tuple[int, ...],
                wrench: np.ndarray, num_proposals: int, rng: np.random.Generator
                ) -> list[np.ndarray]:
        """Up to `num_proposals` arrays [K] of cloud indices, best first."""


def uniform_tuples(regions: Regions, region_set: tuple[int, ...], count: int,
                   rng: np.random.Generator) -> np.ndarray:
    """[count, K] cloud indices, contact i uniform in region region_set[i]; a region used
    twice gives distinct points when it has enough of them."""
    picks = np.empty((count, len(region_set)), dtype=np.int64)
    for i, r in enumerate(region_set):
        members = regions.members(r)
        picks[:, i] = members[rng.integers(len(members), size=count)]
        for j in range(i):  # redraw collisions with an earlier contact of the same region
            if region_set[j] == r and len(members) > 1:
                clash = picks[:, i] == picks[:, j]
                while clash.any():
                    picks[clash, i] = members[rng.integers(len(members), size=int(clash.sum()))]
                    clash = picks[:, i] == picks[:, j]
    return picks


class RandomInitializer:
    """Each contact drawn uniformly from its region; a repeated region gives distinct points."""

    name = "random"

    def propose(self, cloud, regions, region_set, wrench, num_proposals, rng):
        return list(uniform_tuples(regions, tuple(region_set), num_proposals, rng))


class HeuristicInitializer:
    """Robot-aware proposals without learning (module docstring, "heuristic").

    `candidates` uniform tuples are scored by the template misfit (hand_templates: about 1
    per cm of pair-distance error). Each of the `shortlist` best is snapped: its matched
    template is rigidly fitted onto it and every contact moves to the point of its region
    nearest to the placed pad, then re-matched. Score = misfit + weighted wrench residual
    of the force QP / `residual_scale` [N] + depth of the placed hand inside the object /
    `penetration_scale` [m]. Tuples still above `max_misfit` are never proposed, nor, on
    a hand with fewer than MIN_SPARE_JOINTS joints to spare, those whose placed template
    lies deeper than `max_rigid_depth` [m] in the object. (Normals a parallel jaw's pads
    cannot face flat are proposed: the IK touches them with a pad edge.)
    """

    name = "heuristic"

    def __init__(self, robot, candidates: int = 192, shortlist: int = 12,
                 residual_scale: float = 0.5, penetration_scale: float = 0.004,
                 max_misfit: float = 6.0, max_rigid_depth: float = 0.010,
                 refine: RefineConfig | None = None) -> None:
        self.robot = robot
        # A fixed-base arm's reach depends on where it stands, not on a hand shape alone:
        # its proposals are ranked by the wrench residual only (the IK decides reach).
        self.templates = hand_templates(robot) if robot.floating_base else None
        self.candidates, self.shortlist = candidates, shortlist
        self.residual_scale, self.penetration_scale = residual_scale, penetration_scale
        self.max_misfit, self.max_rigid_depth = max_misfit, max_rigid_depth
        self.refine = refine or RefineConfig()
        self._cached: tuple | None = None

    def _geometry(self, cloud: ObjectCloud, regions: Regions):
        """Potential field and per-region KD-trees of this cloud (built once per cloud)."""
        if self._cached is None or self._cached[0] is not cloud or self._cached[1] is not regions:
            self._cached = (cloud, regions, PotentialField(cloud.points, cloud.normals),
                            RegionSurfaces.of_cloud(cloud, regions.labels))
        return self._cached[2], self._cached[3]

    def _snap(self, cloud, surfaces, region_set, idx, template, amap) -> np.ndarray:
        """The tuple moved onto the placed template's pads (nearest points, same regions)."""
        R, t = place(self.templates, template, amap, cloud.points[idx], cloud.normals[idx])
        pads = self.templates.pads[template, amap] @ R.T + t
        snapped = np.array([surfaces.nearest(int(r), p) for r, p in zip(region_set, pads)])
        return snapped if len(set(snapped.tolist())) == len(snapped) else idx

    def propose(self, cloud, regions, region_set, wrench, num_proposals, rng):
        K = len(region_set)
        if K > len(self.robot.contact_frames):
            return []
        if self.templates is None:
            return self._by_residual(cloud, regions, region_set, wrench, num_proposals, rng)
        match = matcher(self.templates, K)
        tuples = uniform_tuples(regions, tuple(region_set), self.candidates, rng)
        cost, template, amap = match.match(cloud.points[tuples], cloud.normals[tuples])
        order = np.argsort(cost, kind="stable")[:self.shortlist]
        field, surfaces = self._geometry(cloud, regions)
        # A hand with few joints to spare once the contacts are held (nv - 3K) cannot
        # route its links around the object: a deep placed template predicts a failed IK.
        spare = self.robot.model.nv - 3 * K
        max_depth = self.max_rigid_depth if spare < MIN_SPARE_JOINTS else np.inf
        scored, seen = [], set()
        for b in order:
            idx = self._snap(cloud, surfaces, region_set, tuples[b], template[b], amap[b])
            if tuple(idx.tolist()) in seen:
                continue
            seen.add(tuple(idx.tolist()))
            pts, nrm = cloud.points[idx], cloud.normals[idx]
            c, m, a = (x[0] for x in match.match(pts[None], nrm[None]))
            if c > self.max_misfit:
                continue
            R, t = place(self.templates, m, a, pts, nrm)
            depth = placed_penetration(self.templates, m, R, t, field)
            if depth > max_depth:
                continue
            score = c + depth / self.penetration_scale
            residual = wrench_residual(pts, nrm, wrench, cloud.com, self.refine)
            if np.isfinite(residual):
                scored.append((score + residual / self.residual_scale, idx))
        scored.sort(key=lambda item: item[0])
        return [idx for _, idx in scored[:num_proposals]]

    def _by_residual(self, cloud, regions, region_set, wrench, num_proposals, rng):
        tuples = uniform_tuples(regions, tuple(region_set), self.shortlist, rng)
        scored = [(wrench_residual(cloud.points[idx], cloud.normals[idx], wrench, cloud.com,
                                   self.refine), b) for b, idx in enumerate(tuples)]
        scored = sorted(item for item in scored if np.isfinite(item[0]))
        return [tuples[b].copy() for _, b in scored[:num_proposals]]


def make_initializer(name: str, robot=None) -> Initializer:
    """The initializer called `name` (INITIALIZERS) for `robot` (a RobotModel; the
    robot-aware ones need it). InvalidInput for an unknown or unavailable one."""
    if name == "random":
        return RandomInitializer()
    if name == "heuristic":
        if robot is None:
            raise InvalidInput("the heuristic initializer needs the robot model", init=name)
        return HeuristicInitializer(robot)
    if name == "network":
        try:
            from .network import NetworkInitializer
        except ImportError as exc:
            raise InvalidInput("the network initializer is not available in this build "
                               f"({exc}); use --init heuristic", init=name) from exc
        return NetworkInitializer(robot=robot)
    raise InvalidInput(f"unknown initializer {name!r}; choose one of {', '.join(INITIALIZERS)}",
                       init=name)
