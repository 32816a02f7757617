"""Configuration of the refinement stage (paper §3.3): force QP, position step, tolerances."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicontact_perception.errors import InvalidInput

# Plans use the cone of mu x (1 - margin) (interfaces.md §6): 0.2 keeps every force
# atan(0.5) - atan(0.4) = 4.8 deg inside the true cone at mu 0.5.
DEFAULT_FRICTION_MARGIN = 0.2
MAX_FRICTION_MARGIN = 0.9


def is_friction_margin(value) -> bool:
    """A number (not a bool) in [0, MAX_FRICTION_MARGIN]."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, bool)
            and bool(np.isfinite(value)) and 0.0 <= value <= MAX_FRICTION_MARGIN)


def check_friction_margin(friction_margin) -> float:
    """friction_margin as a float; InvalidInput (naming the range) unless it is a number in
    [0, MAX_FRICTION_MARGIN]."""
    if not is_friction_margin(friction_margin):
        raise InvalidInput(f"friction margin must be a number in [0, {MAX_FRICTION_MARGIN}], "
                           f"got {friction_margin!r}", friction_margin=repr(friction_margin))
    return float(friction_margin)


@dataclass(frozen=True)
class RefineConfig:
    """Parameters of contact force optimisation (eq. 2) and the position-force step (eq. 3).

    Friction: `mu` is the true (circular) friction coefficient every returned force obeys.
    The optimisation uses the inscribed polyhedral cone with `num_edges` edges of
    `mu_opt` (= mu, or mu x (1 - friction_margin) in error-tolerance mode) and normal force
    f_n in [eta_opt, f_max] [N] (eta_opt = max(eta, tolerance_eta) in that mode).

    Residual weighting: the QPs minimise ||force error||² + ||torque error / L||², L =
    `torque_length` [m] (None: the RMS distance of the cloud (or of the contacts when no
    cloud is given) from the centre of mass, at least 1 cm), so both parts are in [N].
    Convergence needs both ||force error|| <= tol_force [N] and ||torque error|| <=
    tol_torque [N m].

    Position step: trust region s [m] starts at s0, halves on rejection, doubles (up to
    s_max) when an accepted step used the full region; s < s_min stops the refinement.
    The disk ||δp_i|| <= s is replaced by its inscribed regular polygon of `trust_sides`.
    """

    mu: float = 0.5
    num_edges: int = 8
    eta: float = 0.0
    f_max: float = 100.0
    tol_force: float = 1e-4
    tol_torque: float = 1e-5
    torque_length: float | None = None
    s0: float = 0.01
    s_min: float = 2e-4
    s_max: float = 0.05
    max_iterations: int = 50
    trust_sides: int = 8
    minimize_force: bool = True
    # The paper's error-tolerance mode, on by default: forces planned in the cone of
    # mu x (1 - friction_margin) and pressing by >= 0.1 N, so a normal
    # a few degrees off (a single view's estimate, a contact slid by the polish) or a
    # smaller true mu does not put them outside it (issue #22: claimed successes whose
    # forces sat on the cone boundary failed against the true surface normal).
    error_tolerance: bool = True
    friction_margin: float = DEFAULT_FRICTION_MARGIN
    tolerance_eta: float = 0.1
    qp_eps_abs: float = 1e-10
    qp_max_iter: int = 200
    # Sub-resolution polish: when the discrete loop stops above tolerance (the wrench needs
    # a contact between two cloud points: two contacts, for one, have no force null space),
    # contacts may slide continuously in the tangent plane of their point, by at most this
    # far from it [m] (0 disables), never past the sampled surface's edge (refine/trust_region.py step
    # 6). Off the cloud by ~ r^2 / (2 radius of curvature); docs/tuning.md.
    polish_radius: float = 2.5e-3
    polish_iterations: int = 25

    def __post_init__(self) -> None:
        checks = [
            (np.isfinite(self.mu) and self.mu >= 0.0, "mu must be finite and >= 0"),
            (int(self.num_edges) == self.num_edges and self.num_edges >= 3, "num_edges must be an integer >= 3"),
            (int(self.trust_sides) == self.trust_sides and self.trust_sides >= 3, "trust_sides must be an integer >= 3"),
            (np.isfinite(self.eta) and self.eta >= 0.0, "eta must be finite and >= 0 [N]"),
            (np.isfinite(self.f_max) and self.f_max > self.eta_opt, "f_max must be finite and > the minimum normal force [N]"),
            (self.tol_force > 0.0 and self.tol_torque > 0.0, "tolerances must be > 0"),
            (self.torque_length is None or (np.isfinite(self.torque_length) and self.torque_length > 0.0),
             "torque_length must be None or > 0 [m]"),
            (0.0 < self.s_min <= self.s0 <= self.s_max and np.isfinite(self.s_max), "need 0 < s_min <= s0 <= s_max [m]"),
            (int(self.max_iterations) == self.max_iterations and self.max_iterations >= 0, "max_iterations must be an integer >= 0"),
            (is_friction_margin(self.friction_margin),
             f"friction_margin must be in [0, {MAX_FRICTION_MARGIN}]"),
            (np.isfinite(self.tolerance_eta) and self.tolerance_eta >= 0.0, "tolerance_eta must be >= 0 [N]"),
            (self.qp_eps_abs > 0.0 and self.qp_max_iter > 0, "QP settings must be > 0"),
            (np.isfinite(self.polish_radius) and self.polish_radius >= 0.0
             and self.polish_iterations >= 0, "polish_radius [m] and polish_iterations must be >= 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise InvalidInput(f"RefineConfig: {message}", config=repr(self))

    @property
    def mu_opt(self) -> float:
        """Friction coefficient of the polyhedral cone the QPs use."""
        return self.mu * (1.0 - self.friction_margin) if self.error_tolerance else self.mu

    @property
    def eta_opt(self) -> float:
        """Minimum normal force [N] the QPs impose."""
        return max(self.eta, self.tolerance_eta) if self.error_tolerance else self.eta

    def weights(self, length: float) -> np.ndarray:
        """Diagonal residual weights [6]: 1 on force rows, 1/L on torque rows."""
        return np.array([1.0, 1.0, 1.0, 1.0 / length, 1.0 / length, 1.0 / length])


def characteristic_length(points: np.ndarray, com: np.ndarray, config: RefineConfig) -> float:
    """L [m] of the torque weighting: config.torque_length or the RMS radius about com."""
    if config.torque_length is not None:
        return float(config.torque_length)
    rms = float(np.sqrt(np.mean(np.sum((np.asarray(points) - com) ** 2, axis=1))))
    return max(rms, 0.01)
