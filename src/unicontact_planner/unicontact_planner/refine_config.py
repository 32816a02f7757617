"""Configuration of the refinement stage (paper §3.3): force QP, position step, tolerances."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicontact_perception.errors import InvalidInput

# Plan with mu x (1 - margin): forces then stay inside the true cone under normal or
# friction errors of that order (interfaces.md §6).
DEFAULT_FRICTION_MARGIN = 0.2
MAX_FRICTION_MARGIN = 0.9
# Every contact presses at least this much [N] (a zero force is on every cone's boundary).
DEFAULT_MIN_NORMAL_FORCE = 0.1


def planning_mu(mu: float, friction_margin: float) -> float:
    """mu x (1 - friction_margin), the friction coefficient plans are made with; InvalidInput
    for a margin outside [0, MAX_FRICTION_MARGIN]."""
    margin = float(friction_margin)
    if not (np.isfinite(margin) and 0.0 <= margin <= MAX_FRICTION_MARGIN):
        raise InvalidInput(f"friction margin must be in [0, {MAX_FRICTION_MARGIN}], got "
                           f"{friction_margin}", friction_margin=friction_margin)
    return float(mu) * (1.0 - margin)


@dataclass(frozen=True)
class RefineConfig:
    """Parameters of contact force optimisation (eq. 2) and the position-force step (eq. 3).

    Friction: `mu` is the true (circular) friction coefficient. The optimisation plans
    with a margin (the paper's error-tolerance mode, on by default): the inscribed
    polyhedral cone with `num_edges` edges of `mu_plan` = mu x (1 - friction_margin) and
    normal forces f_n in [eta, f_max] [N], so every returned force lies inside the true
    cone by at least atan(mu) - atan(mu_plan) (4.8 deg for mu 0.5, margin 0.2) and presses
    by at least eta: an error of the normal or of mu of that order does not make it slip.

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
    friction_margin: float = DEFAULT_FRICTION_MARGIN
    num_edges: int = 8
    eta: float = DEFAULT_MIN_NORMAL_FORCE
    f_max: float = 20.0      # [N] per contact: a larger internal squeeze is a fragile plan
    tol_force: float = 1e-4
    tol_torque: float = 1e-5
    torque_length: float | None = None
    s0: float = 0.01
    s_min: float = 2e-4
    s_max: float = 0.05
    max_iterations: int = 50
    trust_sides: int = 8
    minimize_force: bool = True
    qp_eps_abs: float = 1e-10
    qp_max_iter: int = 200
    # Sub-resolution polish: when the discrete loop stops above tolerance (the wrench needs
    # a contact between two cloud points: two contacts, for one, have no force null space),
    # contacts may slide continuously in the tangent plane of their point, by at most this
    # far from it [m] (0 disables), on the smooth piece of surface it lies on and never
    # past its edge (refine.py step 6; measurements in docs/learning.md).
    polish_radius: float = 2.5e-3
    polish_iterations: int = 25
    # The piece a point lies on: its neighbours whose normals the piece's model (a plane,
    # or the fitted curvature) predicts within this angle [rad].
    patch_angle: float = float(np.radians(2.0))
    # Two contacts: refuse a result whose equilibrium tips about the contact chord under
    # the load (grasp_stability.py; a cradle lifting from below its com) by more than
    # chord_tip_angle [rad] against the twist resistance of fingertip pads of
    # chord_pad_radius [m].
    chord_stability: bool = True
    chord_pad_radius: float = 0.005
    chord_tip_angle: float = float(np.radians(10.0))

    def __post_init__(self) -> None:
        checks = [
            (np.isfinite(self.chord_pad_radius) and self.chord_pad_radius >= 0.0
             and np.isfinite(self.chord_tip_angle) and self.chord_tip_angle > 0.0,
             "chord_pad_radius [m] must be >= 0 and chord_tip_angle [rad] > 0"),
            (np.isfinite(self.mu) and self.mu >= 0.0, "mu must be finite and >= 0"),
            (np.isfinite(self.friction_margin) and 0.0 <= self.friction_margin <= MAX_FRICTION_MARGIN,
             f"friction_margin must be in [0, {MAX_FRICTION_MARGIN}]"),
            (int(self.num_edges) == self.num_edges and self.num_edges >= 3, "num_edges must be an integer >= 3"),
            (int(self.trust_sides) == self.trust_sides and self.trust_sides >= 3, "trust_sides must be an integer >= 3"),
            (np.isfinite(self.eta) and self.eta >= 0.0, "eta must be finite and >= 0 [N]"),
            (np.isfinite(self.f_max) and self.f_max > self.eta, "f_max must be finite and > the minimum normal force [N]"),
            (self.tol_force > 0.0 and self.tol_torque > 0.0, "tolerances must be > 0"),
            (self.torque_length is None or (np.isfinite(self.torque_length) and self.torque_length > 0.0),
             "torque_length must be None or > 0 [m]"),
            (0.0 < self.s_min <= self.s0 <= self.s_max and np.isfinite(self.s_max), "need 0 < s_min <= s0 <= s_max [m]"),
            (int(self.max_iterations) == self.max_iterations and self.max_iterations >= 0, "max_iterations must be an integer >= 0"),
            (np.isfinite(self.patch_angle) and 0.0 < self.patch_angle < np.pi / 2,
             "patch_angle must be in (0, pi/2) [rad]"),
            (self.qp_eps_abs > 0.0 and self.qp_max_iter > 0, "QP settings must be > 0"),
            (np.isfinite(self.polish_radius) and self.polish_radius >= 0.0
             and self.polish_iterations >= 0, "polish_radius [m] and polish_iterations must be >= 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise InvalidInput(f"RefineConfig: {message}", config=repr(self))

    @property
    def mu_plan(self) -> float:
        """Friction coefficient of the cones the QPs use: mu x (1 - friction_margin)."""
        return planning_mu(self.mu, self.friction_margin)

    def weights(self, length: float) -> np.ndarray:
        """Diagonal residual weights [6]: 1 on force rows, 1/L on torque rows."""
        return np.array([1.0, 1.0, 1.0, 1.0 / length, 1.0 / length, 1.0 / length])


def characteristic_length(points: np.ndarray, com: np.ndarray, config: RefineConfig) -> float:
    """L [m] of the torque weighting: config.torque_length or the RMS radius about com."""
    if config.torque_length is not None:
        return float(config.torque_length)
    rms = float(np.sqrt(np.mean(np.sum((np.asarray(points) - com) ** 2, axis=1))))
    return max(rms, 0.01)
