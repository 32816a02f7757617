"""Refinement of a proposed contact set (paper §3.3): forces, then positions and forces.

Contacts are indices into an object cloud (points [N, 3] [m], inward unit normals [N, 3],
object frame) with a region label per point, so every refined contact lies exactly on the
cloud and inside the region it was proposed in.

Loop (trust-region method on the residual of eq. (2), r(p) = min_f ||W(Σ G(p_i) f_i - w)||):
1. Solve eq. (2) at the current contacts (force_qp.ContactForceSolver). Converged when
   ||force error|| <= tol_force and ||torque error|| <= tol_torque.
2. Position-force step, eq. (3): the QP in (δf_i ∈ R³, δp_i ∈ R²)
       min ½ ||W (r0 + Σ G_i δf_i + J_i δp_i)||²,  r0 = Σ G_i f*_i - w,
       f*_i + δf_i in the cone, eta <= normal force <= f_max, P δp_i <= s cos(π/m),
   with J_i = d(G_i f*_i)/dδp_i (`wrench_tangent_jacobian`), the frame turning with the
   normal by the shape operator fitted to the region's neighbours (on curved clouds a
   1 mm move turns a 20 N force by as much as it changes its moment; the paper's frame-held
   ∇G ignores this), and P the inscribed m-gon of the disk ||δp_i|| <= s. If it predicts
   no decrease (relative < STATIONARY), the contacts are a first-order stationary point
   of r with r above tolerance: stop "infeasible" (no tangent move, no force change helps).
3. Move p_i by δp_i in its tangent plane and project back onto the cloud: nearest point
   of the same region (one cKDTree per region) and its normal. If no contact changed
   point, the step is below the cloud's resolution: try the moves lengthened to one point
   spacing, all together and then one contact at a time; if none helps, stop with
   "step_too_small" (a smaller trust region cannot round differently).
4. Re-solve eq. (2) at the projected contacts; accept only if r decreased. On
   acceptance s doubles (to s_max) when the step used the full trust region; on
   rejection s = ½ min(s, longest step); s < s_min stops with "step_too_small".
5. At convergence the forces are those of the minimum-force problem (force_qp).
6. Polish (config.polish_radius > 0) when 3-4 stop with "step_too_small" or
   "max_iterations": the same step QP with continuous moves u on the smooth piece of
   surface each contact's cloud point lies on (`RegionSurfaces.patch`): the point's
   nearest cloud neighbours whose normals a plane (S = 0) or, on a smooth, unfaceted
   neighbourhood, the fitted curvature S predicts within config.patch_angle; the contact
   stays within polish_radius of its point and inside the convex hull of those
   neighbours on its tangent plane, so it never slides past an edge (a neighbour across
   it has another normal) nor past the boundary of a partial cloud; its position and
   normal at u are the patch's (p0 + T u - ½ uᵀSu n0, n0 + T S u normalised: the plane's
   own normal on a facet), and a trial whose nearest cloud point is not on the patch is
   refused. Accept on decrease. The returned positions are then off the sampled points
   by less than polish_radius, each with the surface normal at its final position
   (contact_indices stay the points they slide from).
Forces everywhere are in the planning cone of mu x (1 - friction_margin) with normal force
>= eta (refine_config), so the returned forces are inside the true cone with a margin; on
a cloud whose normals were estimated, each contact's cone is narrowed by how far its
normal may be off (RegionSurfaces.normal_uncertainty, contact_cone_mu), and a result
whose contact has no cone left stops "uncertain_normal". A converged two-contact result
whose equilibrium tips about the contact chord under the load stops "unstable_chord"
(grasp_stability.py; config.chord_stability).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from unicontact_perception.deadline import Deadline, check_deadline
from unicontact_perception.errors import InvalidInput
from unicontact_perception.wrench import (inscribed_polygon_halfspaces, tangent_basis,
                                          wrench_basis, wrench_tangent_jacobian)

from unicontact_perception.object_cloud import plane_tolerance

from .force_qp import (_INF, ContactForceSolver, ForceSolution, WrenchResidual, _DenseQP,
                       solve_contact_forces)
from .grasp_stability import stable_about_chord
from .refine_config import RefineConfig, characteristic_length

__all__ = ["RefineConfig", "RefineResult", "RegionSurfaces", "SurfacePatch", "WrenchResidual",
           "ForceSolution", "refine", "solve_contact_forces"]

STOP_REASONS = ("converged", "infeasible", "max_iterations", "step_too_small",
                "uncertain_normal", "unstable_chord")
# A model decrease below this fraction of ½||W r||² is within the step QP's precision
# (eps_abs 1e-7): the contacts are then a first-order stationary point.
STATIONARY = 1e-6
# A neighbour whose normal is this close to the point's [rad] lies on the same flat facet:
# the neighbourhood is faceted (a mesh-sampled or polyhedral cloud), so its normals jump at
# edges and are never interpolated (SurfacePatch).
SAME_FACET = 1e-3
PATCH_ANGLE = float(np.radians(2.0))   # RefineConfig.patch_angle's default
# Neighbours farther than this from the point's normal [rad] are never on its piece.
PIECE_ANGLE = np.radians(30.0)
# A curvature fit must predict this share of the neighbours within PIECE_ANGLE.
CURVED_SHARE = 0.75
# ... and each height within the cloud's tolerance plus this share of the model's own.
CURVED_HEIGHT_SHARE = 0.25
# Normal uncertainty of a point whose patch does not certify its normal: the largest angle
# to its UNCERTAIN_NEIGHBOURS nearest neighbours' normals, or STAT_FACTOR x the plane fit's
# standard error sqrt(λ_min / (λ_1 + λ_2) / k) over its UNCERTAIN_FIT nearest points.
UNCERTAIN_NEIGHBOURS = 12
UNCERTAIN_FIT = 30
STAT_FACTOR = 4.5
# A contact whose normal leaves less than this of the true cone [rad] carries no force.
MIN_CONE_ANGLE = np.radians(2.0)
# A patch certifies its point's normal when this many neighbours besides it lie on it.
CERTIFYING_NEIGHBOURS = 3


def contact_cone_mu(config: RefineConfig, uncertainty: float) -> float:
    """Friction coefficient of the cone a contact is planned with: mu_plan, or narrower
    where its normal is uncertain by `uncertainty` [rad]: tan(atan(mu) - uncertainty), so a
    force in it lies in the true cone about any normal within that angle. NaN (no force
    may act there) when less than MIN_CONE_ANGLE is left."""
    angle = np.arctan(config.mu) - uncertainty
    if angle < MIN_CONE_ANGLE:
        return float("nan")
    return float(min(config.mu_plan, np.tan(angle)))


@dataclass(frozen=True)
class SurfacePatch:
    """The smooth piece of sampled surface around one cloud point, in tangent coordinates
    u [m] of the point's frame: where a contact may slide and its position and normal
    there. A plane (shape = 0) on a facet; on a smooth neighbourhood the second-order
    surface with shape operator S (dn ≈ T S u)."""

    origin: np.ndarray     # [3] the cloud point [m]
    normal: np.ndarray     # [3] its inward unit normal
    tangent: np.ndarray    # [3, 2] t1 t2 of its frame
    shape: np.ndarray      # [2, 2] S [1/m]
    A: np.ndarray          # [m, 2] hull half-planes A u <= b
    b: np.ndarray          # [m] [m]
    members: frozenset     # cloud indices on the piece (the point and its agreeing neighbours)

    def at(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position [3] [m], inward unit normal [3]) at tangent coordinates u [2] [m]."""
        u = np.asarray(u, dtype=np.float64)
        n = self.normal + self.tangent @ (self.shape @ u)
        height = -0.5 * float(u @ self.shape @ u)   # inward is +n (S = -I/ρ on a sphere)
        return self.origin + self.tangent @ u + height * self.normal, n / np.linalg.norm(n)


