"""segmentation_node as a separate process: Kinect scene in, segmented object out.

The node is the installed console script, started with the bringup params file (plus a
small test override). A synthetic QHD Kinect table-top scene (helpers.clouds, ray cast) is
published as an organised x y z rgb PointCloud2; the published object is checked against
the box that was rendered (every point on its surface, the visible faces covered, inward
normals), the regions against an independent recomputation from the labels. Bad requests
must give their error codes and leave the node answering; a 30 Hz burst must not queue.
Issue #23: S = 10000 regions is refused at once (INVALID_INPUT naming MAX_REGIONS) and
the node answers the next request; the object carries its scene (support plane of the
rendered table, an outline around the box, a distractor box as clutter, never the
object's own points) for the joint-command node's approach / retreat check.
"""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.qos import QoSProfile, qos_profile_sensor_data  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState, PointCloud2  # noqa: E402
from unicontact_msgs.msg import ErrorCode, SegmentedObject  # noqa: E402
from unicontact_msgs.srv import SegmentObject  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from helpers.clouds import QHD_INTRINSICS, kinect_tabletop_scene  # noqa: E402
from helpers.ros_graph import check_node_names  # noqa: E402
from unicontact_bringup.graph import NodeGraph, config_file, find_executable  # noqa: E402
from unicontact_perception.cloud_io import build_cloud, xyz_to_cloud  # noqa: E402
from unicontact_perception.ros_conversions import (fill_point_cloud2,  # noqa: E402
                                                   segmented_object_from_msg)
from unicontact_perception.scene import camera_pose_in_base  # noqa: E402

EXE = find_executable("unicontact_perception", "segmentation_node")  # the installed script
PARAMS = config_file("perception.yaml")
FRAME = "movo_camera_color_optical_frame"
TILT = -0.7  # [rad] head looking down at the table (+tilt looks up)
CAMERA = camera_pose_in_base(FRAME, tilt=TILT)
STALE_S = 2.0  # [s]
# Reliable like a bag replay: best-effort 8 MB samples are lost whole over UDP loopback
# with Fast DDS defaults (test_best_effort_input_and_camera_pose_parameter: SensorDataQoS).
OVERRIDE = {"stale_timeout_s": STALE_S, "processing_rate_hz": 30.0,
            "cloud_reliability": "reliable"}


def kinect_cloud(points: np.ndarray, stamp: float, frame: str = FRAME) -> PointCloud2:
    """Organised x y z rgb float32 cloud like the Kinect bridge's (rgb packed in a float)."""
    rgb = np.full(points.shape[:2], 0x808080, dtype=np.uint32).view(np.float32)
    cm = build_cloud({"x": points[..., 0], "y": points[..., 1], "z": points[..., 2], "rgb": rgb},
                     frame_id=frame)
    msg = fill_point_cloud2(PointCloud2(), cm)
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), int(round(stamp % 1 * 1e9))
    return msg


def scaled_intrinsics(factor: int) -> dict:
    """The QHD pinhole at 1/factor resolution (service requests need not be QHD; smaller
    clouds keep this file fast on a shared 2-core machine)."""
    k = QHD_INTRINSICS
    return {"width": k["width"] // factor, "height": k["height"] // factor,
            "fx": k["fx"] / factor, "fy": k["fy"] / factor, "cx": k["cx"] / factor,
            "cy": k["cy"] / factor}


