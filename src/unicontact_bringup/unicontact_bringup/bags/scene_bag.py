"""Scene bags: a table-top scene as MOVO records it, written as a rosbag2 mcap bag.

Topics (movo_facts.md §1.1, §1.2; interfaces.md §3):
  /movo_camera/point_cloud/points  sensor_msgs/msg/PointCloud2, organised (QHD 960x540 in
        movo_camera_color_optical_frame, or SD 512x424 in movo_camera_ir_optical_frame),
        fields x y z rgb at offsets 0 4 8 16, point_step 32 (depth_image_proc's layout),
        is_dense false, rendered by unicontact_perception.kinect_model (noise, flying
        pixels, NaN for no return); a short burst of `frames` frames at the camera rate;
  /joint_states  sensor_msgs/msg/JointState at 100 Hz: both arms, both grippers, torso
        (linear_joint, mid_body_joint = 0.5 x torso), head (pan_joint, tilt_joint); the
        head pose is the one the cloud was rendered from;
  /unicontact/task_request  std_msgs/msg/String, one JSON object per task (TaskRequest):
        what a task planner asked for: robot, K, wrench (in `frame`, default base_link,
        the frame segmented objects come in), target point for object selection, mu,
        seed, whether to execute. The keys follow the `unicontact synthesize --batch` task
        lines (interfaces.md §2); unknown keys are ignored.
A recorded robot bag needs only the first two topics; replay then takes tasks from the
command line.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from unicontact_perception import kinect_model as km

from .bagio import RELIABLE_QOS, SENSOR_QOS, BagWriter

CLOUD_TOPIC = "/movo_camera/point_cloud/points"
JOINT_STATES_TOPIC = "/joint_states"
TASK_TOPIC = "/unicontact/task_request"
# MoveIt "tuck_right_arm" pose (movo_facts.md §1.6; left = sign-flipped), fingers open
# [rad]: the arms' rest pose with the torso down. ("homed" assumes the torso at 0.35 m;
# with it down the right forearm sits 5 cm under a 0.72 m table's near edge.)
TUCKED_RIGHT = (-1.6, -1.5, 0.4, -2.7, 0.0, 0.5, -1.7)


@dataclass(frozen=True)
class TaskRequest:
    """One task: wrench [N, N m] the robot applies to the object, in `frame`, torque about
    the object's centroid; target_point [m] base_link picks the object (None: largest)."""

    id: str = "task"
    robot: str = "movo_right"
    contacts: int = 3
    wrench: tuple[float, ...] = (0.0, 0.0, 1.96133, 0.0, 0.0, 0.0)
    frame: str = "base_link"
    target_point: tuple[float, float, float] | None = None
    mu: float = 0.5
    seed: int = 0
    init: str = ""
    execute: bool = False
    arm: str = ""  # "" = the arm the planner chose / the robot's side
    attempts: int = 1  # synthesis tries with seeds seed, seed+1, ... (a planner's retry)
    max_normal_force: float = 0.0  # [N] most a contact may press; 0 = the planner's default
    # send the segmented scene (table, clutter) with the request: the plan keeps clear of
    # it (execution checks the motion against it either way)
    plan_with_scene: bool = False

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @staticmethod
    def from_json(text: str) -> "TaskRequest":
        """Parse and validate; raises ValueError with the reason."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"task request is not JSON: {exc}") from exc
        if not isinstance(data, dict):
            raise ValueError("task request must be a JSON object")
        known = {f.name for f in fields(TaskRequest)}
        task = TaskRequest(**{k: v for k, v in data.items() if k in known})
        w = np.asarray(task.wrench, dtype=float).reshape(-1)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ValueError(f"task wrench must be 6 finite numbers, got {task.wrench!r}")
        if not (isinstance(task.contacts, int) and 1 <= task.contacts <= 255):
            raise ValueError(f"task contacts must be an integer 1..255, got {task.contacts!r}")
        if not (isinstance(task.attempts, int) and 1 <= task.attempts <= 20):
            raise ValueError(f"task attempts must be an integer 1..20, got {task.attempts!r}")
        f_max = task.max_normal_force
        if not (isinstance(f_max, (int, float)) and np.isfinite(f_max) and f_max >= 0):
            raise ValueError(f"task max_normal_force must be >= 0 [N], got {f_max!r}")
        tp = task.target_point
        if tp is not None and (len(tp) != 3 or not np.all(np.isfinite(np.asarray(tp, float)))):
            raise ValueError(f"target_point must be 3 finite numbers, got {tp!r}")
        return replace(task, wrench=tuple(float(v) for v in w),
                       target_point=None if tp is None else tuple(float(v) for v in tp))


@dataclass(frozen=True)
class SceneBagSpec:
    scene: km.TableScene
    tasks: tuple[tuple[float, TaskRequest], ...] = ()  # (time [s] from start, task)
    resolution: str = "qhd"            # qhd | sd
    frames: int = 2                    # cloud frames in the burst
    frame_period_s: float = 1.0 / 30   # Kinect v2: 30 fps
    first_frame_s: float = 0.1
    duration_s: float = 0.5            # /joint_states run over [0, duration]
    joint_rate_hz: float = 100.0
    torso: float = 0.0                 # [m] linear_joint
    pan: float = 0.0                   # [rad]
    tilt: float = -0.6                 # [rad], < 0 looks down
    right_arm: tuple[float, ...] = TUCKED_RIGHT
    left_arm: tuple[float, ...] = tuple(-v for v in TUCKED_RIGHT)
    fingers: tuple[float, float] = (0.0, 0.0)  # right, left finger angle [rad]
    noise: km.NoiseModel = field(default_factory=km.NoiseModel)
    seed: int = 0
    start_ns: int = 1_760_000_000 * 10**9  # bag clock origin [ns since epoch]
    cloud_topic: str = CLOUD_TOPIC


def joint_state_names_positions(spec: SceneBagSpec) -> tuple[list[str], list[float]]:
    """Every MOVO joint /joint_states carries, in the sim driver's order."""
    from unicontact_control.arms import ARM_JOINT_SUFFIXES, BODY_JOINTS, FINGER_JOINT_SUFFIXES

    names, pos = [], []
    for side, arm, finger in (("right", spec.right_arm, spec.fingers[0]),
                              ("left", spec.left_arm, spec.fingers[1])):
        names += [f"{side}_{s}" for s in ARM_JOINT_SUFFIXES]
        pos += [float(v) for v in arm]
        names += [f"{side}_{s}" for s in FINGER_JOINT_SUFFIXES]
        pos += [float(finger)] * 3
    body = {"linear_joint": spec.torso, "mid_body_joint": 0.5 * spec.torso,
            "pan_joint": spec.pan, "tilt_joint": spec.tilt}
    names += list(BODY_JOINTS)
    pos += [float(body[j]) for j in BODY_JOINTS]
    return names, pos


