"""One task request against the live graph, as a task planner makes it (replay.py's client).

segment (/unicontact/segment_object: the newest frame, the task's target point) ->
synthesize (/unicontact/synthesize_contacts: the object cloud with its normals and centre
of mass, the task's wrench in the object's frame) -> optionally execute
(/unicontact/execute_contacts on the chosen arm). Every wait has a timeout; a failure ends
the task with the failing stage's error code (ErrorCode constants) and message.
"""

from __future__ import annotations

import time

import numpy as np

from .outcome import TaskOutcome
from .ros_helpers import wait_future

SERVICE_UNAVAILABLE, TIMED_OUT, WRONG_FRAME, SENSOR_STALE, BUSY = -17, -5, -16, -7, -18
# NO_IK_SOLUTION, OPTIMIZATION_FAILED, TIMED_OUT: another seed may succeed; not bad input.
RETRY_CODES = (-3, -4, -5)


def _client(player, srv_type, name: str):
    cache = player.__dict__.setdefault("_clients", {})
    if name not in cache:
        cache[name] = player.node.create_client(srv_type, name)
    return cache[name]


def _call(player, srv_type, name: str, request, timeout_s: float):
    """(response | None, error_code, message)."""
    client = _client(player, srv_type, name)
    if not client.wait_for_service(timeout_sec=player.opt.service_wait_s):
        return None, SERVICE_UNAVAILABLE, f"{name} not available after {player.opt.service_wait_s} s"
    response = wait_future(client.call_async(request), timeout_s)
    if response is None:
        return None, TIMED_OUT, f"{name} did not answer within {timeout_s} s"
    return response, 1, ""


def _waiting(res) -> bool:
    """The node is not ready for this request yet: its pipeline is being built (TIMED_OUT
    in stage setup, issue #23: a request waits for a build at most until its deadline),
    another request holds it (stage queue), or its queue is full (BUSY)."""
    return res.error_code == BUSY or (res.error_code == TIMED_OUT
                                      and res.failed_stage in ("setup", "queue"))


def _synthesize(player, request, timeout_s: float, log):
    """SynthesizeContacts, asked again while the node is not ready (_waiting), for at
    most timeout_s [s] in all: (response | None, error_code, message)."""
    from unicontact_msgs.srv import SynthesizeContacts

    from .outcome import SYNTH_SRV

    deadline = time.monotonic() + timeout_s
    while True:
        res, code, msg = _call(player, SynthesizeContacts, SYNTH_SRV, request,
                               max(1.0, deadline - time.monotonic()))
        if res is None or not _waiting(res) or time.monotonic() > deadline:
            return res, code, msg
        log(f"[replay]   synthesis not ready ({res.failed_stage}): {res.error_message}; "
            "asking again")
        if res.error_code == BUSY:
            time.sleep(1.0)  # the retry hint's order of magnitude; bounded by the deadline


def _fail(out, stage: str, code: int, message: str, log):
    out.stage, out.error_code, out.message = stage, int(code), message
    log(f"[replay] task {out.id}: {stage} failed ({code}): {message}")
    return out


def _segment(player, task, out, log, cloud=None):
    """SegmentObject for the task (the newest frame, or `cloud`): the object message, or
    None with `out` failed."""
    from unicontact_msgs.srv import SegmentObject

    from .outcome import OBJECT_OUT, SEGMENT_SRV

    seg = SegmentObject.Request()
    if cloud is not None:
        seg.cloud = cloud
    if task.target_point is not None:
        seg.use_target_point = True
        seg.target_point.x, seg.target_point.y, seg.target_point.z = task.target_point
    t0 = time.monotonic()
    for _ in range(4):  # SENSOR_STALE right after playback: a big frame may still be in flight
        res, code, msg = _call(player, SegmentObject, SEGMENT_SRV, seg,
                               player.opt.segment_timeout_s)
        if res is None or res.error_code != SENSOR_STALE:
            break
        time.sleep(0.5)
    out.segment_ms = (time.monotonic() - t0) * 1e3
    if res is None:
        _fail(out, "segmentation", code, msg, log)
        return None
    if res.error_code != 1:
        _fail(out, "segmentation", res.error_code, res.error_message, log)
        return None
    obj = res.object
    player._record(OBJECT_OUT, obj)
    out.object_points = int(obj.cloud.width * obj.cloud.height)
    out.num_regions = len(obj.regions)
    log(f"[replay]   segmentation: {out.object_points} points, {out.num_regions} regions, "
        f"{out.segment_ms:.0f} ms (round trip)")
    return obj