def stamp_of(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def box_distance(points: np.ndarray, center: np.ndarray, size: np.ndarray) -> np.ndarray:
    """|signed distance| [m] of points to an axis-aligned box surface."""
    q = np.abs(points - center) - size / 2
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return np.abs(outside + np.minimum(q.max(axis=1), 0.0))


@pytest.fixture(scope="module")
def scene():
    return kinect_tabletop_scene(camera_pose=CAMERA)  # QHD 960 x 540


@pytest.fixture(scope="module")
def small_scene():
    return kinect_tabletop_scene(camera_pose=CAMERA, intrinsics=scaled_intrinsics(4))


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    nodes = NodeGraph(log_dir=tmp_path_factory.mktemp("seg"))
    node = nodes.add("unicontact_perception", "segmentation_node", params_files=[PARAMS],
                     params=OVERRIDE)
    rclpy.init()
    try:
        nodes.wait_for_services(["/unicontact/segment_object"], timeout=30.0)
        g = Client(rclpy.create_node("segmentation_test_client"))
        assert g.spin_until(lambda: g.cloud_pub.get_subscription_count() > 0
                            and g.joint_pub.get_subscription_count() > 0
                            and g.node.count_publishers("/unicontact/object") > 0, 10.0)
        # The node must use this tilt (the default 0 would look level). /joint_states is
        # best effort on the node's side: a single sample can be lost while discovery
        # completes, so publish until its diagnostics say it holds the head joints.
        assert g.head_in_use(timeout=20.0), "the node never used the published head tilt"
        g.nodes = nodes
        yield g
        assert node.alive, node.log_text(tail=3000)
        g.node.destroy_node()
    finally:
        rclpy.try_shutdown()
        codes = nodes.stop()
    assert codes[node.name] == 0, f"no clean exit on SIGINT:\n{node.log_text(tail=3000)}"


class Client:
    def __init__(self, node) -> None:
        self.node = node
        self.objects: list[tuple[float, SegmentedObject]] = []
        self.markers: list[MarkerArray] = []
        self.diagnostics: list[DiagnosticArray] = []
        # Reliable like a bag replay: best-effort 8 MB samples are lost whole over UDP
        # loopback with Fast DDS defaults (the node's cloud_reliability: reliable matches).
        self.cloud_pub = node.create_publisher(PointCloud2, "/movo_camera/point_cloud/points",
                                               QoSProfile(depth=1))
        self.joint_pub = node.create_publisher(JointState, "/joint_states", 10)
        node.create_subscription(SegmentedObject, "/unicontact/object",
                                 lambda m: self.objects.append((time.monotonic(), m)),
                                 QoSProfile(depth=50))
        node.create_subscription(MarkerArray, "/unicontact/markers", self.markers.append,
                                 QoSProfile(depth=50))
        node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append,
                                 QoSProfile(depth=50))
        self.service = node.create_client(SegmentObject, "/unicontact/segment_object")

    def spin_until(self, condition, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            rclpy.spin_once(self.node, timeout_sec=0.05)
        return condition()

    def call(self, request: SegmentObject.Request, timeout: float = 20.0):
        future = self.service.call_async(request)
        rclpy.spin_until_future_complete(self.node, future, timeout_sec=timeout)
        assert future.done(), "no answer from /unicontact/segment_object"
        return future.result()

    def publish_head(self, tilt: float = TILT) -> None:
        msg = JointState(name=["linear_joint", "pan_joint", "tilt_joint"],
                         position=[0.0, 0.0, tilt])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.joint_pub.publish(msg)

    def head_in_use(self, timeout: float) -> bool:
        """Publish the head joint state until the node's diagnostics report it."""
        def used() -> bool:
            return any("tilt_joint" in kv.value for d in self.diagnostics for s in d.status
                       for kv in s.values if kv.key == "camera_pose_source")

        deadline = time.monotonic() + timeout
        while not used() and time.monotonic() < deadline:
            self.publish_head()
            self.spin_until(used, min(0.5, deadline - time.monotonic()))
        return used()

    def object_with_stamp(self, stamp: float, frame: PointCloud2 | None = None,
                          timeout: float = 20.0) -> SegmentedObject:
        """Wait for the object of that frame; publish `frame` (again every 5 s: the camera
        topic is best effort, a lost 8 MB sample is not an error)."""
        def found():
            return [m for _, m in self.objects if abs(stamp_of(m) - stamp) < 1e-6]

        deadline = time.monotonic() + timeout
        while not found() and time.monotonic() < deadline:
            if frame is not None:
                self.cloud_pub.publish(frame)
            self.spin_until(lambda: bool(found()), min(5.0, deadline - time.monotonic()))
        assert found(), f"no object for frame {stamp}"
        return found()[-1]

    def diag(self) -> dict:
        values = self.diagnostics[-1].status[0].values
        return {kv.key: kv.value for kv in values}


def check_object(msg: SegmentedObject, center, size, num_regions: int = 16) -> np.ndarray:
    """The object is the rendered box: on its surface, its visible faces covered, inward
    normals; regions consistent with the labels. Returns the points."""
    assert msg.header.frame_id == "base_link" == msg.cloud.header.frame_id
    cloud, regions = segmented_object_from_msg(msg)
    p, n = cloud.points, cloud.normals
    center, size = np.asarray(center, float), np.asarray(size, float)
    assert p.shape[0] > 200
    assert np.max(box_distance(p, center, size)) < 0.008  # voxel size 5 mm + averaging
    top = center[2] + size[2] / 2
    assert abs(p[:, 2].max() - top) < 0.005
    lo, hi = center - size / 2, center + size / 2
    assert np.all(p[:, :2].min(axis=0) < lo[:2] + 0.015)  # the whole top face is seen
    assert np.all(p[:, :2].max(axis=0) > hi[:2] - 0.015)
    inner = np.abs(p - center) < size / 2 - 0.015  # away from the edges (normals bend there)
    on_top = (p[:, 2] > top - 0.003) & inner[:, 0] & inner[:, 1]
    assert on_top.sum() > 10 and np.mean(n[on_top] @ [0, 0, -1] > 0.95) > 0.9  # inward
    front = (p[:, 0] < lo[0] + 0.003) & inner[:, 1] & inner[:, 2]  # faces the camera
    assert front.sum() > 10 and np.mean(n[front] @ [1, 0, 0] > 0.95) > 0.9
    np.testing.assert_allclose([msg.center_of_mass.x, msg.center_of_mass.y,
                                msg.center_of_mass.z], p.mean(axis=0), atol=1e-6)
    labels = np.asarray(msg.labels)
    assert len(msg.regions) == num_regions and labels.shape == (p.shape[0],)
    assert set(np.unique(labels)) == set(range(num_regions))
    for r, reg in enumerate(msg.regions):
        mine = labels == r
        assert reg.id == r and reg.num_points == mine.sum()
        np.testing.assert_allclose([reg.centroid.x, reg.centroid.y, reg.centroid.z],
                                   p[mine].mean(axis=0), atol=1e-5)
        mean_n = n[mine].mean(axis=0)
        np.testing.assert_allclose([reg.mean_normal.x, reg.mean_normal.y, reg.mean_normal.z],
                                   mean_n / np.linalg.norm(mean_n), atol=1e-5)
    np.testing.assert_array_equal(regions.sizes, np.bincount(labels, minlength=num_regions))
    return p


def test_bad_params_file_exits_nonzero(tmp_path):
    """The bringup file with one bad line (a single file: rcl ignores a later file's value
    of another type) must stop the node at start-up with a message naming the parameter."""
    text = PARAMS.read_text()
    cases = {"voxel_size": ("voxel_size: 0.005", "voxel_size: -1.0"),
             "camera_pose": ("seed: 0", "seed: 0\n    camera_pose: [1.0, 0.0, 0.0]"),
             "workspace_min": ("workspace_min: [0.2, -1.0, 0.2]", "workspace_min: [3.0, 0.0, 0.0]"),
             "num_regions": ("num_regions: 16", "num_regions: many")}
    procs = {}
    for name, (old, new) in cases.items():
        assert old in text
        path = tmp_path / f"{name}.yaml"
        path.write_text(text.replace(old, new))
        procs[name] = subprocess.Popen([str(EXE), "--ros-args", "--params-file", str(path)],
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       text=True)
    try:
        for name, proc in procs.items():
            out, _ = proc.communicate(timeout=30)
            assert proc.returncode != 0, f"{name}: started with a bad params file"
            assert name in out and "invalid parameters" in out, out
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()


def test_best_effort_input_and_camera_pose_parameter(tmp_path):
    """The bringup file's SensorDataQoS (best effort) input, with a fixed camera_pose that
    must win over /joint_states (which here claim a level head). A quarter-resolution frame
    (518 kB; an 8 MB best-effort sample is lost whole over UDP loopback, hence the reliable
    override everywhere else) gives the rendered box."""
    s = kinect_tabletop_scene(camera_pose=CAMERA, intrinsics=scaled_intrinsics(4))
    nodes = NodeGraph(log_dir=tmp_path)
    seg = nodes.add("unicontact_perception", "segmentation_node", params_files=[PARAMS],
                    params={"camera_pose": [float(v) for v in CAMERA.reshape(-1)]})
    rclpy.init()
    try:
        node = rclpy.create_node("segmentation_default_qos_client")
        objects = []
        node.create_subscription(SegmentedObject, "/unicontact/object", objects.append,
                                 QoSProfile(depth=5))
        pub = node.create_publisher(PointCloud2, "/movo_camera/point_cloud/points",
                                    qos_profile_sensor_data)
        joints = node.create_publisher(JointState, "/joint_states", 10)
        deadline = time.monotonic() + 25.0
        while not objects and time.monotonic() < deadline:
            joints.publish(JointState(name=["tilt_joint"], position=[0.0]))
            pub.publish(kinect_cloud(s.points, stamp=50.0))
            end = time.monotonic() + 0.5
            while not objects and time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
        assert objects, "no object from best-effort frames:\n" + seg.log_text(tail=2000)
        check_object(objects[0], s.box_center, s.box_size)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
        codes = nodes.stop()
    assert codes[seg.name] == 0, seg.log_text(tail=2000)


def test_names_in_the_root_namespace_are_those_of_interfaces_md(graph):
    check_node_names(graph.nodes, "segmentation_node")


def test_no_frame_yet_is_sensor_stale(graph):
    response = graph.call(SegmentObject.Request())
    assert response.error_code == ErrorCode.SENSOR_STALE == -7, response.error_message


def test_continuous_object_matches_rendered_box(graph, scene):
    msg = graph.object_with_stamp(100.0, kinect_cloud(scene.points, stamp=100.0))
    points = check_object(msg, scene.box_center, scene.box_size)
    assert graph.spin_until(lambda: any(len(m.markers) == 18 for m in graph.markers), 5.0)
    markers = [m for m in graph.markers if len(m.markers) == 18][-1].markers
    assert markers[0].action == 3 and len(markers[1].points) == points.shape[0]
    assert {m.ns for m in markers[2:]} == {"unicontact/regions"}


def test_request_picks_mask_target_or_largest(graph):
    distractor = ((0.06, 0.06, 0.08), (0.85, 0.25))
    s = kinect_tabletop_scene(camera_pose=CAMERA, extra_box=distractor,
                              intrinsics=scaled_intrinsics(2))
    d_center = np.array([*distractor[1], s.table_height + 0.04])
    request = SegmentObject.Request(cloud=kinect_cloud(s.points, stamp=200.0))
    request.use_target_point = True
    request.target_point.x, request.target_point.y, request.target_point.z = d_center
    request.num_regions = 6
    response = graph.call(request)
    assert response.error_code == ErrorCode.SUCCESS, response.error_message
    check_object(response.object, d_center, distractor[0], num_regions=6)
    request.mask = s.box_mask.astype(np.uint8).reshape(-1).tolist()  # the mask wins
    response = graph.call(request)
    assert response.error_code == ErrorCode.SUCCESS, response.error_message
    check_object(response.object, s.box_center, s.box_size, num_regions=6)
    request.mask, request.use_target_point = [], False  # largest cluster
    assert graph.call(request).object.cloud.width == response.object.cloud.width


def test_bad_requests_give_codes_and_node_survives(graph, small_scene):
    scene = small_scene
    small = scene.points[60:80, 100:120]
    no_box = np.where(scene.box_mask[..., None], np.nan, scene.points).astype(np.float32)
    xyz_only = fill_point_cloud2(PointCloud2(), xyz_to_cloud(small))  # frame_id ""
    missing_z = fill_point_cloud2(PointCloud2(), build_cloud(
        {"x": small[..., 0], "y": small[..., 1]}, frame_id=FRAME))
    short = kinect_cloud(small, 1.0)
    short.data = bytes(short.data)[:-16]
    cases = {
        "wrong frame": (kinect_cloud(small, 1.0, frame="odom"), ErrorCode.WRONG_FRAME),
        "empty frame id": (xyz_only, ErrorCode.WRONG_FRAME),
        "missing z": (missing_z, ErrorCode.INVALID_INPUT),
        "short data": (short, ErrorCode.INVALID_INPUT),
        "all NaN": (kinect_cloud(np.full((20, 20, 3), np.nan, np.float32), 1.0),
                    ErrorCode.INVALID_INPUT),
        "only the table": (kinect_cloud(no_box, 1.0), ErrorCode.OBJECT_NOT_FOUND),
    }
    for name, (cloud, code) in cases.items():
        response = graph.call(SegmentObject.Request(cloud=cloud))
        assert response.error_code == code, f"{name}: {response.error_code} " \
            f"{response.error_message}"
        assert response.error_message, name
    good = kinect_cloud(scene.points, 2.0)
    request = SegmentObject.Request(cloud=good, mask=[1, 0, 1])
    assert graph.call(request).error_code == ErrorCode.INVALID_INPUT
    request = SegmentObject.Request(cloud=good, use_target_point=True)
    request.target_point.x = float("nan")
    assert graph.call(request).error_code == ErrorCode.INVALID_INPUT
    response = graph.call(SegmentObject.Request(cloud=good))
    assert response.error_code == ErrorCode.SUCCESS, response.error_message
    check_object(response.object, scene.box_center, scene.box_size)


def test_burst_processes_newest_without_backlog(graph, scene):
    moved = kinect_tabletop_scene(camera_pose=CAMERA, box_xy=(0.75, 0.15))
    first, last = kinect_cloud(scene.points, 0.0), kinect_cloud(moved.points, 0.0)
    stamps = 300.0 + np.arange(30) / 30.0
    n_before = len(graph.objects)
    assert graph.spin_until(lambda: bool(graph.diagnostics), 30.0)
    base = graph.diag()
    t0 = time.monotonic()
    for k, stamp in enumerate(stamps):  # 30 frames at 30 Hz; the last 3 show the moved box
        msg = last if k >= 27 else first
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), int(round(stamp % 1 * 1e9))
        graph.cloud_pub.publish(msg)
        graph.spin_until(lambda: False, max(0.0, t0 + (k + 1) / 30.0 - time.monotonic()))
    t_last = time.monotonic()

    def burst():
        return [(t, m) for t, m in graph.objects[n_before:] if stamp_of(m) >= 300.0]

    assert graph.spin_until(lambda: any(stamp_of(m) >= stamps[27] - 1e-6 for _, m in burst()),
                            20.0), "the newest frames were never processed"
    t_newest = next(t for t, m in burst() if stamp_of(m) >= stamps[27] - 1e-6)
    n_diag = len(graph.diagnostics)

    def idle():  # a diagnostics newer than the newest object: every frame taken in is done
        if len(graph.diagnostics) <= n_diag:
            return False
        d = graph.diag()
        delta = {k: int(d[f"frames_{k}"]) - int(base[f"frames_{k}"])
                 for k in ("received", "processed", "dropped", "failed")}
        return delta["processed"] + delta["dropped"] + delta["failed"] >= delta["received"] > 0

    # a backlog would still be publishing old frames: wait until the node has none
    assert graph.spin_until(idle, 30.0), graph.diag()
    got = [m for _, m in burst()]
    assert stamp_of(got[-1]) >= stamps[27] - 1e-6, "an older frame came after the newest"
    assert all(np.diff([stamp_of(m) for m in got]) > 0)  # never an older frame after a newer
    check_object(got[-1], moved.box_center, moved.box_size)
    # Newest-only: after the last frame went out, at most the one being processed and the
    # one stored before it come out ahead of the moved box (a queue of the 27 older frames
    # would publish up to 27): counted, not timed.
    older_after = [m for t, m in burst() if t_last <= t <= t_newest and
                   stamp_of(m) < stamps[27] - 1e-6]
    assert len(got) < 30 and len(older_after) <= 3, (len(got), len(older_after))
    # frames_dropped counts frames the node took in but replaced before processing; samples
    # replaced inside the depth-1 DDS reader never reach it (so no exact count here).
    before = int(base["frames_received"])
    d = graph.diag()
    received, processed = int(d["frames_received"]), int(d["frames_processed"])
    assert before <= received <= 3 + 30 + 3 and int(d["frames_dropped"]) <= received, d
    assert processed >= len(got), d
    assert float(d["processing_ms"]) > 0 and "joint_states" in d["camera_pose_source"], d


