"""One ExecuteContacts goal, from validation to the result (runs in an executor thread).

`run_goal` is the execute callback body of joint_command_node; see that module's
docstring for the checks and codes. It never holds a lock while it waits, waits only with
timeouts, and commands a hold at the measured position whenever it ends a goal that has
published a trajectory (except on STOPPED, where the stop service already did).
"""

from __future__ import annotations

import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time

from unicontact_control.arms import ArmSpec, SIDES
from unicontact_control.plan import PlanParams, contact_input_from_msg, phase_targets
from unicontact_control.safety import (TrackingMonitor, check_finite, check_fresh,
                                       check_limits, check_start, check_velocities)
from unicontact_control.trajectory import plan_waypoints
from unicontact_control.transit import TransitConfig, plan_transit
from unicontact_perception.errors import (ERROR_CODES, InvalidInput, SceneCollision,
                                          StartStateMismatch, Timeout, TrackingError,
                                          UniContactError)

from .messages import sample_trajectory, trajectory_msg

PHASES = ("approach", "contact", "squeeze", "hold", "retreat")
SQUEEZED = ("squeeze", "hold", "retreat")


@dataclass(frozen=True)
class ExecutionConfig:
    joint_state_max_age_s: float
    start_tolerance: float
    start_settle_timeout_s: float
    start_check_window_s: float
    arm_limit_margin: float
    gripper_limit_margin: float
    arm_path_tolerance: float
    gripper_path_tolerance: float
    goal_tolerance: float
    goal_time_tolerance_s: float
    monitor_rate_hz: float
    point_period_s: float
    start_delay_s: float
    default_speed_scale: float
    default_hold_time_s: float
    max_hold_time_s: float
    approach_distance: float
    retreat_distance: float
    scene_clearance: float
    scene_max_age_s: float
    arm_stiffness: float
    finger_stiffness: float
    max_squeeze_offset: float
    preempt_timeout_s: float
    transit_max_checks: float = 30000
    transit_time_limit_s: float = 120.0
    transit_clearance: float = 0.003


@dataclass(eq=False)
class GoalContext:
    handle: Any
    side: str
    preempted: threading.Event = field(default_factory=threading.Event)
    stopped: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)
    phase: str = "validate"
    max_error: float = 0.0
    traj: Any = None          # the published Trajectory [10 joints] and its start t0 [s]
    t0: float = 0.0

    def setpoint(self, now: float) -> np.ndarray | None:
        return None if self.traj is None else self.traj.sample(max(now - self.t0, 0.0))[0]

    def interrupted(self) -> bool:
        return self.preempted.is_set() or self.stopped.is_set()


class Interrupted(UniContactError):
    """PREEMPTED / CANCELED / STOPPED: not a failure of the plan."""

    def __init__(self, status: str, message: str) -> None:
        super().__init__(message)
        self.status = status


def _vectors(spec: ArmSpec, cfg: ExecutionConfig):
    """Names, limits minus margin, velocity and acceleration limits of arm + 3 fingers."""
    names = spec.arm.joint_names + spec.gripper.joint_names
    margin = np.array([cfg.arm_limit_margin] * 7 + [cfg.gripper_limit_margin] * 3)
    lo = np.concatenate([spec.arm.lower, spec.gripper.lower]) + margin
    hi = np.concatenate([spec.arm.upper, spec.gripper.upper]) - margin
    vel = np.concatenate([spec.arm.velocity, spec.gripper.velocity])
    acc = np.concatenate([spec.arm.acceleration, spec.gripper.acceleration])
    tol = np.array([cfg.arm_path_tolerance] * 7 + [cfg.gripper_path_tolerance] * 3)
    return names, lo, hi, vel, acc, tol


def _check_interrupt(ctx: GoalContext) -> None:
    if ctx.stopped.is_set():
        raise Interrupted("STOPPED", "stopped by /unicontact/stop")
    if ctx.preempted.is_set():
        raise Interrupted("PREEMPTED", "pre-empted by a newer goal for the same arm")
    if ctx.handle.is_cancel_requested:
        raise Interrupted("CANCELED", "canceled by the client")


