"""SynthesizeContacts requests without the node: parsing, MOVO frames and arms, answers.

ROS-free apart from the message instances handed in. The node (synthesis_node.py) only
wires topics and services; `handle_request` does the work for both modes through a
`solve(task, robot, locked_joints) -> result JSON` callable (in-process pipeline or the
distributed stage services).

MOVO (`movo`, `movo_right`, `movo_left`): the cloud is expressed in base_link with the
head chain (scene.camera_pose_in_base) at the latest /joint_states values of linear_joint,
pan_joint, tilt_joint (older than `max_joint_age_s` or never received -> ROBOT_STATE_STALE;
a frame that is neither base_link nor a Kinect optical frame -> WRONG_FRAME); the arm model
locks those joints at the measured values (quantised, so a cached model is reused). `movo`
tries both arms, the one on the object's side first, and answers with the first that
succeeds; reachable_arms lists every arm that succeeded. The answer is expressed in the
request cloud's frame again (header frame = cloud frame).

Bounds and deadline (issue #23): `admit_request` checks what sizes the work (K against
limits.MAX_CONTACTS and the robot's contact frames, the cloud's declared points and data
bytes, timeout_sec) before anything is decoded, so the node refuses an absurd request at
once; `run_request` then parses and solves under the request's Deadline (task.deadline,
set from timeout_sec at arrival) and never raises. `timeout_result` / `busy_result` are
the answers the node gives when the deadline passes first or its queue is full.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from unicontact_perception.deadline import Deadline
from unicontact_perception.errors import (ERROR_CODES, InvalidInput, RobotStateStale, Timeout,
                                          UniContactError, WrongFrame, code_of)
from unicontact_perception.limits import check_cloud_size, check_contacts
from unicontact_perception.scene import BASE_FRAME, IR_FRAMES, RGB_FRAMES, camera_pose_in_base

from ..ik.object_sdf import scene_obstacles, transform_scene
from ..pipeline import STAGES, failure_result
from ..robots.catalog import bundled_specs
from ..ros_conversions import (fill_contact_set, request_max_normal_force, request_object_cloud,
                               request_wrench_and_mu, scene_from_msg, transform_cloud,
                               transform_result, wrench_array, xyz)

MOVO_ARMS = {"movo": ("movo_right", "movo_left"), "movo_right": ("movo_right",),
             "movo_left": ("movo_left",)}
HEAD_JOINTS = ("linear_joint", "pan_joint", "tilt_joint")
STAGE_NAMES = (*STAGES, "total")


@dataclass(frozen=True)
class SynthesisTask:
    """One validated request. wrench [6] about cloud.com, cloud frame; budget [s]."""

    cloud: object            # ObjectCloud in the request frame
    wrench: np.ndarray
    robot: str
    num_contacts: int
    mu: float
    seed: int
    init: str                # "" = node default
    contact_frames: tuple[str, ...]
    budget_s: float
    frame: str
    stamp: object = None
    deadline: Deadline | None = None  # when the answer is due (None: budget_s from now)
    # the scene (cloud frame): support plane (a, b, c, d) or empty, clutter points [M, 3]
    support_plane: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scene_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    support_outline: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    max_normal_force: float | None = None  # [N] per contact; None: the refinement's default

    def obstacles(self, clearance: float):
        """object_sdf.Obstacles of the scene (None when there is none), `clearance` [m]."""
        return scene_obstacles(self.support_plane, self.scene_points, self.cloud.com,
                               clearance, self.support_outline)


_bundled_specs = functools.lru_cache(maxsize=1)(bundled_specs)
MAX_TIMEOUT_S = 600.0  # timeout_sec above this is refused (every wait must end)


def _robot_frames(robot: str, contact_frames) -> int | None:
    """How many contact frames the robot has, when known without building it."""
    if contact_frames:
        return len(contact_frames)
    specs = _bundled_specs()
    arms = MOVO_ARMS.get(robot, (robot,))
    counts = [len(specs[a].contact_frames) for a in arms
              if a in specs and specs[a].contact_frames]
    return min(counts) if len(counts) == len(arms) else None


def admit_request(req, default_budget_s: float) -> float:
    """The request's time budget [s], after the checks that need no decoding (limits.py
    bounds on K and the cloud's size, timeout_sec); InvalidInput naming the limit."""
    robot = str(req.robot).strip()
    if not robot:
        raise InvalidInput("robot is empty (a bundled robot name, e.g. kinova_kg3 or movo_right)")
    frames = [str(f) for f in req.contact_frames if str(f)]
    check_contacts(int(req.num_contacts), _robot_frames(robot, frames))
    for cloud in (req.cloud, req.obstacles):
        check_cloud_size(int(cloud.height), int(cloud.width), len(cloud.data))
    budget = float(req.timeout_sec)
    if not math.isfinite(budget) or budget < 0:
        raise InvalidInput(f"timeout_sec must be >= 0 (0 = default), got {budget}")
    if budget > MAX_TIMEOUT_S:
        raise InvalidInput(f"timeout_sec = {budget} exceeds the limit MAX_TIMEOUT_S = "
                           f"{MAX_TIMEOUT_S}", limit="MAX_TIMEOUT_S", value=budget,
                           maximum=MAX_TIMEOUT_S)
    return budget if budget > 0 else float(default_budget_s)


