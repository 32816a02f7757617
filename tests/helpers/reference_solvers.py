"""Independent reference solvers for contact force problems (cvxpy / scipy).

They use the edge parameterisation of the polyhedral cone (f_i = Σ_j a_ij e_j, a >= 0,
e_j = (mu cos θ_j, mu sin θ_j, 1)), not the facet inequalities of the product code, and
compose the wrench map by hand from frames, so agreement checks both formulations.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
from scipy.optimize import linprog


def edges(mu: float, k: int) -> np.ndarray:
    theta = 2.0 * np.pi * np.arange(k) / k
    return np.stack([mu * np.cos(theta), mu * np.sin(theta), np.ones(k)], axis=1)


def grasp_matrix(points: np.ndarray, frames: np.ndarray, com: np.ndarray) -> np.ndarray:
    """[6, 3K]: local forces -> [Σ R f; Σ (p - c) x R f], columns composed one by one."""
    cols = []
    for p, R in zip(points, frames):
        for j in range(3):
            d = R[:, j]
            cols.append(np.concatenate([d, np.cross(p - com, d)]))
    return np.array(cols).T


def _edge_map(K: int, mu: float, k: int) -> np.ndarray:
    """[3K, kK]: edge coefficients -> local forces."""
    return np.kron(np.eye(K), edges(mu, k).T)


def residual_qp(Gm: np.ndarray, wrench: np.ndarray, weights: np.ndarray, mu: float, k: int,
                eta: float, f_max: float) -> tuple[float, np.ndarray]:
    """min ||W (Gm f - w)|| over the edge cone with eta <= f_n <= f_max: (value, f [3K])."""
    K = Gm.shape[1] // 3
    E = _edge_map(K, mu, k)
    a = cp.Variable(K * k, nonneg=True)
    normal = np.kron(np.eye(K), np.ones((1, k))) @ a
    objective = cp.Minimize(cp.sum_squares(np.diag(weights) @ (Gm @ E @ a - wrench)))
    problem = cp.Problem(objective, [normal >= eta, normal <= f_max])
    problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    return float(np.sqrt(max(problem.value, 0.0))), E @ a.value


def min_force_qp(Gm: np.ndarray, wrench: np.ndarray, mu: float, k: int, eta: float,
                 f_max: float) -> tuple[float, np.ndarray]:
    """min Σ ||f_i||² s.t. Gm f = w, edge cone, eta <= f_n <= f_max: (value, f [3K])."""
    K = Gm.shape[1] // 3
    E = _edge_map(K, mu, k)
    a = cp.Variable(K * k, nonneg=True)
    f = E @ a
    normal = np.kron(np.eye(K), np.ones((1, k))) @ a
    # Equalities on the range of Gm only (K = 2 has rank 5; Clarabel dislikes
    # dependent rows); the wrench must lie in that range, which the callers ensure.
    U, sv, _ = np.linalg.svd(Gm, full_matrices=False)
    Ur = U[:, sv > 1e-9 * sv[0]]
    problem = cp.Problem(cp.Minimize(cp.sum_squares(f)),
                         [Ur.T @ Gm @ f == Ur.T @ wrench, normal >= eta, normal <= f_max])
    problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    return float(problem.value), E @ a.value


def circular_cone_residual(Gm: np.ndarray, wrench: np.ndarray, weights: np.ndarray, mu: float,
                           eta: float, f_max: float) -> float:
    """min ||W (Gm f - w)|| over the TRUE circular cones (an SOCP): a lower bound."""
    K = Gm.shape[1] // 3
    f = cp.Variable(3 * K)
    cons = []
    for i in range(K):
        cons += [cp.norm(f[3 * i:3 * i + 2]) <= mu * f[3 * i + 2], f[3 * i + 2] >= eta,
                 f[3 * i + 2] <= f_max]
    problem = cp.Problem(cp.Minimize(cp.norm(np.diag(weights) @ (Gm @ f - wrench))), cons)
    problem.solve(solver=cp.CLARABEL)
    return float(problem.value)


def achievable_lp(Gm: np.ndarray, wrench: np.ndarray, mu: float, k: int) -> bool:
    """Is `wrench` exactly Gm f for f in the edge cone of `mu` (no force bounds)? (LP)"""
    K = Gm.shape[1] // 3
    A = Gm @ _edge_map(K, mu, k)
    lp = linprog(np.zeros(A.shape[1]), A_eq=A, b_eq=wrench, bounds=(0, None), method="highs")
    return lp.status == 0