@dataclass(frozen=True)
class RefineResult:
    """Refined contacts. Object frame; forces are applied by the robot to the object."""

    contact_indices: np.ndarray   # [K] indices into the cloud
    positions: np.ndarray         # [K, 3] [m]
    normals: np.ndarray           # [K, 3] inward unit normals (the surface's at `positions`)
    cone_mu: np.ndarray           # [K] friction coefficient each force was planned with
                                  # (NaN: the normal there is too uncertain for any force)
    forces: np.ndarray            # [K, 3] [N]
    forces_local: np.ndarray      # [K, 3] (f_t1, f_t2, f_n) [N] in tangent_basis frames
    wrench_achieved: np.ndarray   # [6] Σ [f; (p - com) x f] [N; N m]
    residual_before: WrenchResidual  # eq. (2) at the proposed contacts
    residual_after: WrenchResidual
    optimization_distance: float  # OD: mean ||p_final - p_proposed|| [m]
    iterations: int               # position-force steps tried
    time_ms: float
    stop_reason: str              # one of STOP_REASONS
    success: bool                 # converged, forces inside the true cone
    wrench_margin: float          # certified perturbation radius [N], force_qp.wrench_margin

    @property
    def status(self) -> str:
        """JSON status of interfaces.md §2 for this stage's outcome."""
        if self.success:
            return "SUCCESS"
        return "INFEASIBLE_WRENCH" if self.stop_reason == "infeasible" else "OPTIMIZATION_FAILED"