def parse_request(req, default_budget_s: float, default_mu: float = 0.5,
                  deadline: Deadline | None = None) -> SynthesisTask:
    """Validate a SynthesizeContacts request (InvalidInput / WrongFrame on bad input)."""
    admit_request(req, default_budget_s)
    robot = str(req.robot).strip()
    K = int(req.num_contacts)
    frame = str(req.cloud.header.frame_id)
    wrench_frame = str(req.target_wrench.header.frame_id)
    if wrench_frame and wrench_frame != frame:
        raise WrongFrame(f"target_wrench is in frame '{wrench_frame}' but the cloud in "
                         f"'{frame}'; express both in the cloud frame", wrench_frame=wrench_frame,
                         cloud_frame=frame)
    w, mu = request_wrench_and_mu(req.target_wrench.wrench, req.friction_coefficient,
                                  default_mu)
    budget = float(req.timeout_sec)
    if not math.isfinite(budget) or budget < 0:
        raise InvalidInput(f"timeout_sec must be >= 0 (0 = default), got {budget}")
    com = xyz(req.center_of_mass)
    if not req.use_cloud_centroid and not np.all(np.isfinite(com)):
        raise InvalidInput(f"center_of_mass must be finite, got {com.tolist()}")
    init = str(req.init).strip()
    cloud = request_object_cloud(req.cloud, com=com, use_centroid=bool(req.use_cloud_centroid),
                                 frame=frame)
    plane, points, outline = _scene(req, frame)
    scene_obstacles(plane, points, cloud.com, outline=outline)  # validated before any work
    f_max = request_max_normal_force(req.max_normal_force)
    return SynthesisTask(cloud=cloud, wrench=w, robot=robot, num_contacts=K,
                         mu=mu, seed=int(req.seed), init=init,
                         contact_frames=tuple(str(f) for f in req.contact_frames if str(f)),
                         budget_s=budget if budget > 0 else default_budget_s, frame=frame,
                         stamp=req.cloud.header.stamp, deadline=deadline,
                         support_plane=plane, scene_points=points, support_outline=outline,
                         max_normal_force=f_max)


