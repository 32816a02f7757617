"""Contact force optimisation at fixed contacts (paper §3.3, eq. (2) + minimum force).

Variables: the local contact forces f = (f_1, ..., f_K), f_i = (f_t1, f_t2, f_n) [N] in
the frame R_i = [t1 t2 n] of `wrench.tangent_basis`. Constraints are linear: the facets of
the inscribed polyhedral cone (A f_i <= 0, `wrench.friction_cone_facets`) and
eta <= f_n <= f_max. (The same cone as non-negative edge coefficients, with 3K instead of
k_f K variables, so the minimum-force problem is strictly convex and its solution unique.)

1. Residual QP, eq. (2): min ½ ||W (Σ G(p_i) f_i - w)||², W = diag(1,1,1,1/L,1/L,1/L).
2. If the residual is within tolerance, the minimum-force QP (Boyd & Wegbreit 2007):
   min ½ Σ ||f_i||² s.t. Σ G(p_i) f_i = w*, same cone, where w* is the wrench step 1
   achieved (within tolerance of w, so the equalities are consistent; written in the
   orthonormal range basis of W G, so they have full row rank even for K = 2).
   Kept only if it solves and does not worsen the residual.
3. Polish: each force is clipped into the circular cone of mu_opt and [eta, f_max], which
   moves it by solver precision only, so returned forces are inside the true cone exactly.

Both QPs are proxsuite dense QPs created once per K and warm-started across calls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicontact_perception.errors import InvalidInput, OptimizationFailed
from unicontact_perception.wrench import friction_cone_facets, tangent_basis, wrench_basis

from ..qp import proxqp
from .config import RefineConfig, characteristic_length

_INF = 1e20
_SOLVED = (proxqp.QPSolverOutput.PROXQP_SOLVED,)


@dataclass(frozen=True)
class WrenchResidual:
    """Norms of (achieved - target) wrench: force [N], torque [N m], weighted [N]."""

    force: float
    torque: float
    weighted: float

    def within(self, config: RefineConfig) -> bool:
        return self.force <= config.tol_force and self.torque <= config.tol_torque


@dataclass(frozen=True)
class ForceSolution:
    """Forces at fixed contacts. Object frame; forces are applied by the robot."""

    forces: np.ndarray          # [K, 3] object frame [N]
    forces_local: np.ndarray    # [K, 3] (f_t1, f_t2, f_n) [N]
    wrench_achieved: np.ndarray  # [6] Σ G f about com [N; N m]
    residual: WrenchResidual
    feasible: bool              # residual within the config tolerances
    minimal: bool               # the minimum-force QP was solved and kept
    wrench_margin: float        # see `wrench_margin`; [N] in the weighted metric


class _DenseQP:
    """One proxsuite dense QP of fixed size: init once, then update + warm start.

    No Ruiz preconditioner: proxsuite tests eps_abs in the scaled problem, and with the
    scaling the unscaled objective was off by up to 1e-6 (vs cvxpy); these QPs are small
    and scaled by construction (forces [N], weighted torques [N], steps in units of s).
    """

    def __init__(self, n: int, n_eq: int, n_in: int, config: RefineConfig,
                 eps_abs: float | None = None) -> None:
        # PrimalDualLDLT: on these small, rank-deficient Hessians the automatic choice
        # (PrimalLDLT) sometimes needs thousands of inner iterations or misreports
        # infeasibility.
        self.qp = proxqp.dense.QP(n, n_eq, n_in, False, proxqp.dense.HessianType.Dense,
                                  proxqp.dense.DenseBackend.PrimalDualLDLT)
        self.qp.settings.eps_abs = config.qp_eps_abs if eps_abs is None else eps_abs
        self.qp.settings.eps_rel = 0.0
        self.qp.settings.max_iter = config.qp_max_iter
        self.qp.settings.max_iter_in = 50
        self.qp.settings.verbose = False
        # proxsuite's infeasibility test misfires on rank-deficient Hessians even at
        # primal/dual residuals of 1e-10; all our QPs have a feasible point by construction.
        self.qp.settings.eps_primal_inf = 0.0
        # Primal and dual residuals alone leave the objective off by up to 1e-6 on these
        # rank-deficient Hessians; the duality gap bounds the suboptimality itself.
        self.qp.settings.check_duality_gap = True
        self.qp.settings.eps_duality_gap_abs = self.qp.settings.eps_abs
        self.qp.settings.eps_duality_gap_rel = 0.0
        self.ready = False
        self.warm_failures = 0

    def solve(self, H, g, A=None, b=None, C=None, l=None, u=None) -> tuple[np.ndarray, bool]:
        if self.ready:
            self.qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self.qp.update(H, g, A, b, C, l, u, update_preconditioner=False)
            self.qp.solve()
            if self.qp.results.info.status in _SOLVED:
                return np.array(self.qp.results.x), True
            self.warm_failures += 1  # proxsuite's infeasibility test can misfire from a warm start
        self.qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        self.qp.init(H, g, A, b, C, l, u, compute_preconditioner=False)
        self.ready = True
        self.qp.solve()
        return np.array(self.qp.results.x), self.qp.results.info.status in _SOLVED


# The minimum-force QP holds the wrench the residual QP achieved as equalities (to its
# eps_abs per row), so the two residuals agree to solver precision: comparing them exactly
# chose between two different force sets on the last bits, which proxsuite's SIMD builds
# do not reproduce from run to run (where its work buffers fall in memory).
EQUALITY_SLACK = 1e-8   # [N], weighted residual
RESIDUAL_FLOOR = 1e-7   # [N], weighted: below this every residual counts as exact


def keeps_minimum_force(residual: WrenchResidual, minimum: WrenchResidual,
                        config: RefineConfig) -> bool:
    """Whether the minimum-force solution (residual `minimum`) replaces the residual QP's
    (`residual`): within tolerance, and no worse than it beyond solver precision."""
    return minimum.within(config) and \
        minimum.weighted <= max(residual.weighted, RESIDUAL_FLOOR) + EQUALITY_SLACK


def residual_norms(achieved: np.ndarray, target: np.ndarray, weights: np.ndarray) -> WrenchResidual:
    e = achieved - target
    return WrenchResidual(float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:])),
                          float(np.linalg.norm(weights * e)))


def _cone_mu(num_contacts: int, config: RefineConfig, cone_mu=None) -> np.ndarray:
    """[K] friction coefficient of each contact's planning cone: config.mu_opt, or the
    given per-contact coefficients (narrower cones where a normal is uncertain)."""
    if cone_mu is None:
        return np.full(num_contacts, config.mu_opt)
    mu = np.asarray(cone_mu, dtype=np.float64).reshape(-1)
    if mu.shape != (num_contacts,) or not np.all(np.isfinite(mu)) or np.any(mu < 0.0):
        raise InvalidInput(f"cone_mu must be {num_contacts} finite coefficients >= 0, got "
                           f"{mu.tolist()}", cone_mu=mu.tolist())
    return np.minimum(mu, config.mu_opt)


def cone_constraints(num_contacts: int, config: RefineConfig, cone_mu=None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(C, l, u) with l <= C f <= u: polyhedral cone facets (of config.mu_opt, or of each
    contact's `cone_mu` [K]) and eta <= f_n <= f_max."""
    mus = _cone_mu(num_contacts, config, cone_mu)
    k = config.num_edges
    rows = k + 1
    C = np.zeros((rows * num_contacts, 3 * num_contacts))
    l = np.empty(rows * num_contacts)
    u = np.empty(rows * num_contacts)
    for i in range(num_contacts):
        C[rows * i:rows * i + k, 3 * i:3 * i + 3] = friction_cone_facets(mus[i], k)
        C[rows * i + k, 3 * i + 2] = 1.0
        l[rows * i:rows * i + k], u[rows * i:rows * i + k] = -_INF, 0.0
        l[rows * i + k], u[rows * i + k] = config.eta_opt, config.f_max
    return C, l, u


