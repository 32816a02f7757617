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
   "max_iterations": the same step QP with continuous tangent moves, each contact at
   most polish_radius from its cloud point and inside the convex hull of those of the
   point's nearest cloud neighbours whose normals its shape operator predicts (within
   polish_normal_tolerance), projected on its tangent plane: it never slides past an
   edge, the boundary of a partial cloud, or a crease or facet edge between samples. The
   normal (and force frame) turns with the move by that shape operator; accept on
   decrease. The returned positions are then off the sampled points by less than
   polish_radius, with the modelled normal there (contact_indices stay the points they
   slide from).
7. Normal uncertainty (converged contacts): a cloud's normals are estimates, and where a
   point's normal disagrees with those of most of its neighbours by more than the
   cloud's typical disagreement (RegionSurfaces.normal_uncertainty: at a crease that an
   estimate blurred, or a flipped normal), its true normal may be that much further from
   the given one (about half the blur's error at a box edge, and 0 on a noisy sphere,
   docs/benchmarks.md). Each contact's planning cone is narrowed by its point's uncertainty u:
   atan(mu_i) = atan(mu_opt) - u. Where u reaches atan(mu_opt), no direction, not even
   the normal, is surely inside the true cone: stop "normal_uncertain". If a force leaves
   its narrowed cone, the forces are solved again at the final contacts in those cones;
   if no forces there reach the wrench, the refinement runs once more from those
   contacts with every force planned in its narrowed cone (the contacts may move to where
   such forces reach it), then stops "normal_uncertain" if that too fails. Exact
   normals (a mesh's, shared by neighbours on one face, or a smooth surface's, that its
   shape operators predict) have no uncertainty. A polished contact's uncertainty also
   counts the angle its modelled normal turned from its point's (on a facet the point's
   normal stays the true one).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from unicontact_perception.deadline import Deadline, check_deadline
from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.wrench import (inscribed_polygon_halfspaces, skew, tangent_basis,
                                          wrench_basis, wrench_tangent_jacobian)

from .force_qp import (_INF, ContactForceSolver, ForceSolution, WrenchResidual, _DenseQP,
                       solve_contact_forces)
from .config import RefineConfig, characteristic_length

__all__ = ["RefineConfig", "RefineResult", "RegionSurfaces", "WrenchResidual", "ForceSolution",
           "refine", "solve_contact_forces"]

STOP_REASONS = ("converged", "infeasible", "max_iterations", "step_too_small",
                "normal_uncertain")
# A model decrease below this fraction of ½||W r||² is within the step QP's precision
# (eps_abs 1e-7): the contacts are then a first-order stationary point.
STATIONARY = 1e-6
NOISE_TOLERANCE_FACTOR = 2.0   # polish hull: neighbours within this x the normal noise agree
UNCERTAINTY_FACTOR = 1.5       # a normal is uncertain beyond this x the cloud's typical disagreement
UNCERTAINTY_NEIGHBOURS = 10
RESOLUTION_NEIGHBOURS = 6     # the sampling's resolution: a point's nearest few
EXACT_AGREEMENT = np.radians(0.05)  # [rad] neighbours' normals this close are one face's
EXACT_NOISE = np.radians(0.5)  # [rad] a smooth exact cloud's normal noise is below this
NARROWING_RESOLUTION = np.radians(0.1)  # [rad] forces this close to a narrowed cone stay
EDGE_CLEARANCE = 3e-4  # [m] a contact this close to a crease may touch the face beyond it
CREASE_SIDE = 0.25     # ... and the crease is nearer it than this part of the way to a neighbour


