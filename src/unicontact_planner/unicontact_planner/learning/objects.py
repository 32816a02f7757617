"""Procedural training objects (paper §4): never the held-out mesh sets.

Kinds: the bench generator's primitives, superquadrics, random convex hulls and non-convex
unions (bench/objects.py, reused with a disjoint seed range so no bench object is seen in
training), plus articulated-style parts: a U-shaped handle (bar on two posts) and a door
slab with a handle. Every object is centred at its centre of mass (the origin) and
rescaled so its largest extent is `size` [m] (chosen per hand, see `hand_scaled_size`).
Clouds: area-uniform samples with exact inward normals (ObjectCloud convention).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.shapes import Box, Cylinder

from ..scenarios.objects import KINDS as BENCH_KINDS, make_object
from ..scenarios.shapes import Placed, Union

KINDS = (*BENCH_KINDS, "handle", "door")
SEED_OFFSET = 1_000_000_007  # training seeds never collide with the bench's (seed*100003+i)


def _handle(rng: np.random.Generator) -> Union:
    """A bar on two posts (a drawer / door handle), bar along x, posts along z [m]."""
    length, bar_r = rng.uniform(0.08, 0.14), rng.uniform(0.008, 0.015)
    gap, post = rng.uniform(0.02, 0.04), rng.uniform(0.008, 0.014)
    parts = [Placed(Cylinder(bar_r, length), Rotation.from_euler("y", 90, degrees=True)
                    .as_matrix(), [0.0, 0.0, gap])]
    for x in (-0.4 * length, 0.4 * length):
        parts.append(Placed(Box([2 * post, 2 * post, gap + bar_r]), np.eye(3),
                            [x, 0.0, 0.5 * (gap + bar_r)]))
    return Union(parts)


def _door(rng: np.random.Generator) -> Union:
    """A slab (door / drawer front) with a handle on its face [m]."""
    w, h, t = rng.uniform(0.10, 0.16), rng.uniform(0.08, 0.16), rng.uniform(0.015, 0.03)
    handle = _handle(rng)
    parts = [Placed(Box([w, h, t]), np.eye(3), [0.0, 0.0, -0.5 * t])]
    R = Rotation.from_euler("z", rng.choice([0.0, 90.0]), degrees=True).as_matrix()
    parts += [Placed(p.shape, R @ p.R, R @ p.t) for p in handle.parts]
    return Union(parts)


class TrainingObject:
    """A solid with its com at the origin; sample() -> (points, outward normals) [m]."""

    def __init__(self, kind: str, seed: int) -> None:
        self.kind, self.seed = kind, int(seed)
        rng = np.random.default_rng([SEED_OFFSET, self.seed])
        if kind in BENCH_KINDS:
            self.shape = make_object(kind, SEED_OFFSET + self.seed).shape
        else:
            local = _handle(rng) if kind == "handle" else _door(rng)
            com = local.monte_carlo_centroid(num_samples=40_000, seed=self.seed)
            R = Rotation.random(random_state=rng).as_matrix()
            self.shape = Placed(local, R, -R @ com)
        pts, _ = self.shape.sample(3000, np.random.default_rng(7))
        self.extent = float(np.max(np.ptp(pts, axis=0)))

    def cloud(self, n: int, size: float, rng: np.random.Generator) -> ObjectCloud:
        """n surface samples rescaled to largest extent `size` [m], inward normals."""
        pts, out = self.shape.sample(int(n), rng)
        return ObjectCloud.create(pts * (size / self.extent), -out, frame="object",
                                  com=np.zeros(3))


def hand_span(robot) -> float:
    """Largest extent [m] of the hand's fingertip pad centres over its feature configs."""
    tips = []
    for q in robot.feature_configurations():
        for s in robot.contact_surfaces.values():
            tips.append(robot.point_positions(q, [s.frame_id], s.points[[s.tip_index]])[0])
    tips = np.asarray(tips)
    return float(np.max(np.linalg.norm(tips[:, None] - tips[None], axis=2)))


def hand_scaled_size(robot, rng: np.random.Generator) -> float:
    """Object size [m] for this hand: 0.4-1.0 x the fingertip span, within 4-16 cm."""
    return float(np.clip(rng.uniform(0.4, 1.0) * hand_span(robot), 0.04, 0.16))
