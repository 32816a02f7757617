"""Feasible contact region sets (paper §3.1, eq. 1).

A region set is a multiset of K region ids (repeats allowed: two contacts may lie in one
region). It is feasible iff the target wrench w is in the convex cone spanned by the edge
wrenches {G(p_i) f̂_j} of its regions' sample points (eq. 1: sum a_ij G(p_i) f̂_j = w,
a_ij >= 0, with the inscribed k_f-edge friction cone of wrench.friction_cone_edges).
Repeating a region adds no generators, so a multiset's cone is the cone of its distinct
regions; each distinct region subset is decided once.

Scaling: wrenches are compared in the scaled space [f; τ / L] with L = the cloud radius
about com [m] (forces and torques in comparable units). Cone membership is invariant to
this invertible scaling; the residual tolerance and the margin are not.

Decision (exact, up to the relative tolerance `tol`):
- w != 0: NNLS min ||A a - ŵ||, a >= 0 (A = [6, M] generators, ŵ = w/|w| scaled);
  feasible iff the residual <= tol.
- w == 0, zero_wrench="force_closure" (default): the cone must be all of R^6, i.e. the
  set resists every wrench. Exact test: rank A = 6 and -A·1 ∈ cone(A) (then A(b + 1) = 0
  for some b >= 0, a strictly positive equilibrium, which with full rank spans R^6).
- w == 0, zero_wrench="equilibrium": the set can squeeze, i.e. some non-zero a >= 0 gives
  A a = 0 (0 ∈ conv(columns)); NNLS on [A; 1ᵀ] a = [0; 1].
Most subsets are decided without an NNLS by certificates from earlier solves (smallest
subsets first): a feasible subset's NNLS support makes every superset of it feasible
(cones grow with generators); an infeasible solve's residual ρ gives y = -ρ/|ρ| with
y·g >= 0 for all its generators (NNLS KKT) and y·ŵ < 0, which also proves every subset
whose regions all satisfy min_g y·g >= 0 infeasible (for "equilibrium": y·g > 0).

Margin (ranking only, the same cheap formula for every set): with the set's wrench
polytope P = conv({0} ∪ generators), i.e. the scaled wrenches producible with total
normal force <= 1 N, and its support function h(u) = max_g g·u (exact per set: the max of
per-region tables), over a fixed probe set U (±e_k, ŵ and `num_probes` seeded random unit
directions):
- w != 0: margin = min_{u ∈ U, u·ŵ > 0} max(h(u), 0) / (u·ŵ): the largest multiple of ŵ
  inside the outer approximation of P (Li-Sastry task capacity: target wrench per unit
  total normal force). An upper bound of the exact LP value, > 0 for every feasible set.
- w == 0: margin = min_{u ∈ U} h(u), the sampled Ferrari-Canny epsilon (an upper bound of
  the radius of the largest origin-centred ball in P).
Infeasible sets get margin 0 and rank after all feasible ones.

Bounds (limits.py, checked before any work): K <= MAX_CONTACTS, S <= MAX_REGIONS and
C(S+K-1, K) <= min(max_sets, MAX_REGION_SETS), counted exactly (math.comb); the
margins are computed in chunks of MARGIN_CHUNK sets, so memory stays O(sets x K).
An optional `deadline` (deadline.Deadline) is checked between NNLS solves and chunks.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np

from .deadline import Deadline, check_deadline
from .errors import InvalidInput
from .limits import (MARGIN_CHUNK, MAX_REGION_SETS, check_contacts, check_region_sets,
                     check_regions)
from .object_cloud import ObjectCloud
from .segmentation import Regions
from .wrench import edge_wrenches

ZERO_WRENCH_RULES = ("force_closure", "equilibrium")
STAGE = "region_sets"


@dataclass(frozen=True)
class RegionSetConfig:
    num_contacts: int = 3  # K
    mu: float = 0.5
    num_edges: int = 8  # k_f
    points_per_region: int = 8  # farthest-point subsample per region
    top_n: int | None = None  # None: all sets
    zero_wrench: str = "force_closure"  # rule for w == 0 (module doc)
    tol: float = 1e-6  # relative NNLS residual tolerance
    num_probes: int = 128  # random probe directions of the margin
    seed: int = 0
    torque_length: float | None = None  # L [m]; None: cloud radius about com
    max_sets: int = MAX_REGION_SETS  # more is refused (never above MAX_REGION_SETS)


@dataclass(frozen=True)
class RegionSet:
    """K region ids (sorted, repeats allowed), the eq. (1) decision and the ranking margin."""

    regions: tuple[int, ...]
    feasible: bool
    margin: float


@dataclass(frozen=True)
class RegionSetDecisions:
    """All C(S+K-1, K) sets: sets [M, K], feasible [M], margin [M], order [M] (best first)."""

    sets: np.ndarray
    feasible: np.ndarray
    margin: np.ndarray
    order: np.ndarray
    num_subsets: int  # distinct region subsets decided
    nnls_calls: int  # of which needed an NNLS (the rest: certificates)
    samples: tuple[np.ndarray, ...]  # per region: cloud point indices used as generators

    def top(self, n: int | None = None) -> list[RegionSet]:
        idx = self.order if n is None else self.order[:n]
        return [RegionSet(tuple(int(r) for r in self.sets[i]), bool(self.feasible[i]),
                          float(self.margin[i])) for i in idx]


def farthest_point_samples(points: np.ndarray, labels: np.ndarray, num_regions: int,
                           m: int) -> tuple[np.ndarray, ...]:
    """Per region, up to m cloud point indices spread over it (farthest-point sampling,
    all regions at once; deterministic: each starts at the point nearest its centroid).
    A region with <= m points keeps all of them."""
    order = np.argsort(labels, kind="stable")
    sizes = np.bincount(labels, minlength=num_regions)
    if np.any(sizes == 0):
        raise InvalidInput("a region is empty", empty=np.flatnonzero(sizes == 0).tolist())
    width = int(sizes.max())
    slot = np.arange(labels.size) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    idx = np.full((num_regions, width), -1, dtype=np.int64)
    idx[labels[order], slot] = order
    valid = idx >= 0
    pts = np.where(valid[..., None], points[np.maximum(idx, 0)], 0.0)  # [S, W, 3]
    centroid = pts.sum(axis=1) / sizes[:, None]
    rows = np.arange(num_regions)
    dist = np.where(valid, np.linalg.norm(pts - centroid[:, None], axis=2), np.inf)
    chosen = [np.argmin(dist, axis=1)]
    dist = np.where(valid, np.linalg.norm(pts - pts[rows, chosen[0]][:, None], axis=2), -1.0)
    for _ in range(min(m, width) - 1):
        nxt = np.argmax(dist, axis=1)
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(pts - pts[rows, nxt][:, None], axis=2))
    picks = np.stack(chosen, axis=1)  # [S, m'] slots; repeats only where a region is small
    return tuple(np.unique(idx[r, picks[r]]) if sizes[r] > m else idx[r, :sizes[r]]
                 for r in range(num_regions))


def scaled_edge_blocks(cloud: ObjectCloud, regions: Regions, config: RegionSetConfig,
                       com: np.ndarray, length: float) -> tuple[list[np.ndarray], tuple]:
    """Per region: its generators [m_R * k_f, 6] in the scaled space, and the sample ids."""
    samples = farthest_point_samples(cloud.points, regions.labels, regions.num_regions,
                                     config.points_per_region)
    ids = np.concatenate(samples)
    e = edge_wrenches(cloud.points[ids], cloud.normals[ids], config.mu, config.num_edges, com)
    e[:, :, 3:] /= length
    cuts = np.cumsum([len(s) for s in samples])[:-1]
    return [b.reshape(-1, 6) for b in np.split(e, cuts)], samples


def cone_contains(generators: np.ndarray, target: np.ndarray, tol: float = 1e-6
                  ) -> tuple[bool, np.ndarray, float]:
    """Is target [6] in cone(generators [M, 6])? NNLS residual <= tol |target|.
    Returns (decision, coefficients [M] >= 0, relative residual)."""
    from scipy.optimize import nnls

    t = np.asarray(target, float)
    scale = np.linalg.norm(t)
    if scale == 0:
        return True, np.zeros(generators.shape[0]), 0.0
    x, res = nnls(np.asarray(generators, float).T, t / scale)
    return bool(res <= tol), x * scale, float(res)


class _Solver:
    """Decides one distinct region subset and returns its certificate."""

    def __init__(self, blocks: list[np.ndarray], target: np.ndarray | None, rule: str,
                 tol: float) -> None:
        from scipy.optimize import nnls

        self._nnls = nnls
        self.blocks, self.target, self.rule, self.tol = blocks, target, rule, tol
        self.gscale = max(float(np.max(np.abs(b))) for b in blocks)

    def solve(self, regs: list[int]) -> tuple[bool, np.ndarray | None, int | None]:
        """(feasible, y certificate or None, support bitmask or None)."""
        A = np.vstack([self.blocks[r] for r in regs]).T
        sizes = [self.blocks[r].shape[0] for r in regs]
        if self.rule == "equilibrium":
            M = np.vstack([A, np.ones((1, A.shape[1]))])
            b = np.zeros(7)
            b[6] = 1.0
            x, res = self._nnls(M, b)
            if res <= self.tol:
                return True, None, self._support(x, regs, sizes)
            rho = b - M @ x
            return False, -rho[:6] / np.linalg.norm(rho[:6]), None
        if self.target is None:  # force closure
            s = A.sum(axis=1)
            ns = np.linalg.norm(s)
            if ns <= self.tol * A.shape[1] * self.gscale:
                return True, None, None  # A·1 = 0 already: strictly positive equilibrium
            t = -s / ns
        else:
            t = self.target
        x, res = self._nnls(A, t)
        if res <= self.tol:
            support = None if self.target is None else self._support(x, regs, sizes)
            return True, None, support
        return False, -(t - A @ x) / res, None

    @staticmethod
    def _support(x: np.ndarray, regs: list[int], sizes: list[int]) -> int:
        mask, start = 0, 0
        for r, n in zip(regs, sizes):
            if np.any(x[start:start + n] > 0):
                mask |= 1 << r
            start += n
        return mask


def _decide_subsets(masks: np.ndarray, blocks: list[np.ndarray], target: np.ndarray | None,
                    rule: str, tol: float, deadline: Deadline | None = None
                    ) -> tuple[np.ndarray, int]:
    """Feasibility of each distinct subset (int64 bitmasks), smallest first, certificates
    pruning the rest (module doc). Returns (feasible [n], number of NNLS solves)."""
    S = len(blocks)
    n = masks.size
    feasible = np.zeros(n, dtype=bool)
    undecided = np.ones(n, dtype=bool)
    solver = _Solver(blocks, target, rule, tol)
    all_gen = np.vstack(blocks)
    starts = np.cumsum([0] + [b.shape[0] for b in blocks[:-1]])
    bits = np.int64(1) << np.arange(S, dtype=np.int64)
    if rule == "force_closure" and target is None:  # rank < 6 cannot span R^6
        grams = np.stack([b.T @ b for b in blocks])
        member_matrix = ((masks[:, None] & bits[None, :]) != 0).astype(float)
        ev = np.linalg.eigvalsh(np.einsum("ns,sij->nij", member_matrix, grams))
        undecided &= ev[:, 0] > 1e-10 * np.maximum(ev[:, -1], 1e-300)
    slack = 1e-12 * solver.gscale
    popcount = ((masks[:, None] & bits[None, :]) != 0).sum(axis=1)
    order = np.argsort(popcount, kind="stable")
    calls = 0
    for i in order:
        if not undecided[i]:
            continue
        check_deadline(deadline, STAGE)
        ok, y, support = solver.solve([r for r in range(S) if (int(masks[i]) >> r) & 1])
        calls += 1
        feasible[i], undecided[i] = ok, False
        if ok:
            cover = int(masks[i]) if support is None else support
            hit = undecided & ((masks & cover) == cover)
            feasible[hit] = True
        else:
            mins = np.minimum.reduceat(all_gen @ y, starts)
            good = mins > slack if rule == "equilibrium" else mins >= -slack
            ok_mask = int(np.sum(bits[good])) | int(masks[i])  # own regions: KKT holds
            hit = undecided & ((masks & ~np.int64(ok_mask)) == 0)
        undecided &= ~hit
    return feasible, calls


def _probe_directions(target: np.ndarray | None, num: int, seed: int) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(num, 6))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    parts = [np.eye(6), -np.eye(6), d] + ([target[None, :]] if target is not None else [])
    return np.vstack(parts)


def decide_region_sets(cloud: ObjectCloud, regions: Regions, wrench: np.ndarray,
                       config: RegionSetConfig = RegionSetConfig(),
                       com: np.ndarray | None = None,
                       deadline: Deadline | None = None) -> RegionSetDecisions:
    """Enumerate all multisets of K regions and decide each per eq. (1) (module doc).

    wrench [6] = [force N; torque N m] about com (default cloud.com), cloud frame.
    InvalidInput beyond the bounds (module doc); errors.Timeout once `deadline` passes.
    """
    K, S = config.num_contacts, regions.num_regions
    if not isinstance(K, (int, np.integer)) or K < 1:
        raise InvalidInput(f"number of contacts K must be an integer >= 1, got {K}", K=K)
    check_contacts(K)
    check_regions(S)
    num_sets = check_region_sets(S, K, min(int(config.max_sets), MAX_REGION_SETS))
    check_deadline(deadline, STAGE)
    if config.zero_wrench not in ZERO_WRENCH_RULES:
        raise InvalidInput(f"zero_wrench must be one of {ZERO_WRENCH_RULES}",
                           zero_wrench=config.zero_wrench)
    if config.points_per_region < 1:
        raise InvalidInput("points_per_region must be >= 1", m=config.points_per_region)
    if regions.labels.shape != (cloud.num_points,):
        raise InvalidInput("regions do not belong to this cloud", labels=regions.labels.shape,
                           n=cloud.num_points)
    w = np.asarray(wrench, dtype=np.float64).reshape(-1)
    if w.shape != (6,) or not np.all(np.isfinite(w)):
        raise InvalidInput(f"target wrench must be a finite [6] vector, got {w.tolist()}")
    c = cloud.com if com is None else np.asarray(com, dtype=np.float64).reshape(3)
    length = config.torque_length or float(np.max(np.linalg.norm(cloud.points - c, axis=1)))
    if not length > 0:
        length = 1.0
    blocks, samples = scaled_edge_blocks(cloud, regions, config, c, length)
    ws = np.concatenate([w[:3], w[3:] / length])
    norm = np.linalg.norm(ws)
    target = ws / norm if norm > 1e-12 else None

    sets = np.fromiter(itertools.chain.from_iterable(
        itertools.combinations_with_replacement(range(S), K)), dtype=np.int64,
        count=num_sets * K).reshape(num_sets, K)
    set_masks = np.bitwise_or.reduce(np.int64(1) << sets, axis=1)
    masks, inverse = np.unique(set_masks, return_inverse=True)
    rule = "target" if target is not None else config.zero_wrench
    sub_feasible, calls = _decide_subsets(masks, blocks, target, rule, config.tol, deadline)
    feasible = sub_feasible[inverse.reshape(-1)]

    probes = _probe_directions(target, config.num_probes, config.seed)
    starts = np.cumsum([0] + [b.shape[0] for b in blocks[:-1]])
    h_region = np.maximum.reduceat(np.vstack(blocks) @ probes.T, starts, axis=0)  # [S, U]
    if target is not None:
        along = probes @ target
        use = along > 1e-9
        h_region, along = h_region[:, use], along[use]
    margin = np.empty(num_sets)
    for lo in range(0, num_sets, MARGIN_CHUNK):
        check_deadline(deadline, STAGE)
        h = h_region[sets[lo:lo + MARGIN_CHUNK]].max(axis=1)  # [chunk, U]: support function
        if target is not None:
            margin[lo:lo + MARGIN_CHUNK] = np.min(np.maximum(h, 0.0) / along, axis=1)
        else:
            margin[lo:lo + MARGIN_CHUNK] = h.min(axis=1)
    margin = np.where(feasible, margin, 0.0)
    order = np.lexsort((np.arange(len(sets)), -margin, ~feasible))
    return RegionSetDecisions(sets=sets, feasible=feasible, margin=margin, order=order,
                              num_subsets=int(masks.size), nnls_calls=calls, samples=samples)


def enumerate_region_sets(cloud: ObjectCloud, regions: Regions, wrench: np.ndarray,
                          K: int | None = None, mu: float | None = None,
                          num_edges: int | None = None, com: np.ndarray | None = None,
                          top_n: int | None = None, config: RegionSetConfig | None = None
                          ) -> list[RegionSet]:
    """The top_n region sets, feasible ones first by decreasing margin (module doc).
    Explicit arguments override the matching config fields."""
    cfg = config or RegionSetConfig()
    overrides = {k: v for k, v in (("num_contacts", K), ("mu", mu), ("num_edges", num_edges),
                                   ("top_n", top_n)) if v is not None}
    cfg = replace(cfg, **overrides)
    return decide_region_sets(cloud, regions, wrench, cfg, com=com).top(cfg.top_n)