class RegionSurfaces:
    """The cloud split by region label, with one cKDTree per region (built on first use).
    normals_estimated: the normals were estimated from the points (ObjectCloud's flag), so
    each is trusted only as far as the cloud supports it (normal_uncertainty).

    Build it once per cloud and pass it to `refine` to reuse the trees across calls.
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray, labels: np.ndarray,
                 normals_estimated: bool = False) -> None:
        self.points = np.asarray(points, dtype=np.float64)
        self.normals_estimated = bool(normals_estimated)
        normals = np.asarray(normals, dtype=np.float64)
        self.labels = np.asarray(labels)
        n = self.points.shape[0] if self.points.ndim == 2 else 0
        if self.points.ndim != 2 or self.points.shape[1] != 3 or n == 0:
            raise InvalidInput(f"cloud points must have shape [N >= 1, 3], got {self.points.shape}",
                               shape=self.points.shape)
        if normals.shape != self.points.shape or self.labels.shape != (n,):
            raise InvalidInput(f"need one normal and one label per point: points {self.points.shape}, "
                               f"normals {normals.shape}, labels {self.labels.shape}",
                               points=self.points.shape, normals=normals.shape, labels=self.labels.shape)
        if not np.issubdtype(self.labels.dtype, np.integer):
            raise InvalidInput(f"labels must be integers, got {self.labels.dtype}", dtype=str(self.labels.dtype))
        if not (np.all(np.isfinite(self.points)) and np.all(np.isfinite(normals))):
            raise InvalidInput("cloud points and normals must be finite")
        length = np.linalg.norm(normals, axis=1)
        if np.any(length < 1e-9):
            raise InvalidInput("cloud normals must be non-zero", bad=int(np.sum(length < 1e-9)))
        self.normals = normals / length[:, None]
        self._regions: dict[int, tuple[cKDTree, np.ndarray]] = {}
        self._shapes: dict[tuple, np.ndarray] = {}
        self._patches: dict[tuple, SurfacePatch] = {}
        self._uncertainty: dict[int, float] = {}
        self._tolerance: float | None = None
        self._tree: cKDTree | None = None   # the whole cloud (patch)

    def _region(self, label: int) -> tuple[cKDTree, np.ndarray]:
        if label not in self._regions:
            members = np.flatnonzero(self.labels == label)
            self._regions[label] = (cKDTree(self.points[members]), members)
        return self._regions[label]

    def nearest(self, label: int, query: np.ndarray) -> int:
        """Index of the cloud point of region `label` nearest to `query` [3] [m]."""
        tree, members = self._region(label)
        return int(members[tree.query(query)[1]])

    def shape_operator(self, label: int, index: int, frame: np.ndarray, k: int = 10) -> np.ndarray:
        """S [2, 2] with dn ≈ [t1 t2] S δ near point `index`, fitted by least squares to
        its k nearest region neighbours (symmetrised; zero where too few neighbours)."""
        key = (int(index), tuple(np.round(frame[:, 0], 12)))
        if key in self._shapes:
            return self._shapes[key]
        tree, members = self._region(label)
        S = np.zeros((2, 2))
        if members.size >= 4:
            _, near = tree.query(self.points[index], k=min(k, members.size))
            near = members[near]
            T = frame[:, :2]
            U = (self.points[near] - self.points[index]) @ T
            D = (self.normals[near] - self.normals[index]) @ T
            if np.linalg.matrix_rank(U, tol=1e-9) == 2:
                St = np.linalg.lstsq(U, D, rcond=None)[0]
                S = 0.5 * (St + St.T)
        self._shapes[key] = S
        return S

    def patch(self, index: int, frame: np.ndarray, angle: float, k: int = 16) -> SurfacePatch:
        """The SurfacePatch of point `index` (its frame [3, 3]) from its k nearest cloud
        neighbours of any region (labels are not the surface's edges). Neighbours on the
        piece: those whose normals the plane (S = 0) predicts within `angle` [rad]; or,
        where no neighbour shares the point's facet (SAME_FACET) and a least-squares
        curvature S predicts CURVED_SHARE of those within PIECE_ANGLE within `angle`,
        those S predicts. Both also need each neighbour's height above the tangent plane
        within `tolerance` of the model's (plus CURVED_HEIGHT_SHARE of it for S). The hull
        of the point and those (b = 0 on sides through the point: at an edge or the
        cloud's boundary) bounds the slides; no room when they span no area."""
        key = (int(index), tuple(np.round(frame[:, 0], 12)), float(angle))
        if key in self._patches:
            return self._patches[key]
        if self._tree is None:
            self._tree = cKDTree(self.points)
        T, n0, p0 = frame[:, :2], self.normals[index], self.points[index]
        _, near = self._tree.query(p0, k=min(k + 1, len(self.points)))
        near = np.atleast_1d(near)
        near = near[near != index]
        U = (self.points[near] - p0) @ T
        heights = (self.points[near] - p0) @ n0
        cos = self.normals[near] @ n0
        tol = self.tolerance
        on_piece, S = (cos >= np.cos(angle)) & (np.abs(heights) <= tol), np.zeros((2, 2))
        candidates = cos >= np.cos(PIECE_ANGLE)
        if not np.any(cos >= np.cos(SAME_FACET)) and candidates.sum() >= 3:
            fitted = _fit_curvature(U, self.normals[near], n0, T, candidates, angle)
            if fitted is not None:
                S_fit, by_normal = fitted
                model = -0.5 * np.einsum("ij,jk,ik->i", U, S_fit, U)
                curved = by_normal & (np.abs(heights - model)
                                      <= tol + CURVED_HEIGHT_SHARE * np.abs(model))
                if curved.sum() >= CURVED_SHARE * candidates.sum() and curved.sum() > on_piece.sum():
                    S, on_piece = S_fit, curved
        A, b = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]), np.zeros(4)
        if on_piece.sum() >= 2:
            try:
                facets = ConvexHull(np.vstack([np.zeros(2), U[on_piece]])).equations  # a.u + c <= 0
                A, b = facets[:, :2], np.maximum(-facets[:, 2], 0.0)
            except QhullError:   # collinear neighbours
                pass
        patch = SurfacePatch(origin=p0.copy(), normal=n0.copy(), tangent=T.copy(), shape=S,
                             A=A, b=b, members=frozenset([int(index), *near[on_piece].tolist()]))
        self._patches[key] = patch
        return patch

    def tangent_hull(self, index: int, frame: np.ndarray, angle: float = PATCH_ANGLE
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Half-planes (A [m, 2], b [m], A u <= b) of the region point `index` may slide
        in, in tangent coordinates u [m] of `frame` (its `patch`)."""
        patch = self.patch(index, frame, angle)
        return patch.A, patch.b

    @property
    def tolerance(self) -> float:
        """Height tolerance [m] of the patch models: object_cloud.plane_tolerance (the
        cloud's depth noise, ~0 on a clean cloud)."""
        if self._tolerance is None:
            self._tolerance = plane_tolerance(self.points)
        return self._tolerance

    def normal_uncertainty(self, index: int, angle: float = PATCH_ANGLE) -> float:
        """How far [rad] the true surface normal at point `index` may be from its cloud
        normal: 0 for normals given with the cloud (the true ones at their points) and
        where its patch certifies an estimated one (CERTIFYING_NEIGHBOURS neighbours on the
        point's plane or fitted curved surface, normals and heights agreeing); else the
        largest angle to its UNCERTAIN_NEIGHBOURS nearest neighbours' normals (an edge, a
        faceted or blended estimate) or STAT_FACTOR x the standard error of a plane fit to
        its UNCERTAIN_FIT nearest points (depth noise), whichever is larger."""
        index = int(index)
        if not self.normals_estimated:
            return 0.0
        if index not in self._uncertainty:
            frame = tangent_basis(self.normals[index][None])[0]
            value = 0.0
            if len(self.patch(index, frame, angle).members) - 1 < CERTIFYING_NEIGHBOURS:
                _, near = self._tree.query(self.points[index],
                                           k=min(UNCERTAIN_FIT, len(self.points)))
                near = np.atleast_1d(near)
                cos = self.normals[near[1:UNCERTAIN_NEIGHBOURS + 1]] @ self.normals[index]
                spread = float(np.arccos(np.clip(cos, -1.0, 1.0)).max()) if cos.size else np.pi
                rel = self.points[near] - self.points[near].mean(axis=0)
                lam = np.linalg.eigvalsh(rel.T @ rel)
                stat = STAT_FACTOR * np.sqrt(max(lam[0], 0.0) / max(lam[1] + lam[2], 1e-30)
                                             / len(near))
                value = max(spread, float(stat))
            self._uncertainty[index] = value
        return self._uncertainty[index]

    def nearest_any(self, query: np.ndarray) -> int:
        """Index of the cloud point (any region) nearest to `query` [3] [m]."""
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return int(self._tree.query(query)[1])

    def spacing(self, label: int, index: int) -> float:
        """Distance [m] from point `index` to its nearest other point of its region."""
        tree, members = self._region(label)
        if members.size < 2:
            return 0.0
        dist, _ = tree.query(self.points[index], k=2)
        return float(dist[1])


class _PositionStep:
    """The eq. (3) QP for K contacts in x = [δf (3K, local) [N]; u (2K)], δp = s u [m].

    Scaling the tangent steps by the trust radius keeps the QP well conditioned for any s
    (its columns are s J, of the same order as G's) and makes the polygon constant.
    """

    def __init__(self, solver: ContactForceSolver, config: RefineConfig) -> None:
        K = solver.K
        self.K = K
        polygon, offset = inscribed_polygon_halfspaces(config.trust_sides)
        m = polygon.shape[0]
        nc = solver.C.shape[0]
        self.C = np.zeros((nc + m * K, 5 * K))
        self.C[:nc, :3 * K] = solver.C
        for i in range(K):
            self.C[nc + m * i:nc + m * (i + 1), 3 * K + 2 * i:3 * K + 2 * i + 2] = polygon
        self.cone_C, self.cone_l, self.cone_u = solver.C, solver.l, solver.u
        self.l = np.full(self.C.shape[0], -_INF)
        self.u = np.full(self.C.shape[0], offset)
        self.nc = nc
        # A step model needs far less precision than the final forces.
        self.qp = _DenseQP(5 * K, 0, self.C.shape[0], config, eps_abs=1e-7)

    def solve(self, G: np.ndarray, J: np.ndarray, f_local: np.ndarray, r0: np.ndarray,
              weights: np.ndarray, s: float, cone: np.ndarray | None = None
              ) -> tuple[np.ndarray, float]:
        """Tangent steps δp [K, 2] [m] and the model's predicted decrease of ½||W r||²;
        cone: the force solver's (C, l, u) for the contacts' coefficients (constraints())."""
        if cone is not None:
            self.cone_C, self.cone_l, self.cone_u = cone
            self.C[:self.nc, :3 * self.K] = self.cone_C
        M = weights[:, None] * np.concatenate(list(G) + [s * Jk for Jk in J], axis=1)
        rw = weights * r0
        H = M.T @ M
        H[np.diag_indices_from(H)] += 1e-8 * np.max(np.diag(H)) + 1e-14
        cf = self.cone_C @ f_local.ravel()
        self.l[:self.nc] = self.cone_l - cf
        self.u[:self.nc] = self.cone_u - cf
        x, _ = self.qp.solve(H, M.T @ rw, None, None, self.C, self.l, self.u)
        if not np.all(np.isfinite(x)):
            return np.zeros((self.K, 2)), 0.0
        # Used even when proxsuite stops at max_iter: the decrease is evaluated exactly
        # for the x it returns, and the step is only accepted after a true re-solve.
        predicted = 0.5 * (rw @ rw - np.sum((rw + M @ x) ** 2))
        return s * x[3 * self.K:].reshape(self.K, 2), float(predicted)


def _validate(points, normals, labels, contact_indices, wrench, com) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx = np.asarray(contact_indices)
    if idx.ndim != 1 or idx.size < 1 or not np.issubdtype(idx.dtype, np.integer):
        raise InvalidInput(f"contact_indices must be a non-empty 1-D integer array, got shape "
                           f"{idx.shape} dtype {idx.dtype}", shape=idx.shape)
    n = np.asarray(points).shape[0]
    if np.any(idx < 0) or np.any(idx >= n):
        raise InvalidInput(f"contact index out of range [0, {n})", indices=idx.tolist(), n=n)
    w = np.asarray(wrench, dtype=np.float64)
    c = np.asarray(com, dtype=np.float64)
    if w.shape != (6,) or c.shape != (3,) or not (np.all(np.isfinite(w)) and np.all(np.isfinite(c))):
        raise InvalidInput(f"wrench must be finite [6] and com finite [3], got {w.shape} and {c.shape}",
                           wrench=w.shape, com=c.shape)
    return idx.astype(np.int64), w, c


def refine(points: np.ndarray, normals: np.ndarray, labels: np.ndarray,
           contact_indices: np.ndarray, wrench: np.ndarray, com: np.ndarray,
           config: RefineConfig | None = None,
           surfaces: RegionSurfaces | None = None,
           deadline: Deadline | None = None) -> RefineResult:
    """Refine the contacts `contact_indices` [K] of the cloud towards target `wrench` [6]
    ([N; N m] about `com` [3] [m], object frame). `surfaces` (built from the same arrays)
    reuses the per-region KD-trees between calls. Never raises for an unreachable wrench:
    the result says why it stopped; only `success` results reach the tolerance.
    `deadline` (perception.deadline): errors.Timeout once passed, checked per iteration."""
    start = time.perf_counter()
    config = config or RefineConfig()
    surfaces = surfaces or RegionSurfaces(points, normals, labels)
    if surfaces.points.shape != np.shape(points):
        raise InvalidInput("surfaces were built from another cloud", surfaces=surfaces.points.shape,
                           points=np.shape(points))
    idx, w, com = _validate(surfaces.points, surfaces.normals, surfaces.labels, contact_indices, wrench, com)
    regions = surfaces.labels[idx]
    weights = config.weights(characteristic_length(surfaces.points, com, config))
    solver = ContactForceSolver(idx.size, config)
    stepper = _PositionStep(solver, config)

    def cone_mu(indices: np.ndarray) -> np.ndarray:
        return np.array([contact_cone_mu(config, surfaces.normal_uncertainty(int(i), config.patch_angle))
                         for i in indices])

    def evaluate(indices: np.ndarray) -> tuple[ForceSolution, np.ndarray, np.ndarray]:
        frames = tangent_basis(surfaces.normals[indices])
        G = wrench_basis(surfaces.points[indices], surfaces.normals[indices], com, frames=frames)
        return solver.solve(G, frames, w, weights, cone_mu(indices)), G, frames

    sol, G, frames = evaluate(idx)
    residual_before = sol.residual
    s, iterations, stop = config.s0, 0, None
    while stop is None:
        if sol.feasible:
            stop = "converged"
        elif iterations >= config.max_iterations:
            stop = "max_iterations"
        if stop:
            break
        check_deadline(deadline, "optimization")
        iterations += 1
        shapes = np.stack([surfaces.shape_operator(int(r), int(i), R) for r, i, R in zip(regions, idx, frames)])
        J = wrench_tangent_jacobian(surfaces.points[idx], surfaces.normals[idx], sol.forces_local,
                                    com, frames=frames, shape_operators=shapes)
        dp, predicted = stepper.solve(G, J, sol.forces_local, sol.wrench_achieved - w, weights, s,
                                      solver.constraints(cone_mu(idx)))
        if predicted <= STATIONARY * 0.5 * sol.residual.weighted ** 2:
            stop = "infeasible"
            break
        moves = np.einsum("kij,kj->ki", frames[:, :, :2], dp)
        candidates = [_project(surfaces, regions, surfaces.points[idx] + moves)]
        below_resolution = np.array_equal(candidates[0], idx)
        if below_resolution:
            candidates = _resolution_candidates(surfaces, regions, idx, moves)
        accepted = None
        for candidate in candidates:
            trial = evaluate(candidate)
            if trial[0].residual.weighted < sol.residual.weighted:
                accepted = candidate, trial
                break
        if accepted is not None:
            used_full = np.max(np.linalg.norm(dp, axis=1)) >= 0.9 * s
            idx, (sol, G, frames) = accepted
            if used_full:
                s = min(2.0 * s, config.s_max)
        elif below_resolution:
            stop = "step_too_small"  # a smaller trust region cannot round any differently
        else:
            s = 0.5 * min(s, float(np.max(np.linalg.norm(dp, axis=1))))
            if s < config.s_min:
                stop = "step_too_small"

    positions, normals = surfaces.points[idx].copy(), surfaces.normals[idx].copy()
    if stop in ("step_too_small", "max_iterations") and config.polish_radius > 0:
        patches = [surfaces.patch(int(i), R, config.patch_angle) for i, R in zip(idx, frames)]
        positions, normals, sol, polished = _polish(patches, surfaces, sol, w, com, weights,
                                                    solver, stepper, config, cone_mu(idx))
        iterations += polished
        if sol.feasible:
            stop = "converged"
    start_points = surfaces.points[np.asarray(contact_indices, dtype=np.int64)]
    od = float(np.mean(np.linalg.norm(positions - start_points, axis=1)))
    mus = cone_mu(idx)
    if stop == "converged" and np.any(np.isnan(mus)):
        stop = "uncertain_normal"   # a contact there could not be trusted with any force
    if stop == "converged" and config.chord_stability and \
            not stable_about_chord(positions, normals, sol.forces, w[:3], com, config.mu_plan,
                                   config.chord_pad_radius, config.chord_tip_angle):
        stop = "unstable_chord"     # two contacts cradling the load: it rolls out
    return RefineResult(
        contact_indices=idx.copy(), positions=positions, cone_mu=mus,
        normals=normals, forces=sol.forces, forces_local=sol.forces_local,
        wrench_achieved=sol.wrench_achieved, residual_before=residual_before,
        residual_after=sol.residual, optimization_distance=od, iterations=iterations,
        time_ms=1e3 * (time.perf_counter() - start), stop_reason=stop,
        success=stop == "converged", wrench_margin=sol.wrench_margin)


def _polish(patches: list[SurfacePatch], surfaces: RegionSurfaces, sol: ForceSolution,
            w: np.ndarray, com: np.ndarray, weights: np.ndarray, solver: ContactForceSolver,
            stepper: _PositionStep, config: RefineConfig, mu: np.ndarray):
    """Continuous moves u [K, 2] [m] of at most polish_radius on each contact's patch,
    inside its hull (module docstring, step 6). Returns positions [K, 3], normals [K, 3],
    their force solution and the steps taken."""
    radius = config.polish_radius

    def place(offsets):
        placed = [patch.at(o) for patch, o in zip(patches, offsets)]
        positions = np.array([p for p, _ in placed])
        normals = np.array([n for _, n in placed])
        return positions, normals, tangent_basis(normals)

    offset = np.zeros((len(patches), 2))
    positions, normals, frames = place(offset)
    cone = solver.constraints(mu)
    s, steps = radius, 0
    for _ in range(config.polish_iterations):
        if sol.feasible or s < 1e-3 * radius:
            break
        steps += 1
        # Each patch's tangent frame turned onto the current one (Q: patch -> current).
        Q = np.stack([R[:, :2].T @ patch.tangent for R, patch in zip(frames, patches)])
        shapes = np.einsum("kab,kbc,kdc->kad", Q, np.stack([p.shape for p in patches]), Q)
        G = wrench_basis(positions, normals, com, frames=frames)
        J = wrench_tangent_jacobian(positions, normals, sol.forces_local, com, frames=frames,
                                    shape_operators=shapes)
        dp, predicted = stepper.solve(G, J, sol.forces_local, sol.wrench_achieved - w, weights, s,
                                      cone)
        if predicted <= STATIONARY * 0.5 * sol.residual.weighted ** 2:
            break
        trial_offset = offset + np.einsum("kba,kb->ka", Q, dp)
        norms = np.linalg.norm(trial_offset, axis=1, keepdims=True)
        trial_offset *= np.minimum(1.0, radius / np.maximum(norms, 1e-15))
        trial_offset = np.array([_inside_hull(o, p.A, p.b) for o, p in zip(trial_offset, patches)])
        trial_positions, trial_normals, trial_frames = place(trial_offset)
        on_patch = all(surfaces.nearest_any(q) in p.members
                       for q, p in zip(trial_positions, patches))
        trial = solver.solve(wrench_basis(trial_positions, trial_normals, com, frames=trial_frames),
                             trial_frames, w, weights, mu) if on_patch else None
        if trial is not None and trial.residual.weighted < sol.residual.weighted:
            offset, sol = trial_offset, trial
            positions, normals, frames = trial_positions, trial_normals, trial_frames
        else:
            s *= 0.5
    return positions, normals, sol, steps


def _fit_curvature(U: np.ndarray, normals: np.ndarray, n0: np.ndarray, T: np.ndarray,
                   candidates: np.ndarray, angle: float):
    """(S [2, 2], on-piece mask) of the least-squares shape operator dn ≈ T S u fitted to
    the neighbours at tangent coordinates U [m, 2] with normals [m, 3], refitted on those
    it predicts within `angle` [rad] (three rounds); None if they span no area."""
    D = (normals - n0) @ T
    members = candidates.copy()
    S = np.zeros((2, 2))
    for _ in range(3):
        if members.sum() < 3 or np.linalg.matrix_rank(U[members], tol=1e-9) < 2:
            return None
        St = np.linalg.lstsq(U[members], D[members], rcond=None)[0]
        S = 0.5 * (St + St.T)
        predicted = n0 + (U @ S) @ T.T
        predicted /= np.linalg.norm(predicted, axis=1, keepdims=True)
        error = np.arccos(np.clip(np.einsum("ij,ij->i", predicted, normals), -1.0, 1.0))
        fitted = candidates & (error <= angle)
        if np.array_equal(fitted, members):
            break
        members = fitted
    return S, members


def _inside_hull(offset: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`offset` [2] shortened (towards 0, which is inside) onto the hull A u <= b."""
    reach = A @ offset
    out = reach > 1e-15
    scale = min(1.0, float(np.min(b[out] / reach[out]))) if out.any() else 1.0
    return offset * scale


def _project(surfaces: RegionSurfaces, regions: np.ndarray, targets: np.ndarray) -> np.ndarray:
    return np.array([surfaces.nearest(int(r), q) for r, q in zip(regions, targets)], dtype=np.int64)


def _resolution_candidates(surfaces: RegionSurfaces, regions: np.ndarray, idx: np.ndarray,
                           moves: np.ndarray) -> list[np.ndarray]:
    """Contact sets for a step that rounds to no change: the moves lengthened to at least one
    point spacing, all together, then one contact at a time (longest move first)."""
    out = moves.copy()
    for k, (r, i) in enumerate(zip(regions, idx)):
        length = np.linalg.norm(moves[k])
        if length > 1e-9:
            out[k] *= max(1.0, 1.01 * surfaces.spacing(int(r), int(i)) / length)
    here = surfaces.points[idx]
    sets = [_project(surfaces, regions, here + out)]
    for k in np.argsort(-np.linalg.norm(moves, axis=1)):
        if np.linalg.norm(moves[k]) > 1e-9:
            single = idx.copy()
            single[k] = surfaces.nearest(int(regions[k]), here[k] + out[k])
            sets.append(single)
    unique: list[np.ndarray] = []
    for c in sets:
        if not np.array_equal(c, idx) and not any(np.array_equal(c, u) for u in unique):
            unique.append(c)
    return unique