def polish_forces(forces_local: np.ndarray, config: RefineConfig, cone_mu=None) -> np.ndarray:
    """Clip solver-precision violations: f_n into [eta, f_max], ||f_t|| <= mu f_n (mu:
    config.mu_opt or each contact's `cone_mu`)."""
    f = np.array(forces_local, dtype=np.float64)
    f[:, 2] = np.clip(f[:, 2], config.eta_opt, config.f_max)
    ft = np.linalg.norm(f[:, :2], axis=1)
    limit = _cone_mu(len(f), config, cone_mu) * f[:, 2]
    scale = np.where(ft > limit, limit / np.maximum(ft, 1e-300), 1.0)
    f[:, :2] *= scale[:, None]
    return f


def wrench_margin(G: np.ndarray, forces_local: np.ndarray, weights: np.ndarray,
                  config: RefineConfig) -> float:
    """Radius r [N] of wrench perturbations the contacts certainly absorb.

    Let ρ = min over contacts and facets of the distance of f_i to the facets of the
    polyhedral cone of the TRUE mu (inscribed, so inside the circular cone), and σ the
    smallest singular value of W [G_1 .. G_K] (6 x 3K). Then every target w + δw with
    ||W δw|| <= σ ρ is produced by forces inside the true cone: f + (W G)^+ W δw (each
    force moves by at most ρ). r > 0 needs rank 6 and forces strictly inside, which the
    error-tolerance mode provides (mu_opt < mu cos(π/k_f), f_n >= eta > 0). With w = 0 a
    positive r certifies force closure: the wrench cone of the contacts then contains a
    ball around 0, hence every wrench. (f_max is not part of this certificate.)
    """
    facets = friction_cone_facets(config.mu, config.num_edges)
    facets = facets / np.linalg.norm(facets, axis=1, keepdims=True)
    rho = float(np.min(-forces_local @ facets.T))
    if rho <= 0.0:
        return 0.0
    WG = weights[:, None] * np.concatenate(list(G), axis=1)
    sigma = np.linalg.svd(WG, compute_uv=False)
    return float(sigma[5] * rho) if sigma.size >= 6 else 0.0