def _fresh(node, ctx: GoalContext, cfg: ExecutionConfig):
    """Newest measured [10] (arm + fingers) and its measurement time [s]; stale/NaN raise."""
    m = node.measured(ctx.side)
    check_fresh(None if m is None else m[2], cfg.joint_state_max_age_s)
    q = check_finite("measured joint state", np.concatenate([m[0], m[1]]))
    return q, m[4]


def _wait_for_rest(node, ctx, cfg, deadline: float) -> np.ndarray:
    """A measurement after which the arm moved less than start_tolerance per
    start_check_window (drift scaled to the real time between the two samples); raises
    StartStateMismatch after the monotonic `deadline`."""
    q0, t0 = _fresh(node, ctx, cfg)
    while True:
        _check_interrupt(ctx)
        time.sleep(cfg.start_check_window_s)
        q1, t1 = _fresh(node, ctx, cfg)
        if t1 - t0 < 0.5 * cfg.start_check_window_s:
            continue  # no new sample yet (slow publisher): the staleness check guards this
        drift = float(np.abs(q1 - q0).max()) * cfg.start_check_window_s / (t1 - t0)
        if drift <= cfg.start_tolerance:
            return q1
        if time.monotonic() > deadline:
            raise StartStateMismatch(
                f"the {ctx.side} arm is moving ({drift:.4f} rad per "
                f"{cfg.start_check_window_s} s > start tolerance {cfg.start_tolerance} rad) "
                f"and did not settle within {cfg.start_settle_timeout_s} s", drift=drift)
        q0, t0 = q1, t1


def _goal_settings(goal, cfg: ExecutionConfig) -> tuple[float, float]:
    speed = float(goal.speed_scale) or cfg.default_speed_scale
    hold = float(goal.hold_time_sec) or cfg.default_hold_time_s
    if not (np.isfinite(speed) and 0.0 < speed <= 1.0):
        raise InvalidInput(f"speed_scale must be in (0, 1], got {goal.speed_scale}")
    if not (np.isfinite(hold) and 0.0 <= hold <= cfg.max_hold_time_s):
        raise InvalidInput(f"hold_time_sec must be in [0, {cfg.max_hold_time_s}], got "
                           f"{goal.hold_time_sec}")
    return speed, hold


def _targets(ctx: GoalContext, goal, spec: ArmSpec, cfg: ExecutionConfig, checker=None,
             log=None) -> dict:
    """Validated phase targets [10] (arm + 3 fingers) of the goal. With a scene checker,
    approach and retreat offsets are shortened where their configuration is not clear
    (plan.phase_targets); the approach keeps the transit's clearance too, so a transit
    can reach it."""
    params = PlanParams(cfg.approach_distance, cfg.retreat_distance, cfg.arm_stiffness,
                        cfg.finger_stiffness, cfg.max_squeeze_offset,
                        arm_margin=cfg.arm_limit_margin, gripper_margin=cfg.gripper_limit_margin)
    approach_clear = retreat_clear = None
    if checker is not None:
        approach_clear = lambda q: not checker.collisions(q, cfg.transit_clearance)  # noqa: E731
        retreat_clear = lambda q: not checker.collisions(q)  # noqa: E731
    targets = phase_targets(ctx.side, contact_input_from_msg(goal.contacts), params,
                            approach_clear, retreat_clear)
    if log is not None and (targets.approach_distance < cfg.approach_distance
                            or targets.retreat_distance < cfg.retreat_distance):
        log(f"{ctx.side}: scene in the way of the nominal offsets: approach "
            f"{targets.approach_distance * 1e3:.0f} mm, retreat "
            f"{targets.retreat_distance * 1e3:.0f} mm from the contacts")
    names, lo, hi, *_ = _vectors(spec, cfg)
    full = {p: np.concatenate(spec.model_to_groups(getattr(targets, p)))
            for p in ("approach", "contact", "squeeze", "retreat")}
    check_limits("phase targets", names, np.array(list(full.values())), lo, hi, 0.0)
    return full


