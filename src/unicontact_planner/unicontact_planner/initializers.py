"""Contact proposals: one contact point per region of a region set (paper §3.2's role).

An initializer maps (cloud, regions, region set, wrench) to proposals: arrays [K] of cloud
point indices, the i-th inside the i-th region of the set. They are chosen by name:
    "random"    uniform within each region (non-learned baseline, seeded)
    "heuristic" the point of each region whose friction-cone wrenches best align with the
                target wrench, then random ones
    "network"   UniContactNet (unicontact_planner.learning), when trained weights exist
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.segmentation import Regions


class Initializer(Protocol):
    def propose(self, cloud: ObjectCloud, regions: Regions, region_set: tuple[int, ...],
                wrench: np.ndarray, num_proposals: int, rng: np.random.Generator
                ) -> list[np.ndarray]:
        """Up to `num_proposals` arrays [K] of cloud indices, best first."""


class RandomInitializer:
    """Each contact drawn uniformly from its region; a repeated region gives distinct points."""

    name = "random"

    def propose(self, cloud, regions, region_set, wrench, num_proposals, rng):
        members = {r: regions.members(r) for r in set(region_set)}
        proposals = []
        for _ in range(num_proposals):
            picks, used = [], set()
            for r in region_set:
                candidates = [i for i in members[r] if i not in used] or list(members[r])
                choice = int(candidates[rng.integers(len(candidates))])
                used.add(choice)
                picks.append(choice)
            proposals.append(np.asarray(picks, dtype=np.int64))
        return proposals


def make_initializer(name: str) -> Initializer:
    """The initializer called `name` (InvalidInput for an unknown or unavailable one)."""
    if name == "random":
        return RandomInitializer()
    if name == "network":
        try:
            from .learning.initializer import NetworkInitializer
        except ImportError as exc:
            raise InvalidInput("the network initializer is not available in this build "
                               f"({exc}); use --init random", init=name) from exc
        return NetworkInitializer()
    raise InvalidInput(f"unknown initializer {name!r}; choose 'random' or 'network'", init=name)
