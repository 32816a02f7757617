"""Contact tuples ranked by how close the best in-cone forces at them come to the target
wrench (force_qp's residual QP): what every initializer's candidates are sorted by."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from unicontact_perception.errors import OptimizationFailed
from unicontact_perception.object_cloud import ObjectCloud

from ..refine.force_qp import solve_contact_forces
from ..refine.config import RefineConfig


def _best_forces(points: np.ndarray, normals: np.ndarray, wrench: np.ndarray,
                 com: np.ndarray, refine: RefineConfig):
    """The force QP's solution at these contacts (force_qp.solve_contact_forces), or
    None when the QP fails."""
    try:
        return solve_contact_forces(points, normals, wrench, com, refine)
    except OptimizationFailed:
        return None


def wrench_residual(points: np.ndarray, normals: np.ndarray, wrench: np.ndarray,
                    com: np.ndarray, refine: RefineConfig) -> float:
    """Weighted wrench residual [N] of the best in-cone forces at these contacts (points
    [K,3] m, inward normals [K,3], wrench [6] about com); inf when the QP fails."""
    sol = _best_forces(points, normals, wrench, com, refine)
    return np.inf if sol is None else sol.residual.weighted


def rank_by_residual(cloud: ObjectCloud, tuples, wrench: np.ndarray, keep: int,
                     refine: RefineConfig | None = None) -> list[np.ndarray]:
    """The `keep` tuples (arrays [K] of cloud indices) whose contacts come closest to
    producing `wrench`, best first: those that already produce it (residual within the
    refinement tolerance) in their given order, then by residual. Tuples whose force QP
    fails are dropped. Only the residual QP runs (eq. 2, no minimum-force step)."""
    refine = replace(refine or RefineConfig(), minimize_force=False)
    scored = []
    for order, idx in enumerate(tuples):
        sol = _best_forces(cloud.points[idx], cloud.normals[idx], wrench, cloud.com, refine)
        if sol is None:
            continue
        scored.append((0.0 if sol.feasible else sol.residual.weighted, order, idx))
    scored.sort(key=lambda item: item[:2])
    return [np.asarray(idx).copy() for _, _, idx in scored[:keep]]
