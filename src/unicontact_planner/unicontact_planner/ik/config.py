"""Configuration of the two-stage collision-free IK (paper §3.4). Lengths [m], angles [rad]."""

from __future__ import annotations

from dataclasses import dataclass

from unicontact_perception.errors import InvalidInput


@dataclass(frozen=True)
class IKConfig:
    # --- stage one: fingertip points to contact points (bounded damped least squares / QP)
    reach_tolerance: float = 1e-3          # success: every contact reached within this [m]
    stage_one_tolerance: float = 1e-4      # stage one stops below this error [m]
    stage_one_max_iterations: int = 80
    damping: float = 1e-4                  # lambda of min ||J dq - e||^2 + lambda ||dq||^2
    max_reach_step: float = 0.03           # per-contact error capped per iteration [m]
    joint_step: float = 0.25               # |dq| bound per iteration, 1-DOF joints [rad|m]
    base_translation_step: float = 0.03    # floating base, per iteration [m]
    base_rotation_step: float = 0.25       # floating base, per iteration [rad]
    # Secondary term: the contact point's outward link normal should point along the
    # object's inward normal (pad faces the object). Weight in m per unit of normal error;
    # it is held for `orientation_iterations`, then decays by `orientation_decay` per
    # iteration so the reach converges exactly.
    orientation_weight: float = 0.03
    orientation_iterations: int = 15
    orientation_decay: float = 0.5
    realign_rounds: int = 3                # contact point re-chosen on the link surface
    # Object avoidance while reaching: link samples inside the object get soft rows
    # n.J dq = -(P + clearance) of this weight (per m of penetration), held for
    # `avoidance_iterations`, then decaying like the pad term (0: stage one ignores the
    # object, as in the paper).
    avoidance_weight: float = 0.0
    avoidance_iterations: int = 15
    avoid_while_realigning: bool = False   # also in the re-convergence after a realign
    avoidance_stride: int = 3              # every n-th link sample (stage two counts all)
    avoidance_min_redundancy: int = 3      # floating hands only, when nv - 3K is at least
    # this (the contacts leave joints free to route links around the object; grippers
    # have none)
    # --- stage two: null-space potential-field descent
    clearance: float = 1e-3                # stage two aims at P <= -clearance [m] ...
    penetration_tolerance: float = 5e-4    # ... and succeeds when every P <= this [m]
    contact_link_clearance: float = 0.0    # for the other samples of assigned contact links
    contact_exclusion_radius: float = 0.012  # samples of a contact link this close to its
    # contact point (in the link frame) touch the object by design and are not counted [m]
    activation_band: float = 2e-3          # samples with P > -(clearance + band) are active
    overshoot: float = 5e-4                # Gauss-Newton aims at P = -(clearance + overshoot)
    stage_two_max_iterations: int = 60
    stage_two_backtracks: int = 4          # step halvings before stage two gives up
    stage_two_step: str = "gauss_newton"   # "gauss_newton" | "gradient" (paper's plain step)
    # Stage two also separates robot bodies overlapping by more than this (coal witness
    # points, rows like the object's), so the final self-collision check passes [m].
    self_collision_rows: bool = False
    self_collision_target: float = 5e-4
    gradient_rate: float = 1.0             # "gradient": fraction of the linear estimate
    null_space_rcond: float = 1e-6         # pinv cut-off of the fingertip Jacobian
    field_damping: float = 1e-5
    # --- search
    max_attempts: int = 8                  # (assignment, seed) pairs tried, best first
    max_permutations: int = 24             # above this, a cost-based (Hungarian) assignment
    roll_angles: int = 8                   # fits turned about the free roll axis (K <= 2)
    random_seeds: int = 2                  # extra random joint seeds (fixed-base arms)
    rank_by_penetration: bool = False      # floating hands: placed-hand depth in the ranking
    check_self_collision: bool = True
    time_budget_s: float = float("inf")   # a cap only: max_attempts is the work [s]

    def __post_init__(self) -> None:
        positive = ("reach_tolerance", "stage_one_tolerance", "damping", "max_reach_step",
                    "joint_step", "base_translation_step", "base_rotation_step",
                    "activation_band", "field_damping", "time_budget_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise InvalidInput(f"IKConfig.{name} must be > 0, got {getattr(self, name)}",
                                   field=name)
        for name in ("clearance", "contact_link_clearance", "contact_exclusion_radius",
                     "orientation_weight", "overshoot", "avoidance_weight",
                     "self_collision_target"):
            if getattr(self, name) < 0:
                raise InvalidInput(f"IKConfig.{name} must be >= 0", field=name)
        if self.stage_two_step not in ("gauss_newton", "gradient"):
            raise InvalidInput("IKConfig.stage_two_step must be 'gauss_newton' or 'gradient'",
                               value=self.stage_two_step)
        if self.avoidance_stride < 1 or self.roll_angles < 1:
            raise InvalidInput("IKConfig.avoidance_stride and roll_angles must be >= 1")
        if self.max_attempts < 1 or self.stage_one_max_iterations < 1:
            raise InvalidInput("IKConfig.max_attempts and iteration caps must be >= 1")


# The IK the pipeline runs (stages.IKStage): the paper's IK with six departures, each for a
# check the pipeline's results must pass (why and what was measured: docs/tuning.md).
PIPELINE_IK = IKConfig(
    contact_exclusion_radius=0.003,  # interfaces.md §2 counts the fingertip's own geometry
    penetration_tolerance=1.0e-3,    # the dense acceptance check is the real limit
    avoidance_weight=1.0,            # floating hands with joints to spare avoid while reaching
    rank_by_penetration=True,        # ... and their candidates rank by the placed hand's depth
    self_collision_rows=True,        # stage two also separates overlapping robot bodies
    max_attempts=4,                  # the next proposal beats the 5th-best seed of this one
)
