"""Contact wrench geometry shared by region sets, refinement, IK checks and datasets.

Conventions (paper §2):
- A contact at point p [m] with inward unit normal n has a local frame R = [t1 t2 n]
  (columns, object frame), z along the inward normal.
- A contact force in local coordinates f = (f_t1, f_t2, f_n) [N] maps to the object
  frame as R f, and to the wrench about the reference point c (centre of mass) [m] as
  w = G(p) f = [R; [p - c]x R] f = [force [N]; torque [N m]].
- The true friction cone is ||(f_t1, f_t2)|| <= mu f_n. The polyhedral cone has k_f
  edges (mu cos θ_j, mu sin θ_j, 1), θ_j = 2πj / k_f: its vertices lie on the true
  cone, so every force it spans is inside the true cone (inscribed). The same cone as
  halfspaces: facet j between edges j and j+1 has outward normal
  (cos φ_j, sin φ_j, -mu cos(π/k_f)), φ_j = (2j + 1)π / k_f (`friction_cone_facets`).
- Moving a contact in its tangent plane, p -> p + δ1 t1 + δ2 t2 with the frame held,
  changes G(p) f by `wrench_tangent_jacobian` @ δ (the paper's ∇G(p*) δp f*, eq. (3)).

This module lives in the perception package because region-set feasibility needs it
and the planner depends on perception, not the other way round.
"""

from __future__ import annotations

import numpy as np

from .errors import InvalidInput


def _as_points(points: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidInput(f"{name} must have shape [N, 3], got {arr.shape}", shape=arr.shape)
    return arr


def tangent_basis(normals: np.ndarray) -> np.ndarray:
    """Local contact frames R [N, 3, 3] (columns t1, t2, n) for unit normals [N, 3].

    Deterministic and smooth away from n ≈ ±x: t1 = normalize(a x n) with the helper
    axis a = x, or a = y where |n_x| > 0.9.
    """
    n = _as_points(normals, "normals")
    norms = np.linalg.norm(n, axis=1)
    if np.any(~np.isfinite(norms)) or np.any(norms < 1e-9):
        raise InvalidInput("normals must be finite and non-zero", bad=int(np.sum(~(norms > 1e-9))))
    n = n / norms[:, None]
    helper = np.zeros_like(n)
    use_y = np.abs(n[:, 0]) > 0.9
    helper[~use_y, 0] = 1.0
    helper[use_y, 1] = 1.0
    t1 = np.cross(helper, n)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    return np.stack([t1, t2, n], axis=2)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices [..., 3, 3] with skew(v) @ u = v x u."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _frames_for(points: np.ndarray, normals: np.ndarray,
                frames: np.ndarray | None) -> np.ndarray:
    R = tangent_basis(normals) if frames is None else np.asarray(frames, dtype=np.float64)
    if R.shape != (points.shape[0], 3, 3):
        raise InvalidInput(f"need one normal/frame per point: {points.shape[0]} points, "
                           f"frames of shape {R.shape}", points=points.shape[0], frames=R.shape)
    return R


def wrench_basis(points: np.ndarray, normals: np.ndarray, com: np.ndarray | None = None,
                 frames: np.ndarray | None = None) -> np.ndarray:
    """G(p) [N, 6, 3]: local contact force [N] -> wrench [N; N m] about `com` [m]."""
    p = _as_points(points, "points")
    R = _frames_for(p, normals, frames)
    c = np.zeros(3) if com is None else np.asarray(com, dtype=np.float64).reshape(3)
    r = p - c
    return np.concatenate([R, skew(r) @ R], axis=1)


def friction_cone_edges(mu: float, num_edges: int = 8) -> np.ndarray:
    """Edges [k_f, 3] of the inscribed polyhedral cone, local frame, unit normal part."""
    if not (np.isfinite(mu) and mu >= 0.0):
        raise InvalidInput(f"friction coefficient must be finite and >= 0, got {mu}", mu=mu)
    if int(num_edges) != num_edges or num_edges < 3:
        raise InvalidInput(f"a friction cone needs an integer >= 3 edges, got {num_edges}",
                           k_f=num_edges)
    theta = 2.0 * np.pi * np.arange(num_edges) / num_edges
    return np.stack([mu * np.cos(theta), mu * np.sin(theta), np.ones(num_edges)], axis=1)


def inscribed_polygon_halfspaces(num_sides: int) -> tuple[np.ndarray, float]:
    """The regular polygon with vertices on the unit circle at angles 2πj/m, as halfspaces.

    Returns (normals [m, 2], offset): x is inside iff normals @ x <= offset * radius for
    the polygon inscribed in the circle of that radius; offset = cos(π/m).
    """
    if int(num_sides) != num_sides or num_sides < 3:
        raise InvalidInput(f"a polygon needs an integer >= 3 sides, got {num_sides}", m=num_sides)
    phi = (2.0 * np.arange(num_sides) + 1.0) * np.pi / num_sides
    return np.stack([np.cos(phi), np.sin(phi)], axis=1), float(np.cos(np.pi / num_sides))