def _scene(req, frame: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(support plane [4] or empty, scene points [M, 3], support outline [P, 3]) of a
    request, in the cloud frame (WrongFrame for obstacles in another)."""
    obstacles = req.obstacles
    other = str(obstacles.header.frame_id)
    if int(obstacles.width) * int(obstacles.height) and other and other != frame:
        raise WrongFrame(f"obstacles are in frame '{other}' but the cloud in '{frame}'; "
                         "express both in the cloud frame", obstacles_frame=other,
                         cloud_frame=frame)
    return scene_from_msg(req)


@dataclass
class JointStateCache:
    """Latest value and arrival time (monotonic [s]) of every joint heard on /joint_states."""

    values: dict[str, tuple[float, float]] = field(default_factory=dict)
    messages: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def update(self, names, positions) -> None:
        now = time.monotonic()
        with self._lock:
            self.messages += 1
            for name, value in zip(names, positions):
                if math.isfinite(value):
                    self.values[str(name)] = (float(value), now)

    def fresh(self, names, max_age_s: float) -> dict[str, float]:
        """{name: value} of `names`; RobotStateStale if one is missing or too old."""
        now = time.monotonic()
        with self._lock:
            out, stale = {}, []
            for name in names:
                entry = self.values.get(name)
                if entry is None or now - entry[1] > max_age_s:
                    stale.append(f"{name} ({'never received' if entry is None else f'{now - entry[1]:.2f} s old'})")
                else:
                    out[name] = entry[0]
        if stale:
            raise RobotStateStale(f"/joint_states too old or missing (limit {max_age_s} s): "
                                  + ", ".join(stale), joints=stale)
        return out

    def age(self, name: str) -> float:
        with self._lock:
            entry = self.values.get(name)
        return math.inf if entry is None else time.monotonic() - entry[1]


def movo_pose(frame: str, joints: JointStateCache, max_age_s: float, quantum: tuple[float, float]
              ) -> tuple[np.ndarray, dict[str, float]]:
    """(T = pose of the cloud frame in base_link [4x4], locked joint values of the model)."""
    if frame not in (BASE_FRAME, *RGB_FRAMES, *IR_FRAMES):
        raise WrongFrame(f"MOVO requests need the cloud in {BASE_FRAME} or a Kinect optical "
                         f"frame {RGB_FRAMES + IR_FRAMES}, got '{frame}'", frame=frame)
    head = joints.fresh(HEAD_JOINTS, max_age_s)
    T = np.eye(4) if frame == BASE_FRAME else camera_pose_in_base(
        frame, torso=head["linear_joint"], pan=head["pan_joint"], tilt=head["tilt_joint"])
    q_torso, q_head = quantum
    locked = {"linear_joint": round(round(head["linear_joint"] / q_torso) * q_torso, 6),
              "pan_joint": round(round(head["pan_joint"] / q_head) * q_head, 6),
              "tilt_joint": round(round(head["tilt_joint"] / q_head) * q_head, 6)}
    return T, locked


def _arm_order(arms: tuple[str, ...], com_base: np.ndarray) -> tuple[str, ...]:
    """The arm on the object's side first (base_link +y is MOVO's left)."""
    if len(arms) < 2:
        return arms
    return tuple(sorted(arms, key=lambda a: (a == "movo_left") == (com_base[1] < 0)))


def solve_task(task: SynthesisTask, solve, joints: JointStateCache | None = None,
               max_joint_age_s: float = 0.5, quantum=(0.001, 0.05)
               ) -> tuple[dict, list[str]]:
    """(result JSON in the request frame, reachable arms). `solve(task, robot, locked)`
    runs one robot on task.cloud / task.wrench (expressed in the robot's world frame)."""
    arms = MOVO_ARMS.get(task.robot)
    if arms is None:
        return solve(task, task.robot, None), []
    T, locked = movo_pose(task.frame, joints or JointStateCache(), max_joint_age_s, quantum)
    R = T[:3, :3]
    plane, points, outline = transform_scene(task.support_plane, task.scene_points, T,
                                             task.support_outline)
    base_task = SynthesisTask(**{**task.__dict__,
                                 "cloud": transform_cloud(task.cloud, T, BASE_FRAME),
                                 "wrench": np.concatenate([R @ task.wrench[:3], R @ task.wrench[3:]]),
                                 "support_plane": plane, "scene_points": points,
                                 "support_outline": outline})
    results = {}
    for arm in _arm_order(arms, base_task.cloud.com):
        if results and any(r["success"] for r in results.values()) and \
                task.deadline is not None and task.deadline.expired():
            break  # the deadline passed after an arm succeeded: answer with it
        try:
            results[arm] = solve(base_task, arm, locked)
        except Timeout:
            if not any(r["success"] for r in results.values()):
                raise
            break
    reachable = [a for a, r in results.items() if r["success"]]
    chosen = results[reachable[0]] if reachable else next(iter(results.values()))
    return transform_result(chosen, np.linalg.inv(T)), reachable


def fill_response(response, result: dict, frame: str, stamp=None, reachable=()):
    """SynthesizeContacts.Response from a result object (interfaces.md §2) in `frame`."""
    response.error_code = code_of(result["status"]) if not result["success"] else ERROR_CODES["SUCCESS"]
    response.error_message = str(result.get("message", ""))
    response.failed_stage = str(result.get("failed_stage", ""))
    fill_contact_set(response.solution, result, frame)
    if stamp is not None:
        response.solution.header.stamp = stamp
    timing = result.get("timing_ms", {})
    response.stage_names = list(STAGE_NAMES)
    response.stage_times_ms = [float(timing.get(k, 0.0)) for k in STAGE_NAMES]
    response.reachable_arms = list(reachable)
    response.attempts = min(int(result.get("attempts", 0)), 65535)
    return response


@dataclass(frozen=True)
class Answer:
    """What a request is answered with: result JSON, reachable arms, frame, stamp."""

    result: dict
    reachable: tuple[str, ...] = ()
    frame: str = ""
    stamp: object = None

    def fill(self, response):
        return fill_response(response, self.result, self.frame, self.stamp, self.reachable)


def _wrench_or_none(req):
    try:
        return wrench_array(req.target_wrench.wrench)
    except Exception:  # noqa: BLE001 - only for the echo in an error answer
        return None


def error_answer(req, exc: BaseException, start: float, stage: str | None = None) -> Answer:
    """The answer of a request that failed with `exc` (start: time.perf_counter())."""
    result = failure_result(exc, str(req.robot), _wrench_or_none(req)).to_json()
    if isinstance(exc, RobotStateStale):
        result["failed_stage"] = "robot_state"
    elif stage is not None:
        result["failed_stage"] = stage
    elif isinstance(exc, Timeout):
        result["failed_stage"] = str(exc.details.get("stage", "")) or "synthesis"
    result["timing_ms"]["total"] = (time.perf_counter() - start) * 1e3
    return Answer(result, (), str(req.cloud.header.frame_id), req.cloud.header.stamp)


def run_request(req, solve, deadline: Deadline, *, default_budget_s: float, joints=None,
                max_joint_age_s: float = 0.5, quantum=(0.001, 0.05), logger=None,
                start: float | None = None) -> Answer:
    """Parse and solve one request under `deadline`: never raises (bad input, a stage
    failure, the deadline -> error code, message, failed_stage)."""
    start = time.perf_counter() if start is None else start
    try:
        task = parse_request(req, default_budget_s, deadline=deadline)
        result, reachable = solve_task(task, solve, joints, max_joint_age_s, quantum)
    except Exception as exc:  # noqa: BLE001 - every failure becomes an answer
        if logger is not None and not isinstance(exc, UniContactError):
            logger.error(f"unexpected {type(exc).__name__}: {exc}")
        return error_answer(req, exc, start)
    return Answer(result, tuple(reachable), task.frame, task.stamp)


def timeout_result(req, budget_s: float, stage: str, waited_s: float) -> Answer:
    """The answer when a request's deadline passes before its work answers."""
    exc = Timeout(f"no answer within the time budget of {budget_s:g} s (answered after "
                  f"{waited_s:.2f} s; the request was in stage '{stage}')", stage=stage)
    return error_answer(req, exc, time.perf_counter() - waited_s, stage=stage)


def busy_result(req, capacity: int, retry_after_s: float) -> Answer:
    """The answer when the request queue is full: BUSY with a retry hint."""
    from unicontact_perception.errors import Busy

    exc = Busy(f"the request queue is full ({capacity} requests in progress or waiting); "
               f"retry in about {retry_after_s:.1f} s", retry_after_s=retry_after_s)
    return error_answer(req, exc, time.perf_counter(), stage="queue")


def handle_request(req, response, solve, *, default_budget_s: float, joints=None,
                   max_joint_age_s: float = 0.5, quantum=(0.001, 0.05), logger=None):
    """Answer one request in this thread (no queue): (response, result JSON)."""
    try:
        deadline = Deadline.after(admit_request(req, default_budget_s))
    except Exception:  # noqa: BLE001 - run_request answers it
        deadline = Deadline.after(default_budget_s)
    answer = run_request(req, solve, deadline, default_budget_s=default_budget_s,
                         joints=joints, max_joint_age_s=max_joint_age_s, quantum=quantum,
                         logger=logger)
    return answer.fill(response), answer.result
