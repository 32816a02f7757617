"""`unicontact bench segmentation_node`: latency of the running node on QHD Kinect frames.

Starts the installed segmentation_node (bringup perception.yaml, continuous mode) as a
process, publishes a synthetic 960 x 540 organised x y z rgb table-top scene (a box on a
table, kinect_model.render with its depth-noise model, head tilted down 0.7 rad, the tilt
sent on /joint_states) on its cloud topic and times publish -> /unicontact/object with
that frame's stamp (end to end: transport of the 8 MB cloud, extraction, segmentation,
publication). Main timing: single frames, one at a time. Then a stream at --rate Hz for
--stream-seconds: frames processed vs sent (the rest dropped, newest-first by design), the
latency of the processed ones and the staleness of what was delivered (how many newer
frames had been published by then: a backlog would make it grow), and objects still
arriving after the stream stopped. Top-level imports stay light (the CLI imports this).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

TILT = -0.7  # [rad] head pitched down at the table
FRAME = "movo_camera_color_optical_frame"
STAGES = ("processing", "extract", "segment", "publish")  # the node's own timings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=20, help="single-frame samples (20)")
    parser.add_argument("--rate", type=float, default=30.0, help="stream rate [Hz] (30)")
    parser.add_argument("--stream-seconds", type=float, default=5.0, help="stream length (5)")
    parser.add_argument("--reliability", choices=("reliable", "best_effort"),
                        default="reliable", help="camera topic QoS (default reliable: Fast "
                        "DDS over UDP loses most best-effort 8 MB samples)")
    parser.add_argument("--params", help="params file (default: bringup perception.yaml)")
    parser.add_argument("--no-noise", dest="noise", action="store_false",
                        help="render without the Kinect noise model (default: with)")


def _percentiles(samples: list[float]) -> tuple[float, float]:
    import numpy as np

    if not samples:
        return float("nan"), float("nan")
    return float(np.percentile(samples, 50)), float(np.percentile(samples, 95))


def run(args: argparse.Namespace) -> dict:
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import numpy as np
    import rclpy
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from sensor_msgs.msg import JointState, PointCloud2
    from unicontact_msgs.msg import SegmentedObject
    from unicontact_msgs.srv import SegmentObject

    from unicontact_perception import kinect_model as km
    from unicontact_perception.cloud_io import build_cloud
    from unicontact_perception.ros_conversions import fill_point_cloud2
    from unicontact_perception.scene import camera_pose_in_base

    exe = Path(get_package_prefix("unicontact_perception")) / "lib/unicontact_perception" \
        / "segmentation_node"
    params = args.params or str(Path(get_package_share_directory("unicontact_bringup"))
                                / "config" / "perception.yaml")
    box = km.SceneItem("box", (0.16, 0.10, 0.12), (0.80, -0.10))
    noise = km.NoiseModel() if args.noise else km.NoiseModel.off()
    kinect = km.render(km.tabletop_scene(box), km.QHD, camera_pose_in_base(FRAME, tilt=TILT),
                       noise, rng=int(getattr(args, "seed", 0)))
    p, rgb = kinect.points, kinect.rgb.view(np.float32)
    frame = fill_point_cloud2(PointCloud2(), build_cloud(
        {"x": p[..., 0], "y": p[..., 1], "z": p[..., 2], "rgb": rgb}, frame_id=FRAME))
    override = Path(tempfile.mkdtemp()) / "bench.yaml"
    override.write_text("segmentation_node:\n  ros__parameters:\n    continuous: true\n"
                        "    processing_rate_hz: 60.0\n    diagnostics_period_s: 0.1\n"
                        f"    cloud_reliability: {args.reliability}\n")
    proc = subprocess.Popen([str(exe), "--ros-args", "--params-file", params, "--params-file",
                             str(override)], stdout=subprocess.DEVNULL)
    rclpy.init()
    node = rclpy.create_node("segmentation_bench")
    arrivals: dict[float, float] = {}  # frame stamp -> arrival time of its object
    order: list[float] = []

    def on_object(msg):
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        arrivals[round(stamp, 6)] = time.monotonic()
        order.append(round(stamp, 6))

    node.create_subscription(SegmentedObject, "/unicontact/object", on_object, QoSProfile(depth=50))
    diag: list = []  # (arrival, {key: value}) of the node's /diagnostics
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diag.append(
        (time.monotonic(), {kv.key: kv.value for kv in m.status[0].values})), QoSProfile(depth=50))
    cloud_qos = QoSProfile(depth=1) if args.reliability == "reliable" else qos_profile_sensor_data
    pub = node.create_publisher(PointCloud2, "/movo_camera/point_cloud/points", cloud_qos)
    joints = node.create_publisher(JointState, "/joint_states", 10)

    def spin_for(seconds: float, until=lambda: False) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            rclpy.spin_once(node, timeout_sec=0.01)
        return until()

    def publish(stamp: float) -> float:
        frame.header.stamp.sec, frame.header.stamp.nanosec = int(stamp), int(round(stamp % 1 * 1e9))
        t = time.monotonic()
        pub.publish(frame)
        return t

    try:
        client = node.create_client(SegmentObject, "/unicontact/segment_object")
        if not client.wait_for_service(timeout_sec=30.0):
            raise RuntimeError("segmentation_node did not start")
        spin_for(10.0, lambda: pub.get_subscription_count() > 0
                 and joints.get_subscription_count() > 0)
        joints.publish(JointState(name=["linear_joint", "pan_joint", "tilt_joint"],
                                  position=[0.0, 0.0, TILT]))
        spin_for(0.5)
        single, lost, stages = [], 0, []
        for i in range(args.frames + 1):  # the first is a warm-up
            stamp = 1000.0 + i
            t0 = publish(stamp)
            if spin_for(10.0, lambda: stamp in arrivals):
                spin_for(1.0, lambda: diag and diag[-1][0] > arrivals[stamp])
                if i:
                    single.append((arrivals[stamp] - t0) * 1e3)
                    stages.append({k: float(diag[-1][1][f"{k}_ms"]) for k in STAGES})
            else:
                lost += 1
            spin_for(0.2)
        sent, published_at = [], {}
        n_frames = int(args.stream_seconds * args.rate)
        t_start, k = time.monotonic(), 0
        for k in range(n_frames):
            stamp = round(2000.0 + k / 1000.0, 6)
            published_at[stamp] = publish(stamp)
            sent.append(stamp)
            spin_for(max(0.0, t_start + (k + 1) / args.rate - time.monotonic()))
        t_stop = time.monotonic()
        spin_for(5.0)
        got = [s for s in order if s in published_at]
        stream_ms = [(arrivals[s] - published_at[s]) * 1e3 for s in got]
        behind = [sum(1 for s2 in sent if published_at[s2] <= arrivals[s]) - 1 - sent.index(s)
                  for s in got]
        late = [s for s in got if arrivals[s] > t_stop + 1e-3 + max(single or [0]) / 1e3 + 0.5]
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    load = os.getloadavg()[0]  # a shared machine: say how busy it was
    p50, p95 = _percentiles(single)
    s50, s95 = _percentiles(stream_ms)
    b50, b95 = _percentiles([float(b) for b in behind])
    inside = {k: _percentiles([st[k] for st in stages])[0] for k in STAGES}
    lines = [f"segmentation_node on QHD {p.shape[1]}x{p.shape[0]} frames ({args.reliability}, "
             f"{len(frame.data) / 1e6:.1f} MB each, noise {'on' if args.noise else 'off'})",
             f"single frames: {len(single)} timed, {lost} lost; publish -> object p50 "
             f"{p50:.1f} ms, p95 {p95:.1f} ms; inside the node p50: "
             + ", ".join(f"{k} {v:.1f} ms" for k, v in inside.items()),
             f"stream {args.rate:g} Hz for {args.stream_seconds:g} s: {len(got)} of {len(sent)} "
             f"frames processed ({len(sent) - len(got)} dropped), latency p50 {s50:.1f} ms "
             f"p95 {s95:.1f} ms, newer frames already sent at delivery p50 {b50:.0f} p95 "
             f"{b95:.0f}, objects after the stream ended: {len(late)}",
             f"1-min load average at the end: {load:.1f}"]
    return {"p50_ms": p50, "p95_ms": p95, "single_frames": len(single), "lost": lost,
            "node_p50_ms": inside,
            "stream": {"rate_hz": args.rate, "sent": len(sent), "processed": len(got),
                       "dropped": len(sent) - len(got), "latency_p50_ms": s50,
                       "latency_p95_ms": s95, "frames_behind_p50": b50,
                       "frames_behind_p95": b95, "late_objects": len(late),
                       "in_order": bool(all(a < b for a, b in zip(got, got[1:])))},
            "points": int(p.shape[0] * p.shape[1]), "reliability": args.reliability,
            "noise": bool(args.noise), "load_average_1min": load,
            "lines": lines}