@dataclass(frozen=True)
class RefineResult:
    """Refined contacts. Object frame; forces are applied by the robot to the object."""

    contact_indices: np.ndarray   # [K] indices into the cloud
    positions: np.ndarray         # [K, 3] [m]
    normals: np.ndarray           # [K, 3] inward unit normals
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

    Build it once per cloud and pass it to `refine` to reuse the trees across calls.
    normals_estimated: the normals are estimates from the points (ObjectCloud's flag), so
    `normal_uncertainty` never takes them for exact. exact_points: the points lie on the
    surface (no depth noise), so an estimate from them is off by what the sampling cannot
    resolve, which `normal_uncertainty` then bounds.
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray, labels: np.ndarray, *,
                 normals_estimated: bool = False, exact_points: bool = False) -> None:
        self.points = np.asarray(points, dtype=np.float64)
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
        self.normals_estimated = bool(normals_estimated)
        self.exact_points = bool(exact_points)
        self._regions: dict[int, tuple[cKDTree, np.ndarray]] = {}
        self._shapes: dict[tuple, np.ndarray] = {}
        self._hulls: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._tree: cKDTree | None = None   # the whole cloud (tangent_hull)
        self._normal_noise: float | None = None
        self._normal_uncertainty: np.ndarray | None = None

    @classmethod
    def of_cloud(cls, cloud: ObjectCloud, labels: np.ndarray, *,
                 exact_points: bool = False) -> "RegionSurfaces":
        """The surfaces of an ObjectCloud, its normals' provenance carried along."""
        return cls(cloud.points, cloud.normals, labels,
                   normals_estimated=cloud.normals_estimated, exact_points=exact_points)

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

    def normal_noise(self, samples: int = 256) -> float:
        """The cloud's normal noise [rad]: the median, over up to `samples` evenly spread
        points, of the median angle between their region neighbours' normals and those
        their shape operator predicts (model_normals). ~0 on exact normals of smooth or
        faceted surfaces (away from the facet edges), the estimate's scatter on a sensor's
        cloud. Cached."""
        if self._normal_noise is None:
            picks = np.unique(np.linspace(0, len(self.points) - 1, min(samples, len(self.points)))
                              .astype(np.int64))
            medians = []
            for index in picks:
                label = int(self.labels[index])
                tree, members = self._region(label)
                if members.size < 4:
                    continue
                frame = tangent_basis(self.normals[index][None])[0]
                S = self.shape_operator(label, int(index), frame)
                _, near = tree.query(self.points[index], k=min(10, members.size))
                near = members[np.atleast_1d(near)]
                U = (self.points[near] - self.points[index]) @ frame[:, :2]
                cos = np.einsum("ij,ij->i", model_normals(frame, S, U), self.normals[near])
                medians.append(np.median(np.arccos(np.clip(cos, -1.0, 1.0))))
            self._normal_noise = float(np.median(medians)) if medians else 0.0
        return self._normal_noise

    def normal_uncertainty(self) -> np.ndarray:
        """[N] [rad] per point: how much its normal disagrees with its neighbours beyond
        what is usual on this cloud. d_i = the upper quartile of the angles between point
        i's normal and those of its UNCERTAINTY_NEIGHBOURS nearest cloud points (any
        region); u_i = max(0, d_i - UNCERTAINTY_FACTOR x median_j d_j). ~0 where the
        normals vary as smoothly (or scatter as evenly) as on the rest of the cloud;
        large where many neighbours face another way: an estimate blurred across a
        crease, a flipped normal. All 0 when the normals are exact, as no estimate from
        noisy points is: a faceted mesh's (most points share their normal with at least
        two neighbours to EXACT_AGREEMENT; a point beside a sharp edge then has its own
        face's normal) or a smooth surface's (normal_noise below EXACT_NOISE), unless
        `normals_estimated` says they are estimates. Exact normals still leave the
        contacts beside a crease in doubt: u_i is at least the angle to a neighbour's
        normal whose plane meets point i's own within EDGE_CLEARANCE of it
        (`_crease_proximity`; at the crease the surface normal is either face's).
        Normals estimated from `exact_points` are smooth where the surface may not be: a
        low-poly mesh's facet edges can lie between samples, unseen, and the true normal
        is then the facet's. u_i is at least the median angle between point i's normal and
        those of its RESOLUTION_NEIGHBOURS nearest points (how far the surface turns from
        one sample to the next) and the crease term above. Cached."""
        if self._normal_uncertainty is not None:
            return self._normal_uncertainty
        self._normal_uncertainty = np.zeros(len(self.points))
        k = min(UNCERTAINTY_NEIGHBOURS + 1, len(self.points))
        if k >= 2:
            if self._tree is None:
                self._tree = cKDTree(self.points)
            _, near = self._tree.query(self.points, k=k)
            cos = np.einsum("nkj,nj->nk", self.normals[near[:, 1:]], self.normals)
            angles = np.arccos(np.clip(cos, -1.0, 1.0))
            shared = np.sum(angles < EXACT_AGREEMENT, axis=1) >= 2
            exact = np.mean(shared) >= 0.5 or self.normal_noise() < EXACT_NOISE
            if self.normals_estimated or not exact:
                d = np.percentile(angles, 75, axis=1)
                self._normal_uncertainty = np.maximum(0.0, d - UNCERTAINTY_FACTOR * np.median(d))
            resolution = self.normals_estimated and self.exact_points
            if resolution:
                self._normal_uncertainty = np.maximum(
                    self._normal_uncertainty,
                    np.median(angles[:, :RESOLUTION_NEIGHBOURS], axis=1))
            if exact or resolution:
                self._normal_uncertainty = np.maximum(
                    self._normal_uncertainty,
                    _crease_proximity(self.points, self.normals, near[:, 1:], angles))
        return self._normal_uncertainty

    def tangent_hull(self, index: int, frame: np.ndarray, k: int = 16,
                     shape: np.ndarray | None = None, normal_tolerance: float | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Half-planes (A [m, 2], b [m], A u <= b) of the convex hull of point `index` and
        its k nearest cloud neighbours (any region: labels are not the surface's edges),
        in tangent coordinates u [m] of `frame` at that point: where the sampled surface
        is, around it. b = 0 on sides through the point itself (a point on the cloud's
        boundary or a sharp edge); no room at all when the neighbours span no area.

        With `normal_tolerance` [rad], only the neighbours whose normal the smooth model
        n(u) = normalize(n + [t1 t2] `shape` u) (shape: the [2, 2] shape operator, default
        0 = flat) predicts within that angle: the hull is then where the surface is known
        to be that smooth patch, and stops short of a crease or a facet edge between
        samples (a faceted mesh's normal jumps there; the model's would not)."""
        tol = None if normal_tolerance is None else round(float(normal_tolerance), 12)
        key = (int(index), tuple(np.round(frame[:, 0], 12)), tol)
        if key in self._hulls:
            return self._hulls[key]
        if self._tree is None:
            self._tree = cKDTree(self.points)
        hull = (np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]), np.zeros(4))
        if len(self.points) >= 3:
            _, near = self._tree.query(self.points[index], k=min(k + 1, len(self.points)))
            U = (self.points[near] - self.points[index]) @ frame[:, :2]
            if normal_tolerance is not None:
                predicted = model_normals(frame, np.zeros((2, 2)) if shape is None else shape, U)
                agree = np.einsum("ij,ij->i", predicted, self.normals[near]) \
                    >= np.cos(normal_tolerance)
                U = U[agree]
            try:
                facets = ConvexHull(np.vstack([np.zeros(2), U])).equations  # a.u + c <= 0
                hull = (facets[:, :2], np.maximum(-facets[:, 2], 0.0))
            except QhullError:   # collinear neighbours
                pass
        self._hulls[key] = hull
        return hull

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
              weights: np.ndarray, s: float) -> tuple[np.ndarray, float]:
        """Tangent steps δp [K, 2] [m] and the model's predicted decrease of ½||W r||²."""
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
           deadline: Deadline | None = None, cone_mu: np.ndarray | None = None) -> RefineResult:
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
    solver = ContactForceSolver(idx.size, config, cone_mu=cone_mu)
    stepper = _PositionStep(solver, config)
    start_points = surfaces.points[idx]

    def distance_from_start(positions: np.ndarray) -> float:
        """Mean distance [m] of the contacts from where they started."""
        return float(np.mean(np.linalg.norm(positions - start_points, axis=1)))

    def evaluate(indices: np.ndarray) -> tuple[ForceSolution, np.ndarray, np.ndarray]:
        frames = tangent_basis(surfaces.normals[indices])
        G = wrench_basis(surfaces.points[indices], surfaces.normals[indices], com, frames=frames)
        return solver.solve(G, frames, w, weights), G, frames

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
        dp, predicted = stepper.solve(G, J, sol.forces_local, sol.wrench_achieved - w, weights, s)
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
        shapes = np.stack([surfaces.shape_operator(int(r), int(i), R)
                           for r, i, R in zip(regions, idx, frames)])
        tolerance = max(polish_normal_tolerance(config),
                        NOISE_TOLERANCE_FACTOR * surfaces.normal_noise())
        hulls = [surfaces.tangent_hull(int(i), R, shape=S, normal_tolerance=tolerance)
                 for i, R, S in zip(idx, frames, shapes)]
        positions, normals, sol, polished = _polish(positions, frames, shapes, hulls, sol, w,
                                                    com, weights, solver, stepper, config)
        iterations += polished
        if sol.feasible:
            stop = "converged"
    if stop == "converged":
        # a polished contact's modelled normal has turned away from its point's: where the
        # surface is faceted the point's is the true one, so the turn adds to the doubt
        turned = np.arccos(np.clip(np.einsum("ij,ij->i", normals, surfaces.normals[idx]),
                                   -1.0, 1.0))
        uncertainty = surfaces.normal_uncertainty()[idx] + turned
        narrowed = _within_uncertain_cones(positions, normals, uncertainty, sol, w, com,
                                           weights, config)
        if narrowed is None:   # the result keeps the forces the given normals allow
            stop = "normal_uncertain"
            narrowed_mu = uncertain_cone_mu(uncertainty, config)
            if cone_mu is None and narrowed_mu is not None:
                # once more from these contacts, every force planned in its narrowed cone
                again = refine(surfaces.points, surfaces.normals, surfaces.labels, idx, w, com,
                               config, surfaces, deadline, cone_mu=narrowed_mu)
                return replace(again, residual_before=residual_before,
                               iterations=iterations + again.iterations,
                               optimization_distance=distance_from_start(again.positions),
                               time_ms=1e3 * (time.perf_counter() - start))
        else:
            sol = narrowed
    od = distance_from_start(positions)
    return RefineResult(
        contact_indices=idx.copy(), positions=positions,
        normals=normals, forces=sol.forces, forces_local=sol.forces_local,
        wrench_achieved=sol.wrench_achieved, residual_before=residual_before,
        residual_after=sol.residual, optimization_distance=od, iterations=iterations,
        time_ms=1e3 * (time.perf_counter() - start), stop_reason=stop,
        success=stop == "converged", wrench_margin=sol.wrench_margin)


def _crease_proximity(points: np.ndarray, normals: np.ndarray, neighbours: np.ndarray,
                      angles: np.ndarray) -> np.ndarray:
    """[N] [rad]: for each point i (points [N, 3] m, unit normals [N, 3], taken as exact
    face normals), the largest angle `angles` [N, k] to a neighbour j (`neighbours` [N, k])
    whose plane meets i's plane within EDGE_CLEARANCE of point i, and nearer i than
    CREASE_SIDE of the way to j (a smooth surface's tangent planes meet about halfway
    between two points). The distance from p_i to the two planes' intersection line is
    |(p_j - p_i) . n_j| / sin(angle)."""
    delta = points[neighbours] - points[:, None]
    offset = np.abs(np.einsum("nkj,nkj->nk", delta, normals[neighbours]))
    sine = np.sin(angles)
    reach = np.minimum(EDGE_CLEARANCE, CREASE_SIDE * np.linalg.norm(delta, axis=2))
    close = (sine > 1e-9) & (offset < reach * sine)
    return np.max(np.where(close, angles, 0.0), axis=1)


def polish_normal_tolerance(config: RefineConfig) -> float:
    """Largest angle [rad] between a polished contact's modelled normal and the cloud's
    normals around it: half the room the error-tolerance cone leaves inside the true one
    (atan(mu) - atan(mu_opt)), 1 deg without that mode. On a noisy cloud
    the polish allows NOISE_TOLERANCE_FACTOR x its normal noise instead when that is
    larger: a crease below the noise cannot be told from it."""
    if not config.error_tolerance:
        return float(np.radians(1.0))
    return 0.5 * float(np.arctan(config.mu) - np.arctan(config.mu_opt))


def uncertain_cone_mu(uncertainty: np.ndarray, config: RefineConfig) -> np.ndarray | None:
    """[K] planning-cone coefficients narrowed by each contact's normal uncertainty
    [rad] (module doc, step 7): tan(atan(mu_opt) - u); None when some u reaches
    atan(mu_opt) (that contact has no cone left)."""
    angle = np.arctan(config.mu_opt) - np.asarray(uncertainty, dtype=np.float64)
    return None if np.any(angle <= 0.0) else np.tan(angle)


def _within_uncertain_cones(positions, normals, uncertainty, sol: ForceSolution, w, com,
                            weights, config: RefineConfig) -> ForceSolution | None:
    """`sol` when every force lies in its contact's narrowed cone; else the forces solved
    again in those cones at the same contacts, or None when they cannot reach the wrench
    or a contact has no cone left."""
    cone_mu = uncertain_cone_mu(uncertainty, config)
    if cone_mu is None:
        return None
    frames = tangent_basis(normals)
    local = np.einsum("kji,kj->ki", frames, sol.forces)
    angle = np.arctan2(np.linalg.norm(local[:, :2], axis=1), local[:, 2])
    if np.all(angle <= np.arctan(cone_mu) + NARROWING_RESOLUTION):
        return sol
    solver = ContactForceSolver(len(positions), config, cone_mu=cone_mu)
    narrowed = solver.solve(wrench_basis(positions, normals, com, frames=frames), frames, w,
                            weights)
    return narrowed if narrowed.feasible else None


def _polish(base: np.ndarray, frames: np.ndarray, shapes: np.ndarray, hulls: list,
            sol: ForceSolution, w: np.ndarray, com: np.ndarray, weights: np.ndarray,
            solver: ContactForceSolver, stepper: _PositionStep, config: RefineConfig):
    """Continuous tangent-plane moves of at most polish_radius from `base` [K, 3] [m],
    each inside its point's hull (hulls: (A, b) per contact, RegionSurfaces.tangent_hull
    of the neighbours that fit the point's smooth patch), so no contact slides past the
    edge of the sampled surface or across a crease. The normal turns with the move by
    the point's shape operator (`shapes` [K, 2, 2]; model_normals), and so do the force
    frames. Returns positions, normals, their force solution, steps taken."""
    radius = config.polish_radius
    offset = np.zeros((len(base), 2))
    positions, normals, moved, s, steps = base, frames[:, :, 2].copy(), frames, radius, 0
    for _ in range(config.polish_iterations):
        if sol.feasible or s < 1e-3 * radius:
            break
        steps += 1
        G = wrench_basis(positions, normals, com, frames=moved)
        J = wrench_tangent_jacobian(positions, normals, sol.forces_local, com, frames=moved,
                                    shape_operators=shapes)
        dp, predicted = stepper.solve(G, J, sol.forces_local, sol.wrench_achieved - w, weights, s)
        if predicted <= STATIONARY * 0.5 * sol.residual.weighted ** 2:
            break
        trial_offset = offset + dp
        norms = np.linalg.norm(trial_offset, axis=1, keepdims=True)
        trial_offset *= np.minimum(1.0, radius / np.maximum(norms, 1e-15))
        trial_offset = np.array([_inside_hull(o, A, b) for o, (A, b) in zip(trial_offset, hulls)])
        trial_positions = base + np.einsum("kij,kj->ki", frames[:, :, :2], trial_offset)
        trial_normals = np.vstack([model_normals(R, S, u)
                                   for R, S, u in zip(frames, shapes, trial_offset)])
        trial_frames = turned_frames(frames, trial_normals)
        trial = solver.solve(wrench_basis(trial_positions, trial_normals, com,
                                          frames=trial_frames), trial_frames, w, weights)
        if trial.residual.weighted < sol.residual.weighted:
            offset, positions, sol = trial_offset, trial_positions, trial
            normals, moved = trial_normals, trial_frames
        else:
            s *= 0.5
    return positions, normals, sol, steps


def model_normals(frame: np.ndarray, shape: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Unit normals [M, 3] at tangent offsets [M, 2] [m] from a point with `frame` [3, 3]
    (columns t1, t2, n) and shape operator `shape` [2, 2] [1/m]: n + [t1 t2] S u, normalized
    (first order in u)."""
    n = frame[:, 2] + np.atleast_2d(offsets) @ (frame[:, :2] @ shape).T
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def turned_frames(frames: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Frames [K, 3, 3] turned by the smallest rotation taking each frame's normal
    (column 2) onto `normals` [K, 3] (unit; no twist about the normal): Rodrigues,
    I + [v]x + [v]x^2 / (1 + c) with v = n0 x n, c = n0 . n."""
    V = skew(np.cross(frames[:, :, 2], normals))
    c = np.einsum("ki,ki->k", frames[:, :, 2], normals)
    return (np.eye(3) + V + V @ V / (1.0 + c)[:, None, None]) @ frames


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