def _plan(start, full, speed, hold, spec, cfg, via=()):
    """Trajectory from the measured `start` (through the transit waypoints `via`, part of
    the approach) through the phases, sampled and checked."""
    names, lo, hi, vel, acc, _ = _vectors(spec, cfg)
    traj = plan_waypoints(start, [*(("approach", q, 0.0) for q in via),
                                  ("approach", full["approach"], 0.0),
                                  ("contact", full["contact"], 0.0),
                                  ("squeeze", full["squeeze"], 0.0),
                                  ("hold", full["squeeze"], hold),
                                  ("retreat", full["retreat"], 0.0)], vel, acc, speed)
    samples = sample_trajectory(traj, cfg.point_period_s)
    # A start already inside the margin band may move out of it, never deeper in.
    check_limits("trajectory", names, samples[1], np.minimum(lo, start),
                 np.maximum(hi, start), 0.0)
    check_velocities("trajectory", names, samples[2], vel * speed)
    return traj, samples


def _check_scene(checker, spec, traj, samples) -> None:
    """Approach and retreat against the scene (scene_check.PathChecker; None: no scene).
    SceneCollision refuses the goal before anything is published."""
    if checker is None:
        return
    times, q = samples[0], samples[1]
    for phase, t0, t1 in (("approach", 0.0, traj.phase_end("approach")),
                          ("retreat", traj.phase_end("hold"), traj.duration)):
        pick = (times >= t0 - 1e-9) & (times <= t1 + 1e-9)
        path = np.array([spec.groups_to_model(p[:7], p[7:]) for p in q[pick]])
        if len(path):
            checker.check_path(phase, path)


def _plan_clear_of_scene(checker, start, full, speed, hold, spec, cfg):
    """_plan, and when its straight approach from `start` passes through the scene, the
    approach through a collision-free transit (transit.py: OMPL RRT-Connect, states
    cfg.transit_clearance clearer than the check) instead; the result is checked against
    the scene either way (SceneCollision refuses the goal)."""
    traj, samples = _plan(start, full, speed, hold, spec, cfg)
    if checker is None:
        return traj, samples
    try:
        _check_scene(checker, spec, traj, samples)
        return traj, samples
    except SceneCollision as exc:
        if exc.details.get("phase") != "approach":
            raise
        straight = exc
    _, lo, hi, *_ = _vectors(spec, cfg)
    try:
        path = plan_transit(
            lambda q: not checker.collisions(spec.groups_to_model(q[:7], q[7:]),
                                             cfg.transit_clearance),
            start, full["approach"], np.minimum(lo, start), np.maximum(hi, start),
            TransitConfig(max_checks=int(cfg.transit_max_checks),
                          time_limit_sec=cfg.transit_time_limit_s))
    except SceneCollision as exc:
        raise SceneCollision(f"{straight}; {exc}", **straight.details) from exc
    traj, samples = _plan(start, full, speed, hold, spec, cfg, via=path[1:-1])
    _check_scene(checker, spec, traj, samples)
    return traj, samples


def _plan_and_publish(node, ctx, goal, spec, cfg):
    """Rest check -> plan -> start check -> publish. A start check that fails while the
    arm is still settling (e.g. onto the hold of a pre-empted goal) is retried until
    start_settle_timeout_s, then refused. Returns (trajectory, t0, squeeze band)."""
    speed, hold = _goal_settings(goal, cfg)
    checker = node.scene_checker(ctx.side)  # the scene at goal time (None: unchecked)
    full = _targets(ctx, goal, spec, cfg, checker, node.get_logger().info)
    deadline = time.monotonic() + cfg.start_settle_timeout_s
    while True:
        start = _wait_for_rest(node, ctx, cfg, deadline)
        traj, samples = _plan_clear_of_scene(checker, start, full, speed, hold, spec, cfg)
        try:
            t0 = _publish(node, ctx, spec, cfg, samples, start)
            return traj, t0, np.abs(full["squeeze"] - full["contact"])
        except StartStateMismatch:
            if time.monotonic() > deadline:
                raise