def test_stale_then_fresh_frame(graph, small_scene):
    # stale by the node's own account (its /diagnostics), then a request for the newest frame
    assert graph.spin_until(lambda: float(graph.diag()["frame_age_s"]) > STALE_S, 30.0)
    assert graph.diagnostics[-1].status[0].level == DiagnosticStatus.WARN
    response = graph.call(SegmentObject.Request())
    assert response.error_code == ErrorCode.SENSOR_STALE, response.error_message
    graph.object_with_stamp(400.0, kinect_cloud(small_scene.points, 400.0))  # continuous ...
    response = graph.call(SegmentObject.Request(num_regions=4))  # ... and so does a request
    assert response.error_code == ErrorCode.SUCCESS, response.error_message
    assert stamp_of(response.object) == 400.0
    check_object(response.object, small_scene.box_center, small_scene.box_size, num_regions=4)


def test_conversions_round_trip_and_markers():
    """In-process: SegmentedObject through CDR back to the same cloud and regions as
    segment() gave; markers colour each point by its region, arrows end on the centroids."""
    from unicontact_perception.ros_conversions import (fill_markers, fill_segmented_object,
                                                       region_colors)
    from unicontact_perception.segmentation import SegmentationConfig, segment
    from visualization_msgs.msg import Marker

    from helpers.clouds import object_cloud

    cloud = object_cloud("box", n=600, rng=3, frame="base_link", size=(0.1, 0.2, 0.3),
                         center=(0.8, 0.0, 0.9))
    regions = segment(cloud, SegmentationConfig(num_regions=7))
    msg = fill_segmented_object(SegmentedObject(), cloud, regions)
    back = deserialize_message(serialize_message(msg), SegmentedObject)
    cloud2, regions2 = segmented_object_from_msg(back)
    np.testing.assert_allclose(cloud2.points, cloud.points, atol=1e-6)  # float32 on the wire
    np.testing.assert_allclose(cloud2.normals, cloud.normals, atol=1e-6)
    np.testing.assert_allclose(cloud2.com, cloud.com, atol=1e-12)
    np.testing.assert_array_equal(regions2.labels, regions.labels)
    np.testing.assert_allclose(regions2.centroids, regions.centroids, atol=1e-6)
    np.testing.assert_allclose(regions2.normals, regions.normals, atol=1e-6)
    np.testing.assert_allclose(regions2.features, regions.features, atol=1e-5)
    assert back.header.frame_id == "base_link" and len(back.regions) == 7
    markers = fill_markers(MarkerArray(), Marker, cloud, regions, msg.header,
                           arrow_length=0.04).markers
    assert [m.action for m in markers[:2]] == [3, 0] and len(markers) == 2 + 7
    palette = region_colors(7)
    colors = np.array([[c.r, c.g, c.b] for c in markers[1].colors])
    np.testing.assert_allclose(colors, palette[regions.labels], atol=1e-6)
    for r, arrow in enumerate(markers[2:]):
        start, end = (np.array([q.x, q.y, q.z]) for q in arrow.points)
        np.testing.assert_allclose(end, regions.centroids[r], atol=1e-9)
        np.testing.assert_allclose((end - start) / 0.04, regions.normals[r], atol=1e-9)


