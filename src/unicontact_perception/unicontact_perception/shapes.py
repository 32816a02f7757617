"""Procedural object clouds with exact inward normals (benchmarks, datasets, tests).

Every factory samples points on the surface of a primitive centred at `center` [m]
and returns (points [N, 3] m, inward unit normals [N, 3]) in the primitive's frame
(axes aligned with the frame). Deterministic given `rng` (a numpy Generator or seed).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import InvalidInput

ArrayPair = tuple[np.ndarray, np.ndarray]


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _check(n: int, *sizes: float) -> None:
    if int(n) < 1:
        raise InvalidInput(f"need at least 1 point, got {n}", n=n)
    if not all(np.isfinite(s) and s > 0 for s in sizes):
        raise InvalidInput(f"shape sizes must be finite and > 0, got {sizes}", sizes=sizes)


def sphere_cloud(n: int, radius: float = 0.05, center: Sequence[float] = (0.0, 0.0, 0.0),
                 rng: np.random.Generator | int | None = 0) -> ArrayPair:
    """Uniform samples on a sphere of `radius` [m]; inward normal = -(p - c)/r."""
    _check(n, radius)
    d = _rng(rng).normal(size=(int(n), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.asarray(center, float) + radius * d, -d


def box_cloud(n: int, size: Sequence[float] = (0.1, 0.1, 0.1),
              center: Sequence[float] = (0.0, 0.0, 0.0),
              rng: np.random.Generator | int | None = 0) -> ArrayPair:
    """Area-uniform samples on an axis-aligned box with edge lengths `size` [m]."""
    half = 0.5 * np.asarray(size, float)
    _check(n, *half)
    g = _rng(rng)
    # Faces in pairs (-axis, +axis); face area for axis k is the product of the other two.
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])
    face = g.choice(6, size=int(n), p=np.repeat(areas, 2) / (2 * areas.sum()))
    axis, sign = face // 2, np.where(face % 2 == 0, -1.0, 1.0)
    pts = g.uniform(-1.0, 1.0, size=(int(n), 3)) * half
    rows = np.arange(int(n))
    pts[rows, axis] = sign * half[axis]
    normals = np.zeros((int(n), 3))
    normals[rows, axis] = -sign
    return pts + np.asarray(center, float), normals


def cylinder_cloud(n: int, radius: float = 0.04, height: float = 0.12,
                   center: Sequence[float] = (0.0, 0.0, 0.0),
                   rng: np.random.Generator | int | None = 0) -> ArrayPair:
    """Area-uniform samples on a closed cylinder, axis z, `radius`, `height` [m]."""
    _check(n, radius, height)
    g = _rng(rng)
    side, cap = 2 * np.pi * radius * height, np.pi * radius**2
    part = g.choice(3, size=int(n), p=np.array([side, cap, cap]) / (side + 2 * cap))
    theta = g.uniform(0.0, 2 * np.pi, size=int(n))
    pts = np.zeros((int(n), 3))
    normals = np.zeros((int(n), 3))
    s = part == 0
    pts[s] = np.stack([radius * np.cos(theta[s]), radius * np.sin(theta[s]),
                       g.uniform(-height / 2, height / 2, size=s.sum())], axis=1)
    normals[s] = np.stack([-np.cos(theta[s]), -np.sin(theta[s]), np.zeros(s.sum())], axis=1)
    for k, z_sign in ((1, -1.0), (2, 1.0)):
        c = part == k
        r = radius * np.sqrt(g.uniform(0.0, 1.0, size=c.sum()))  # area-uniform disc
        pts[c] = np.stack([r * np.cos(theta[c]), r * np.sin(theta[c]),
                           np.full(c.sum(), z_sign * height / 2)], axis=1)
        normals[c, 2] = -z_sign
    return pts + np.asarray(center, float), normals


def _signed_pow(x: np.ndarray, e: float) -> np.ndarray:
    return np.sign(x) * np.abs(x) ** e


def superquadric_cloud(n: int, axes: Sequence[float] = (0.05, 0.04, 0.06),
                       eps1: float = 0.5, eps2: float = 0.5,
                       center: Sequence[float] = (0.0, 0.0, 0.0),
                       rng: np.random.Generator | int | None = 0) -> ArrayPair:
    """Superellipsoid samples, uniform in the (eta, omega) parameters (not in area).

    Surface: (|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1) = 1. The outward normal
    of the parametric point (eta, omega) is proportional to
    (cos^(2-e1) eta cos^(2-e2) omega / a, cos^(2-e1) eta sin^(2-e2) omega / b, sin^(2-e1) eta / c)
    with signed powers; the inward normal is its negation.
    """
    a, b, c = (float(v) for v in axes)
    _check(n, a, b, c, eps1, eps2)
    g = _rng(rng)
    eta = g.uniform(-np.pi / 2, np.pi / 2, size=int(n))
    omega = g.uniform(-np.pi, np.pi, size=int(n))
    ce, se, cw, sw = np.cos(eta), np.sin(eta), np.cos(omega), np.sin(omega)
    pts = np.stack([a * _signed_pow(ce, eps1) * _signed_pow(cw, eps2),
                    b * _signed_pow(ce, eps1) * _signed_pow(sw, eps2),
                    c * _signed_pow(se, eps1)], axis=1)
    out = np.stack([_signed_pow(ce, 2 - eps1) * _signed_pow(cw, 2 - eps2) / a,
                    _signed_pow(ce, 2 - eps1) * _signed_pow(sw, 2 - eps2) / b,
                    _signed_pow(se, 2 - eps1) / c], axis=1)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    bad = norm[:, 0] < 1e-12  # parametric poles where the formula degenerates: use the axis
    out[bad] = np.array([0.0, 0.0, 1.0]) * np.sign(pts[bad, 2:3] + 1e-300)
    norm[bad] = 1.0
    return pts + np.asarray(center, float), -out / norm


SHAPES = {
    "sphere": sphere_cloud,
    "box": box_cloud,
    "cylinder": cylinder_cloud,
    "superquadric": superquadric_cloud,
}