def frame_to_cloud_msg(frame: km.KinectFrame, stamp_ns: int):
    """A KinectFrame as the sensor_msgs/PointCloud2 kinect2_bridge + depth_image_proc send."""
    from sensor_msgs.msg import PointCloud2

    from unicontact_perception.cloud_io import build_cloud
    from unicontact_perception.ros_conversions import fill_point_cloud2

    p = frame.points
    cloud = build_cloud({"x": p[..., 0], "y": p[..., 1], "z": p[..., 2],
                         "rgb": frame.rgb.view(np.float32)},
                        frame_id=frame.intrinsics.frame, point_step=32,
                        offsets={"x": 0, "y": 4, "z": 8, "rgb": 16})
    msg = fill_point_cloud2(PointCloud2(), cloud)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 10**9)
    return msg


def render_frames(spec: SceneBagSpec) -> list[km.KinectFrame]:
    intr = km.RESOLUTIONS[spec.resolution]
    pose = km.default_camera_pose(intr, spec.torso, spec.pan, spec.tilt)
    rng = np.random.default_rng(spec.seed)
    return [km.render(spec.scene, intr, pose, spec.noise, rng) for _ in range(spec.frames)]


def write_scene_bag(out: str | Path, spec: SceneBagSpec,
                    frames: Sequence[km.KinectFrame] | None = None) -> dict:
    """Render and write the bag; returns a summary (topics, counts, the scene)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    frames = list(frames) if frames is not None else render_frames(spec)
    names, positions = joint_state_names_positions(spec)
    events: list[tuple[int, int, str, object]] = []  # (t_ns, order, topic, msg)
    for i, frame in enumerate(frames):
        t = spec.start_ns + int(round((spec.first_frame_s + i * spec.frame_period_s) * 1e9))
        events.append((t, 1, spec.cloud_topic, frame))
    n_js = int(np.floor(spec.duration_s * spec.joint_rate_hz)) + 1
    for k in range(n_js):
        t = spec.start_ns + int(round(k / spec.joint_rate_hz * 1e9))
        events.append((t, 0, JOINT_STATES_TOPIC, None))
    for t_s, task in spec.tasks:
        events.append((spec.start_ns + int(round(t_s * 1e9)), 2, TASK_TOPIC, task))
    events.sort(key=lambda e: (e[0], e[1]))
    with BagWriter(out) as writer:
        writer.add_topic(JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState", [RELIABLE_QOS])
        writer.add_topic(spec.cloud_topic, "sensor_msgs/msg/PointCloud2", [SENSOR_QOS])
        if spec.tasks:
            writer.add_topic(TASK_TOPIC, "std_msgs/msg/String", [RELIABLE_QOS])
        for t, _, topic, payload in events:
            if topic == JOINT_STATES_TOPIC:
                msg = JointState(name=names, position=positions, velocity=[0.0] * len(names),
                                 effort=[0.0] * len(names))
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 10**9)
            elif topic == TASK_TOPIC:
                msg = String(data=payload.to_json())
            else:
                msg = frame_to_cloud_msg(payload, t)
            writer.write(topic, msg, t)
    return {"topics": {k: v.count for k, v in writer.topics.items()},
            "resolution": spec.resolution, "head": [spec.torso, spec.pan, spec.tilt],
            "items": [asdict(it) for it in spec.scene.items],
            "tasks": [asdict(t) for _, t in spec.tasks]}
