"""The one failure hierarchy of UniContact.

Every stage (perception, planner, control) raises a subclass of `UniContactError`.
Each class carries a `status` string (the JSON contract of interfaces.md §2) and a
signed `code` (the ROS `unicontact_msgs/msg/ErrorCode` constants). The mapping lives
here only; CLI, nodes and benchmarks read `err.status` / `err.code`.
"""

from __future__ import annotations

from typing import Any

# Signed codes, MoveIt style: 1 = success, negative = a named failure.
# Must match src/unicontact_msgs/msg/ErrorCode.msg (tests check both agree).
ERROR_CODES: dict[str, int] = {
    "SUCCESS": 1,
    "INVALID_INPUT": -1,
    "INFEASIBLE_WRENCH": -2,
    "NO_IK_SOLUTION": -3,
    "OPTIMIZATION_FAILED": -4,
    "TIMED_OUT": -5,
    "UNKNOWN_ROBOT": -6,
    "SENSOR_STALE": -7,
    "ROBOT_STATE_STALE": -8,
    "LIMIT_VIOLATION": -9,
    "START_STATE_MISMATCH": -10,
    "TRACKING_ERROR": -11,
    "PREEMPTED": -12,
    "CANCELED": -13,
    "STOPPED": -14,
    "OBJECT_NOT_FOUND": -15,
    "WRONG_FRAME": -16,
    "SERVICE_UNAVAILABLE": -17,
    "BUSY": -18,
    "SCENE_COLLISION": -19,
    "INTERNAL_ERROR": -99,
}


class UniContactError(Exception):
    """Base class. `details` holds the data needed to debug (shapes, values, names)."""

    status = "INTERNAL_ERROR"

    def __init__(self, message: str, **details: Any) -> None:
        super().__init__(message)
        self.message = message
        self.details = details

    @property
    def code(self) -> int:
        return ERROR_CODES[self.status]

    def __str__(self) -> str:
        return self.message


class InvalidInput(UniContactError, ValueError):
    """Malformed or physically meaningless input (NaN, empty cloud, K < 1, ...)."""

    status = "INVALID_INPUT"


class WrongFrame(InvalidInput):
    """Input expressed in a frame we cannot transform from."""

    status = "WRONG_FRAME"


class ObjectNotFound(UniContactError):
    """Scene processing found no object cluster matching the request."""

    status = "OBJECT_NOT_FOUND"


class InfeasibleWrench(UniContactError):
    """No region set / contact set can produce the target wrench."""

    status = "INFEASIBLE_WRENCH"


class OptimizationFailed(UniContactError):
    """Refinement did not reach the wrench tolerance."""

    status = "OPTIMIZATION_FAILED"


class NoIKSolution(UniContactError):
    """IK failed; `details['reason']` is one of unreachable / joint_limits / collision."""

    status = "NO_IK_SOLUTION"


class Timeout(UniContactError):
    """A deadline passed (deadline.py); `details['stage']` names the stage that noticed."""

    status = "TIMED_OUT"


class Busy(UniContactError):
    """The request queue is full; the message says when to retry."""

    status = "BUSY"


class SceneCollision(UniContactError):
    """A planned motion passes through the scene (support plane or clutter)."""

    status = "SCENE_COLLISION"


class UnknownRobot(UniContactError, LookupError):
    status = "UNKNOWN_ROBOT"


class RobotModelError(InvalidInput):
    """A URDF that cannot be turned into a robot model (malformed, missing mesh, bad frame)."""


class SensorStale(UniContactError):
    status = "SENSOR_STALE"


class RobotStateStale(UniContactError):
    status = "ROBOT_STATE_STALE"


class LimitViolation(UniContactError):
    status = "LIMIT_VIOLATION"


class StartStateMismatch(UniContactError):
    status = "START_STATE_MISMATCH"


class TrackingError(UniContactError):
    status = "TRACKING_ERROR"


def status_of(exc: BaseException) -> str:
    """The JSON status string for any exception (unknown ones are INTERNAL_ERROR)."""
    return exc.status if isinstance(exc, UniContactError) else "INTERNAL_ERROR"


def code_of(status: str) -> int:
    return ERROR_CODES.get(status, ERROR_CODES["INTERNAL_ERROR"])