def test_absurd_region_count_is_refused_at_once(graph, small_scene):
    good = kinect_cloud(small_scene.points, 3.0)
    start = time.monotonic()
    response = graph.call(SegmentObject.Request(cloud=good, num_regions=10000))
    seconds = time.monotonic() - start
    assert response.error_code == ErrorCode.INVALID_INPUT, response.error_message
    assert "MAX_REGIONS" in response.error_message and seconds < 2.0, seconds
    response = graph.call(SegmentObject.Request(cloud=good))
    assert response.error_code == ErrorCode.SUCCESS, response.error_message


def test_object_carries_its_scene(graph):
    scene = kinect_tabletop_scene(camera_pose=CAMERA, intrinsics=scaled_intrinsics(2),
                                  extra_box=((0.08, 0.08, 0.15), (0.85, 0.15)))
    response = graph.call(SegmentObject.Request(cloud=kinect_cloud(scene.points, 4.0),
                                                use_target_point=True,
                                                target_point=_point(scene.box_center)))
    assert response.error_code == ErrorCode.SUCCESS, response.error_message
    obj = response.object
    plane = np.asarray(obj.support_plane)
    assert plane.shape == (4,) and abs(np.linalg.norm(plane[:3]) - 1) < 1e-9
    assert plane[2] > 0.99 and abs(-plane[3] / plane[2] - scene.table_height) < 0.005
    outline = np.array([[p.x, p.y, p.z] for p in obj.support_outline])
    assert len(outline) >= 3
    np.testing.assert_allclose(outline @ plane[:3] + plane[3], 0.0, atol=1e-9)
    lo, hi = outline[:, :2].min(axis=0), outline[:, :2].max(axis=0)
    assert np.all(lo < scene.box_center[:2]) and np.all(hi > scene.box_center[:2])
    from unicontact_perception.cloud_io import cloud_to_xyz

    clutter = cloud_to_xyz(obj.obstacles, organised=False)
    assert obj.obstacles.header.frame_id == obj.header.frame_id == "base_link"
    assert clutter.shape[0] > 20   # the distractor box ...
    d = box_distance(clutter, np.array([0.85, 0.15, scene.table_height + 0.075]),
                     np.array([0.08, 0.08, 0.15]))
    assert np.max(d) < 0.01
    obj_points = cloud_to_xyz(obj.cloud, organised=False)
    assert np.min(np.linalg.norm(clutter[:, None] - obj_points[None], axis=2)) > 0.02


def _point(xyz):
    from geometry_msgs.msg import Point

    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))