class ContactForceSolver:
    """Eq. (2) and the minimum-force problem for K contacts, with warm-started QPs."""

    def __init__(self, num_contacts: int, config: RefineConfig, cone_mu=None) -> None:
        """cone_mu [K]: each contact's planning cone coefficient (<= config.mu_opt);
        default config.mu_opt for all."""
        if num_contacts < 1:
            raise InvalidInput("need at least one contact", K=num_contacts)
        self.K = num_contacts
        self.config = config
        self.cone_mu = _cone_mu(num_contacts, config, cone_mu)
        self.C, self.l, self.u = cone_constraints(num_contacts, config, self.cone_mu)
        n, n_in = 3 * num_contacts, self.C.shape[0]
        self._residual_qp = _DenseQP(n, 0, n_in, config)
        self._min_force_qps: dict[int, _DenseQP] = {}  # by rank of W G (K = 2 has rank 5)
        self._eye = np.eye(n)

    def solve(self, G: np.ndarray, frames: np.ndarray, wrench: np.ndarray,
              weights: np.ndarray) -> ForceSolution:
        """G [K, 6, 3] about com, frames [K, 3, 3], wrench [6] [N; N m], weights [6]."""
        cfg = self.config
        Gm = np.concatenate(list(G), axis=1)  # 6 x 3K
        WG = weights[:, None] * Gm
        H = WG.T @ WG
        g = -WG.T @ (weights * wrench)
        f, ok = self._residual_qp.solve(H, g, None, None, self.C, self.l, self.u)
        if not ok or not np.all(np.isfinite(f)):
            i = self._residual_qp.qp.results.info
            raise OptimizationFailed("contact force QP (eq. 2) did not solve",
                                     status=str(i.status), iter=i.iter, pri=i.pri_res, dua=i.dua_res)
        f_local = polish_forces(f.reshape(self.K, 3), cfg, self.cone_mu)
        residual = residual_norms(Gm @ f_local.ravel(), wrench, weights)
        minimal = False
        if residual.within(cfg) and cfg.minimize_force:
            # Equalities in the orthonormal range basis of W G: same constraint set, full
            # row rank (proxsuite misreads rank-deficient equalities as infeasible).
            U, sv, _ = np.linalg.svd(WG, full_matrices=False)
            rank = int(np.sum(sv > 1e-9 * sv[0]))
            qp = self._min_force_qps.get(rank)
            if qp is None:
                qp = self._min_force_qps[rank] = _DenseQP(3 * self.K, rank, self.C.shape[0], cfg)
            Ur = U[:, :rank]
            # Target the wrench the residual QP achieved (within tolerance of w): the
            # equalities are then consistent by construction.
            f_min, ok = qp.solve(self._eye, np.zeros(3 * self.K), Ur.T @ WG,
                                 Ur.T @ (WG @ f_local.ravel()), self.C, self.l, self.u)
            if ok and np.all(np.isfinite(f_min)):
                f_min_local = polish_forces(f_min.reshape(self.K, 3), cfg, self.cone_mu)
                res_min = residual_norms(Gm @ f_min_local.ravel(), wrench, weights)
                if keeps_minimum_force(residual, res_min, cfg):
                    f_local, residual, minimal = f_min_local, res_min, True
        achieved = Gm @ f_local.ravel()
        return ForceSolution(
            forces=np.einsum("kij,kj->ki", frames, f_local),
            forces_local=f_local,
            wrench_achieved=achieved,
            residual=residual,
            feasible=residual.within(cfg),
            minimal=minimal,
            wrench_margin=wrench_margin(G, f_local, weights, cfg),
        )


def solve_contact_forces(points: np.ndarray, normals: np.ndarray, wrench: np.ndarray,
                         com: np.ndarray, config: RefineConfig | None = None) -> ForceSolution:
    """Best forces at fixed contacts: points [K, 3] [m], inward normals [K, 3], target
    wrench [6] [N; N m] about com [3] [m]. Never raises for an unreachable wrench: check
    `feasible` (residual within tolerance); forces are always inside the friction cone."""
    config = config or RefineConfig()
    points = np.asarray(points, dtype=np.float64)
    wrench = np.asarray(wrench, dtype=np.float64)
    com = np.asarray(com, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 1:
        raise InvalidInput(f"contact points must have shape [K >= 1, 3], got {points.shape}",
                           shape=points.shape)
    if wrench.shape != (6,) or com.shape != (3,):
        raise InvalidInput(f"wrench must be [6] and com [3], got {wrench.shape} and {com.shape}",
                           wrench=wrench.shape, com=com.shape)
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(wrench)) and np.all(np.isfinite(com))):
        raise InvalidInput("contact points, wrench and com must be finite")
    frames = tangent_basis(normals)
    G = wrench_basis(points, normals, com, frames=frames)
    weights = config.weights(characteristic_length(points, com, config))
    return ContactForceSolver(points.shape[0], config).solve(G, frames, wrench, weights)