def _publish(node, ctx, spec, cfg, samples, start) -> float:
    """Final start check, then the arm + gripper trajectories; returns t0 [s]."""
    names = spec.arm.joint_names + spec.gripper.joint_names
    q_now, _ = _fresh(node, ctx, cfg)
    check_start(names, start, q_now, cfg.start_tolerance)
    times, q, qd, qdd = samples
    t0 = node.now() + cfg.start_delay_s
    sec = int(t0)
    stamp = Time(sec=sec, nanosec=int(round((t0 - sec) * 1e9)) % 1_000_000_000)
    msgs = {spec.arm.command_topic: trajectory_msg(spec.arm.joint_names, times, q[:, :7],
                                                   qd[:, :7], qdd[:, :7], stamp),
            spec.gripper.command_topic: trajectory_msg(spec.gripper.joint_names, times,
                                                       q[:, 7:], qd[:, 7:], qdd[:, 7:], stamp)}
    if not node.publish_if_active(ctx, msgs):
        _check_interrupt(ctx)
    return t0


def _monitor(node, ctx, spec, cfg, traj, t0, band, feedback_cls) -> None:
    names, *_, tol = _vectors(spec, cfg)
    monitor = TrackingMonitor(tuple(names), tol)
    end = traj.sample(traj.duration)[0]
    period, next_feedback = 1.0 / cfg.monitor_rate_hz, 0.0
    while True:
        _check_interrupt(ctx)
        q, t_meas = _fresh(node, ctx, cfg)
        t = t_meas - t0
        ctx.phase = traj.phase_at(max(t, 0.0))
        try:
            err = monitor.update(traj.sample(max(t, 0.0))[0], q,
                                 band if ctx.phase in SQUEEZED else None)
        finally:
            ctx.max_error = monitor.max_error
        if time.monotonic() >= next_feedback:
            next_feedback = time.monotonic() + 0.1
            ctx.handle.publish_feedback(feedback_cls(
                phase=ctx.phase, progress=float(np.clip(t / traj.duration, 0.0, 1.0)),
                tracking_error=err))
        if t >= traj.duration:
            final = float(np.abs(q - end).max())
            if final <= cfg.goal_tolerance:
                return
            if t > traj.duration + cfg.goal_time_tolerance_s:
                raise TrackingError(f"final error {final:.4f} rad > goal tolerance "
                                    f"{cfg.goal_tolerance} rad after "
                                    f"{cfg.goal_time_tolerance_s} s", error=final)
        time.sleep(period)


def run_goal(node, handle, result, feedback_cls):
    goal = handle.request
    side, cfg = str(goal.arm), node.config
    ctx = GoalContext(handle, side)
    published = False
    try:
        if side not in SIDES:
            raise InvalidInput(f"unknown arm '{goal.arm}' (expected 'right' or 'left')")
        old = node.register(ctx)
        if old is not None and not old.done.wait(cfg.preempt_timeout_s):
            raise Timeout(f"the pre-empted {side} goal did not end in {cfg.preempt_timeout_s} s")
        spec = node.specs[side]
        traj, t0, band = _plan_and_publish(node, ctx, goal, spec, cfg)
        published, ctx.traj, ctx.t0 = True, traj, t0
        ctx.phase = "approach"
        _monitor(node, ctx, spec, cfg, traj, t0, band, feedback_cls)
        result.error_code, result.error_message = ERROR_CODES["SUCCESS"], ""
        handle.succeed()
    except Exception as exc:  # every failure ends as a result code, never a dead thread
        if not isinstance(exc, UniContactError):
            node.get_logger().error(f"execute_contacts: {traceback.format_exc()}")
        code = exc.code if isinstance(exc, UniContactError) else ERROR_CODES["INTERNAL_ERROR"]
        if published and code != ERROR_CODES["STOPPED"]:
            # Hold at the measurement; with none to trust (stale, NaN), at the set point
            # commanded for now.
            if code == ERROR_CODES["ROBOT_STATE_STALE"] or not node.publish_hold(side):
                node.publish_hold(side, ctx.setpoint(node.now()))
        result.error_code, result.error_message = code, str(exc) or type(exc).__name__
        result.failed_phase = ctx.phase
        if code == ERROR_CODES["CANCELED"]:
            handle.canceled()
        else:
            handle.abort()
        node.get_logger().warning(f"{side} goal ended: {result.error_message} "
                                  f"(code {code}, phase {ctx.phase})")
    finally:
        if side in SIDES:
            node.unregister(ctx)
    result.max_tracking_error = float(ctx.max_error)
    return result
