"""segmentation_node: Kinect cloud -> target object -> contact regions (paper §3.1).

Topics / services (interfaces.md §3; all remappable; relative names, so in the root
namespace these, under a namespace the same names below it; /diagnostics absolute):
  in   <cloud_topic> (default movo_camera/point_cloud/points) sensor_msgs/PointCloud2,
       SensorDataQoS depth 1; joint_states (pan_joint, tilt_joint, linear_joint)
  out  unicontact/object SegmentedObject, unicontact/markers MarkerArray (reliable,
       transient-local depth 1), /diagnostics
  srv  unicontact/segment_object SegmentObject (given cloud, or the newest frame)
The cloud subscription is SensorDataQoS (best effort, depth 1); cloud_reliability:
reliable subscribes reliable depth 1 for reliable publishers (a best-effort 8 MB QHD sample
is often lost whole over UDP loopback with Fast DDS defaults: one lost fragment drops it).
Newest frame only: the subscription callback just stores the message; a timer (continuous
mode, at most processing_rate_hz) or the service processes it, so a 30 Hz QHD stream never
queues; frames replaced before they were processed count as dropped.
Camera pose: the `camera_pose` parameter (4x4 row-major) if set; else the URDF head chain
(scene.camera_pose_in_base) with the last /joint_states value of each head joint ever
received (the head holds its pose when not commanded), or the torso / pan / tilt
parameters for joints never heard of; diagnostics warn when that value is older than
joint_state_max_age_s. A request for the newest frame when it is older than stale_timeout_s
(arrival age, steady clock: bag stamps come from another clock) is SENSOR_STALE; the
continuous worker processes every newest frame once (it waited only while busy).
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, PointCloud2
from unicontact_msgs.msg import SegmentedObject
from unicontact_msgs.srv import SegmentObject
from visualization_msgs.msg import Marker, MarkerArray

from unicontact_perception.errors import (InvalidInput, SensorStale, UniContactError, code_of,
                                          status_of)
from unicontact_perception.limits import check_regions
from unicontact_perception.nodes.toolkit import (CAMERA_QOS, CAMERA_QOS_RELIABLE,
                                                 DIAGNOSTICS_TOPIC, JOINT_STATE_QOS,
                                                 LATCHED_QOS, RELIABLE, Param, ParameterError,
                                                 UniContactNode, run_node)
from unicontact_perception.ros_conversions import fill_markers, fill_scene, fill_segmented_object
from unicontact_perception.scene import SceneConfig, extract_object
from unicontact_perception.segmentation import SegmentationConfig, segment

HEAD_JOINTS = {"linear_joint": "torso", "pan_joint": "pan", "tilt_joint": "tilt"}


def _not_empty(value: str) -> None:
    if not value:
        raise ValueError("must not be empty")


def _rigid_pose(value) -> None:
    T = np.asarray(value, dtype=float)
    T = T.reshape(4, 4) if T.size == 16 else None
    if T is None or not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1]) \
            or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4):
        raise ValueError(f"must be 16 finite numbers, a rigid 4x4 pose row-major (last row "
                         f"0 0 0 1), got {list(value)}")


# Defaults equal src/unicontact_bringup/config/perception.yaml (which documents them).
PARAMS = (
    Param("processing_rate_hz", 10.0, "max continuous processing rate [Hz]", 0.1, 60.0),
    Param("stale_timeout_s", 1.0, "a frame older than this is SENSOR_STALE [s]", 0.01, 3600.0),
    Param("joint_state_max_age_s", 1.0, "warn if head joints are older [s]", 0.0, 3600.0),
    Param("diagnostics_period_s", 1.0, "/diagnostics period [s]", 0.1, 60.0),
    Param("torso", 0.0, "linear_joint when no joint states [m]", 0.0, 0.472),
    Param("pan", 0.0, "pan_joint when no joint states [rad]", -1.5708, 1.5708),
    Param("tilt", 0.0, "tilt_joint when no joint states [rad]", -1.5708, 1.5708),
    Param("voxel_size", 0.005, "voxel downsample [m]", 0.0005, 0.1),
    Param("outlier_neighbors", 20, "statistical outlier removal neighbours", 1, 500),
    Param("outlier_std_ratio", 2.5, "statistical outlier removal std ratio", 0.1, 20.0),
    Param("plane_distance", 0.008, "support plane inlier distance / cut [m]", 0.0005, 0.1),
    Param("plane_iterations", 300, "RANSAC iterations", 10, 100000),
    Param("max_plane_tilt", 0.35, "support plane max tilt from +z [rad]", 0.0, 1.5708),
    Param("cluster_eps", 0.02, "DBSCAN neighbourhood [m]", 0.001, 0.5),
    Param("cluster_min_points", 20, "DBSCAN min points", 1, 1000000),
    Param("normal_knn", 20, "normal estimation neighbours", 3, 500),
    Param("seed", 0, "RANSAC / k-means seed", 0, 2**31 - 1),
    Param("num_regions", 16, "S, contact regions (request 0 = this)", 1, 62),
    Param("segmentation_restarts", 4, "k-means restarts", 1, 64),
    Param("segmentation_iterations", 20, "Lloyd iterations per k-means run", 1, 10000),
    Param("marker_point_size", 0.005, "RViz point size [m]", 0.0001, 0.1),
    Param("marker_arrow_length", 0.05, "RViz region normal arrow length [m]", 0.001, 1.0),
    Param("marker_lifetime_s", 0.0, "RViz marker lifetime, 0 = forever [s]", 0.0, 3600.0),
    Param("cloud_topic", "movo_camera/point_cloud/points", "Kinect PointCloud2 topic",
          validate=_not_empty),
    Param("joint_states_topic", "joint_states", "JointState topic with the head joints"),
    Param("cloud_reliability", "best_effort", "best_effort = SensorDataQoS; reliable: for "
          "reliable camera publishers (large best-effort samples can be lost)",
          choices=("best_effort", "reliable")),
    Param("continuous", True, "process every new frame (else only on request)"),
    Param("use_joint_states", True, "head pose from the joint states"),
    Param("publish_markers", True, "publish unicontact/markers"),
    Param("object_frame", "base_link", "frame of the published object"),
    Param("workspace_min", [0.2, -1.0, 0.2], "crop box min, base_link [m]"),
    Param("workspace_max", [2.0, 1.0, 1.8], "crop box max, base_link [m]"),
    Param("camera_pose", Parameter.Type.DOUBLE_ARRAY, "camera optical frame in base_link, "
          "4x4 row-major (unset = head chain + joint states)", validate=_rigid_pose),
)


def _checked(p: dict) -> dict:
    """The cross-field rules of PARAMS' values; camera_pose as 4x4 nested tuples or None.
    Raises ParameterError: the node must not start."""
    lo, hi = (np.asarray(p[k], dtype=float) for k in ("workspace_min", "workspace_max"))
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
        raise ParameterError(f"parameter 'workspace_min' {lo.tolist()} must be 3 numbers "
                             f"below workspace_max {hi.tolist()}")
    pose = p["camera_pose"]
    p["camera_pose"] = None if pose is None else tuple(map(tuple, np.reshape(pose, (4, 4))))
    return p


class SegmentationNode(UniContactNode):
    def __init__(self) -> None:
        super().__init__("segmentation_node", PARAMS)
        self.p = _checked(self.p)
        self._lock = threading.Lock()  # guards the stored frame, joints and statistics
        self._work = threading.Lock()  # one extraction at a time (timer vs service)
        self._frame: PointCloud2 | None = None
        self._frame_seq = self._processed_seq = 0
        self._frame_arrival = 0.0
        self._arrivals: deque[float] = deque(maxlen=300)
        self._joints: dict[str, tuple[float, float]] = {}  # name -> (value, arrival)
        self._stats = {"received": 0, "processed": 0, "dropped": 0, "failed": 0}
        self._last_ms, self._last_error = float("nan"), ""
        self._stage_ms = {"extract": float("nan"), "segment": float("nan"),
                          "publish": float("nan")}
        sensors = MutuallyExclusiveCallbackGroup()
        sensor_qos = (CAMERA_QOS_RELIABLE if self.p["cloud_reliability"] == "reliable"
                      else CAMERA_QOS)
        self.create_subscription(PointCloud2, self.p["cloud_topic"], self._on_cloud, sensor_qos,
                                 callback_group=sensors)
        if self.p["use_joint_states"]:
            self.create_subscription(JointState, self.p["joint_states_topic"], self._on_joints,
                                     JOINT_STATE_QOS, callback_group=sensors)
        self._object_pub = self.create_publisher(SegmentedObject, "unicontact/object",
                                                 LATCHED_QOS)
        self._marker_pub = self.create_publisher(MarkerArray, "unicontact/markers", LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, RELIABLE)
        self.create_service(SegmentObject, "unicontact/segment_object", self._on_request,
                            callback_group=MutuallyExclusiveCallbackGroup())
        if self.p["continuous"]:
            self.create_timer(1.0 / self.p["processing_rate_hz"], self._on_tick,
                              callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(self.p["diagnostics_period_s"], self._publish_diagnostics,
                          callback_group=MutuallyExclusiveCallbackGroup())
        self.get_logger().info(f"listening on {self.p['cloud_topic']} "
                               f"({'continuous' if self.p['continuous'] else 'on request'})")

    # -- callbacks that only store ---------------------------------------------------
    def _on_cloud(self, msg: PointCloud2) -> None:
        now = time.monotonic()
        with self._lock:
            if self.p["continuous"] and self._frame_seq > self._processed_seq:
                self._stats["dropped"] += 1  # replaced before it was processed
            self._frame, self._frame_arrival = msg, now
            self._frame_seq += 1
            self._stats["received"] += 1
            self._arrivals.append(now)

    def _on_joints(self, msg: JointState) -> None:
        now = time.monotonic()
        with self._lock:
            for name, value in zip(msg.name, msg.position):
                if name in HEAD_JOINTS and np.isfinite(value):
                    self._joints[name] = (float(value), now)

    # -- processing ----------------------------------------------------------------------
    def _newest(self) -> tuple[PointCloud2, int]:
        with self._lock:
            frame, seq, age = self._frame, self._frame_seq, time.monotonic() - self._frame_arrival
        if frame is None:
            raise SensorStale(f"no frame received on {self.p['cloud_topic']} yet")
        if age > self.p["stale_timeout_s"]:
            raise SensorStale(f"newest frame is {age:.2f} s old (> stale_timeout_s "
                              f"{self.p['stale_timeout_s']})", age_s=age)
        return frame, seq

    def _scene_config(self) -> SceneConfig:
        with self._lock:
            joints = dict(self._joints)
        head = {v: joints[k][0] if k in joints else self.p[v] for k, v in HEAD_JOINTS.items()}
        p = self.p
        return SceneConfig(
            camera_pose=p["camera_pose"], **head, workspace_min=tuple(p["workspace_min"]),
            workspace_max=tuple(p["workspace_max"]), voxel_size=p["voxel_size"],
            outlier_neighbors=p["outlier_neighbors"], outlier_std_ratio=p["outlier_std_ratio"],
            plane_distance=p["plane_distance"], plane_iterations=p["plane_iterations"],
            max_plane_tilt=p["max_plane_tilt"], cluster_eps=p["cluster_eps"],
            cluster_min_points=p["cluster_min_points"], normal_knn=p["normal_knn"],
            seed=p["seed"], object_frame=p["object_frame"])

    def _process(self, cloud: PointCloud2, *, target_point=None, mask=None,
                 num_regions: int = 0) -> SegmentedObject:
        with self._work:  # serialised: a request waits for at most one frame's processing
            return self._process_locked(cloud, target_point, mask, num_regions)

    def _process_locked(self, cloud, target_point, mask, num_regions) -> SegmentedObject:
        t0 = time.perf_counter()
        obj = extract_object(cloud, self._scene_config(), target_point=target_point, mask=mask)
        config = SegmentationConfig(num_regions=num_regions or self.p["num_regions"],
                                    seed=self.p["seed"],
                                    restarts=self.p["segmentation_restarts"],
                                    iterations=self.p["segmentation_iterations"])
        t1 = time.perf_counter()
        regions = segment(obj.cloud, config)
        t2 = time.perf_counter()
        out = fill_segmented_object(SegmentedObject(), obj.cloud, regions)
        out.header.stamp = cloud.header.stamp
        if out.header.stamp.sec == 0 and out.header.stamp.nanosec == 0:
            out.header.stamp = self.get_clock().now().to_msg()
        out.cloud.header = out.header
        fill_scene(out, obj)  # support plane, outline, clutter: execution safety
        self._object_pub.publish(out)
        if self.p["publish_markers"]:
            self._marker_pub.publish(fill_markers(
                MarkerArray(), Marker, obj.cloud, regions, out.header,
                point_size=self.p["marker_point_size"],
                arrow_length=self.p["marker_arrow_length"],
                lifetime_s=self.p["marker_lifetime_s"]))
        with self._lock:
            t3 = time.perf_counter()
            self._last_ms = (t3 - t0) * 1e3
            self._stage_ms = {"extract": (t1 - t0) * 1e3, "segment": (t2 - t1) * 1e3,
                              "publish": (t3 - t2) * 1e3}
            self._stats["processed"] += 1
        return out

    def _fail(self, exc: BaseException) -> tuple[int, str]:
        status = status_of(exc)
        with self._lock:
            self._stats["failed"] += 1
            self._last_error = f"{status}: {exc}"
        if isinstance(exc, UniContactError):
            self.get_logger().warning(self._last_error, throttle_duration_sec=5.0)
        else:
            self.get_logger().error(f"internal error: {exc!r}")
        return code_of(status), f"{status}: {exc}"

    def _on_tick(self) -> None:
        # No staleness check here: a frame only waits while the previous one is processed,
        # and it is still the newest data (its stamp says how old); requests check it.
        with self._lock:
            if self._frame_seq == self._processed_seq:
                return
            frame, self._processed_seq = self._frame, self._frame_seq
        try:
            self._process(frame)
        except Exception as exc:  # noqa: BLE001  (the node never dies on a frame)
            self._fail(exc)

    def _on_request(self, request: SegmentObject.Request, response: SegmentObject.Response):
        try:
            if request.num_regions:  # bounded before any work (limits.py)
                check_regions(int(request.num_regions))
            if request.cloud.width * request.cloud.height == 0:
                cloud, seq = self._newest()
                with self._lock:
                    self._processed_seq = max(self._processed_seq, seq)
            else:
                cloud = request.cloud
            mask = None
            if len(request.mask):
                mask = np.frombuffer(bytes(request.mask), dtype=np.uint8) > 0
                if mask.size != cloud.height * cloud.width:
                    raise InvalidInput(f"mask has {mask.size} entries, cloud has "
                                       f"{cloud.height} x {cloud.width} pixels")
                mask = mask.reshape(cloud.height, cloud.width)
            target = None
            if request.use_target_point:
                target = [request.target_point.x, request.target_point.y, request.target_point.z]
                if not np.all(np.isfinite(target)):
                    raise InvalidInput(f"target_point must be finite, got {target}")
            response.object = self._process(cloud, target_point=target, mask=mask,
                                            num_regions=int(request.num_regions))
            response.error_code, response.error_message = code_of("SUCCESS"), ""
        except Exception as exc:  # noqa: BLE001  (answer with a code, never die)
            response.error_code, response.error_message = self._fail(exc)
        return response

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        with self._lock:
            stats, arrivals = dict(self._stats), [t for t in self._arrivals if now - t <= 2.0]
            stages = {f"{k}_ms": f"{v:.1f}" for k, v in self._stage_ms.items()}
            age = now - self._frame_arrival if self._frame is not None else float("inf")
            joints = {k: now - t for k, (_, t) in self._joints.items()}
        rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) if len(arrivals) > 2 else 0.0
        status = DiagnosticStatus(name=f"{self.get_name()}: segmentation", hardware_id="kinect2")
        status.level, status.message = DiagnosticStatus.OK, "ok"
        if age > self.p["stale_timeout_s"]:
            status.level, status.message = DiagnosticStatus.WARN, "camera frames stale"
        old = [k for k, a in joints.items() if a > self.p["joint_state_max_age_s"]]
        if self.p["camera_pose"] is None and self.p["use_joint_states"] and old:
            status.level = DiagnosticStatus.WARN
            status.message += f"; head joint states old: {sorted(old)}"
        source = ("camera_pose parameter" if self.p["camera_pose"] is not None else
                  f"head chain, joint_states for {sorted(joints)}")
        values = {"input_rate_hz": f"{rate:.2f}", "frame_age_s": f"{age:.3f}",
                  "processing_ms": f"{self._last_ms:.1f}", **stages,
                  "camera_pose_source": source, "last_error": self._last_error,
                  **{f"frames_{k}": str(v) for k, v in stats.items()}}
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)


def main(args=None) -> int:
    return run_node(SegmentationNode, args, threads=4)


if __name__ == "__main__":
    sys.exit(main())