def friction_cone_facets(mu: float, num_edges: int = 8) -> np.ndarray:
    """Facet normals A [k_f, 3] of the polyhedral cone of `friction_cone_edges`.

    A local force f [N] lies in the polyhedral cone iff A @ f <= 0 (componentwise).
    """
    friction_cone_edges(mu, num_edges)  # validates mu and k_f
    normals, offset = inscribed_polygon_halfspaces(num_edges)
    return np.concatenate([normals, np.full((num_edges, 1), -mu * offset)], axis=1)


def edge_wrenches(points: np.ndarray, normals: np.ndarray, mu: float, num_edges: int = 8,
                  com: np.ndarray | None = None) -> np.ndarray:
    """Wrenches [N, k_f, 6] of the unit cone edges at each point: G(p_i) f̂_j."""
    G = wrench_basis(points, normals, com)
    return np.einsum("nwk,ek->new", G, friction_cone_edges(mu, num_edges))


def wrench_tangent_jacobian(points: np.ndarray, normals: np.ndarray, forces_local: np.ndarray,
                            com: np.ndarray | None = None,
                            frames: np.ndarray | None = None,
                            shape_operators: np.ndarray | None = None) -> np.ndarray:
    """d(G(p) f)/d(δ1, δ2) [N, 6, 2] for p moving by δ1 t1 + δ2 t2, local force f held.

    Without `shape_operators` the frame is held (a flat surface): only the torque rows
    change, d/dδk [(p - c) x R f] = t_k x (R f).
    With shape_operators S [N, 2, 2] (dn/dδ = [t1 t2] S, e.g. S = -I/ρ for the inward
    normal of a sphere of radius ρ) the frame turns with the normal, by the rotation
    vector ω_k = n x dn/dδk (no twist about n), so the world force R f turns too:
    d(R f)/dδk = ω_k x (R f) and the torque gains (p - c) x (ω_k x R f).
    Units: [N/m] for the force rows, [N m / m] = [N] for the torque rows.
    """
    p = _as_points(points, "points")
    R = _frames_for(p, normals, frames)
    f_world = np.einsum("nij,nj->ni", R, np.asarray(forces_local, dtype=np.float64))
    out = np.zeros((R.shape[0], 6, 2))
    for k in range(2):
        out[:, 3:, k] = np.cross(R[:, :, k], f_world)
    if shape_operators is not None:
        S = np.asarray(shape_operators, dtype=np.float64)
        if S.shape != (R.shape[0], 2, 2):
            raise InvalidInput(f"shape_operators must be [{R.shape[0]}, 2, 2], got {S.shape}", shape=S.shape)
        c = np.zeros(3) if com is None else np.asarray(com, dtype=np.float64).reshape(3)
        dn = np.einsum("nim,nmk->nik", R[:, :, :2], S)  # [N, 3, 2]
        for k in range(2):
            omega = np.cross(R[:, :, 2], dn[:, :, k])
            df = np.cross(omega, f_world)
            out[:, :3, k] += df
            out[:, 3:, k] += np.cross(p - c, df)
    return out


def net_wrench(points: np.ndarray, forces_world: np.ndarray, com: np.ndarray | None = None) -> np.ndarray:
    """Sum over contacts of [f; (p - com) x f] [6] for world-frame forces [N, 3]."""
    p = _as_points(points, "points")
    f = _as_points(forces_world, "forces")
    c = np.zeros(3) if com is None else np.asarray(com, dtype=np.float64).reshape(3)
    return np.concatenate([f.sum(axis=0), np.cross(p - c, f).sum(axis=0)])


def wrench_residual_norms(achieved: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(||force error|| [N], ||torque error|| [N m]) of two wrenches [6]."""
    e = np.asarray(achieved, dtype=np.float64).reshape(6) - np.asarray(target, dtype=np.float64).reshape(6)
    return float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))


def cone_violation(forces_world: np.ndarray, normals: np.ndarray, mu: float) -> np.ndarray:
    """Per contact [N]: max(0, ||f_t|| - mu f_n, -f_n), in [N]; 0 means inside the true cone."""
    f = _as_points(forces_world, "forces")
    n = _as_points(normals, "normals")
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    fn = np.einsum("ij,ij->i", f, n)
    ft = np.linalg.norm(f - fn[:, None] * n, axis=1)
    return np.maximum(0.0, np.maximum(ft - mu * fn, -fn))


def cone_margin_deg(forces_world: np.ndarray, normals: np.ndarray, mu: float) -> np.ndarray:
    """Per contact [deg]: atan(mu) - the angle between its force and its inward normal, the
    angle by which the force lies inside (>= 0) or outside (< 0) the true friction cone.
    A zero force sits at the apex: margin 0."""
    f = _as_points(forces_world, "forces")
    n = _as_points(normals, "normals")
    norm_f, norm_n = np.linalg.norm(f, axis=1), np.linalg.norm(n, axis=1)
    cos = np.einsum("ij,ij->i", f, n) / np.maximum(norm_f * norm_n, 1e-300)
    margin = np.degrees(np.arctan(mu) - np.arccos(np.clip(cos, -1.0, 1.0)))
    return np.where(norm_f > 1e-12, margin, 0.0)