def _last_camera_frame(player):
    """The last camera cloud the player published (a PointCloud2), None if none."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    from .scene_bag import CLOUD_TOPIC

    m = player.last_played.get(CLOUD_TOPIC)
    return None if m is None else deserialize_message(bytes(m.data), PointCloud2)


def _synthesis_request(task, obj):
    from unicontact_msgs.srv import SynthesizeContacts

    req = SynthesizeContacts.Request()
    req.cloud = obj.cloud
    req.target_wrench.header = obj.header
    w = [float(v) for v in task.wrench]
    f, m = req.target_wrench.wrench.force, req.target_wrench.wrench.torque
    f.x, f.y, f.z, m.x, m.y, m.z = w
    req.center_of_mass = obj.center_of_mass
    req.robot, req.num_contacts = task.robot, int(task.contacts)
    req.friction_coefficient, req.init = float(task.mu), task.init
    req.max_normal_force = float(task.max_normal_force)
    if task.plan_with_scene:  # the planner keeps clear of what execution checks
        req.support_plane, req.obstacles = list(obj.support_plane), obj.obstacles
        req.support_outline = list(obj.support_outline)
    return req


def run_task(player, task):
    log, opt = player.opt.log, player.opt
    out = TaskOutcome(id=task.id)
    log(f"[replay] task {task.id}: robot {task.robot}, K={task.contacts}, wrench "
        f"{np.round(task.wrench, 3).tolist()} in {task.frame}")
    obj = _segment(player, task, out, log)
    if obj is None:
        return out
    if task.frame != obj.header.frame_id:
        return _fail(out, "request", WRONG_FRAME, f"task wrench frame '{task.frame}' is not "
                     f"the object frame '{obj.header.frame_id}'", log)
    req = _synthesis_request(task, obj)
    execute = task.execute if opt.execute is None else opt.execute
    for attempt in range(task.attempts):
        req.seed = int(task.seed) + attempt
        out.attempts = attempt + 1
        t0 = time.monotonic()
        res, code, msg = _synthesize(player, req, opt.synth_timeout_s, log)
        if res is None:
            return _fail(out, "synthesis", code, msg, log)
        out.stage_times_ms = dict(zip(res.stage_names, [float(v) for v in res.stage_times_ms]))
        out.reachable_arms = list(res.reachable_arms)
        if res.error_code != 1:
            if res.error_code in RETRY_CODES and attempt + 1 < task.attempts:
                log(f"[replay]   synthesis attempt {attempt + 1} (seed {req.seed}): "
                    f"{res.failed_stage} failed ({res.error_code}): {res.error_message}")
                continue
            return _fail(out, res.failed_stage or "synthesis", res.error_code,
                         res.error_message, log)
        _report_solution(player, task, res, out, req.seed, (time.monotonic() - t0) * 1e3, log)
        if not execute:
            break
        _execute(player, res.solution, out, log)
        if out.execute_code == SENSOR_STALE and out.execute_phase == "validate":
            # the scene aged while planning: look at the last frame again (the controller
            # checks the plan against what that segmentation publishes), execute once more
            log("[replay]   the controller's scene is stale; segmenting the last camera "
                "frame again")
            if _segment(player, task, out, log, _last_camera_frame(player)) is None:
                return out
            _execute(player, res.solution, out, log)
        # A plan the controller refuses before moving (e.g. a squeeze beyond its limit) is
        # re-planned with the next seed, as a task planner would; anything later is final.
        if out.execute_code == 1 or out.execute_phase != "validate" or attempt + 1 == task.attempts:
            break
        log(f"[replay]   plan refused by the controller; planning again (seed {req.seed + 1})")
    return out


def _report_solution(player, task, res, out, seed: int, round_trip_ms: float, log) -> None:
    from .outcome import SOLUTION_OUT

    sol = res.solution
    player._record(SOLUTION_OUT, sol)
    out.force_error, out.torque_error = float(sol.force_error), float(sol.torque_error)
    out.contacts = [{"link": c.link, "position": [c.position.x, c.position.y, c.position.z],
                     "force": [c.force.x, c.force.y, c.force.z]} for c in sol.contacts]
    # reachable_arms names robots (movo_right, movo_left); the action wants the side
    first = out.reachable_arms[0] if out.reachable_arms else task.robot
    out.arm = task.arm or ("left" if first.endswith("left") else "right")
    times = ", ".join(f"{k} {v:.0f}" for k, v in out.stage_times_ms.items())
    log(f"[replay]   synthesis: {round_trip_ms:.0f} ms round trip (seed {seed}); "
        f"stages [ms]: {times}")
    log(f"[replay]   arm: {out.arm} (reachable: {', '.join(out.reachable_arms) or '-'})")
    for c in out.contacts:
        log(f"[replay]   contact {c['link']}: p {np.round(c['position'], 3).tolist()} m, "
            f"f {np.round(c['force'], 2).tolist()} N")
    log(f"[replay]   residual: force {out.force_error:.2e} N, torque {out.torque_error:.2e} N m")


def _execute(player, solution, out, log) -> None:
    from rclpy.action import ActionClient
    from unicontact_msgs.action import ExecuteContacts

    from .outcome import EXECUTE_ACTION

    cache = player.__dict__.setdefault("_clients", {})
    if EXECUTE_ACTION not in cache:
        cache[EXECUTE_ACTION] = ActionClient(player.node, ExecuteContacts, EXECUTE_ACTION)
    client = cache[EXECUTE_ACTION]
    out.executed = True
    if not client.wait_for_server(timeout_sec=player.opt.service_wait_s):
        out.execute_code, out.execute_phase = SERVICE_UNAVAILABLE, "start"
        log(f"[replay]   execute: {EXECUTE_ACTION} not available")
        return
    goal = ExecuteContacts.Goal(contacts=solution, arm=out.arm)
    t0 = time.monotonic()
    # a busy graph may take seconds to answer the goal request (acceptance is immediate)
    handle = wait_future(client.send_goal_async(goal), player.opt.service_wait_s)
    if handle is None or not handle.accepted:
        out.execute_code, out.execute_phase = (TIMED_OUT if handle is None else -1), "start"
        log(f"[replay]   execute: goal {'timed out' if handle is None else 'rejected'}")
        return
    wrapped = wait_future(handle.get_result_async(), player.opt.execute_timeout_s)
    out.execute_s = time.monotonic() - t0
    if wrapped is None:
        out.execute_code, out.execute_phase = TIMED_OUT, "result"
        wait_future(handle.cancel_goal_async(), 5.0)
        log(f"[replay]   execute: no result within {player.opt.execute_timeout_s} s, canceled")
        return
    r = wrapped.result
    out.execute_code, out.execute_phase = int(r.error_code), r.failed_phase
    out.max_tracking_error = float(r.max_tracking_error)
    log(f"[replay]   execute on {out.arm} arm: code {r.error_code} {r.error_message or ''} "
        f"in {out.execute_s:.1f} s, max tracking error {r.max_tracking_error:.4f} rad")
