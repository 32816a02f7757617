"""`unicontact bench scene`: latency of scene.extract_object on QHD Kinect frames.

The frames of `bench segmentation_node` (a 0.16 x 0.10 x 0.12 m box on a table,
kinect_model.render at 960 x 540 with its depth-noise model or without, head tilted down
0.7 rad), as x y z rgb PointCloud2-like messages; extract_object called in-process on
--frames of them (several noise seeds, one warm-up call), no mask (the largest cluster).
Reports wall-clock p50 / p95 and the process CPU time p50 (on a shared machine the wall
time mostly measures the load), and the extracted size against the truth.
Top-level imports stay light (the CLI imports this).
"""

from __future__ import annotations

import argparse
import os
import time

TILT = -0.7  # [rad] head pitched down at the table
FRAME = "movo_camera_color_optical_frame"
BOX = (0.16, 0.10, 0.12)  # [m]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=20, help="timed calls (20)")
    parser.add_argument("--no-noise", dest="noise", action="store_false",
                        help="render without the Kinect noise model (default: with)")


def run(args: argparse.Namespace) -> dict:
    import numpy as np

    from .. import kinect_model as km
    from ..cloud_io import build_cloud
    from ..scene import SceneConfig, camera_pose_in_base, extract_object

    T = camera_pose_in_base(FRAME, tilt=TILT)
    scene = km.tabletop_scene(km.SceneItem("box", BOX, (0.80, -0.10)))
    noise = km.NoiseModel() if args.noise else km.NoiseModel.off()
    seed = int(getattr(args, "seed", 0))
    frames = []
    for k in range(min(5, max(1, args.frames))):
        f = km.render(scene, km.QHD, T, noise, rng=seed + k)
        p = f.points
        frames.append(build_cloud({"x": p[..., 0], "y": p[..., 1], "z": p[..., 2],
                                   "rgb": f.rgb.view(np.float32)}, frame_id=FRAME))
    config = SceneConfig(tilt=TILT)
    extract_object(frames[0], config)  # warm-up (imports, allocator)
    wall, cpu, sizes = [], [], []
    for i in range(args.frames):
        t0, c0 = time.perf_counter(), time.process_time()
        obj = extract_object(frames[i % len(frames)], config)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        q = obj.cloud.points
        lo, hi = np.percentile(q, [1.0, 99.0], axis=0)
        top = hi[2] + (obj.plane[0] * q[:, 0].mean() + obj.plane[1] * q[:, 1].mean()
                       + obj.plane[3]) / obj.plane[2]
        sizes.append([hi[0] - lo[0], hi[1] - lo[1], top])
    load = os.getloadavg()[0]
    p50, p95 = (float(v) for v in np.percentile(wall, [50, 95]))
    cpu50 = float(np.percentile(cpu, 50))
    size = np.mean(sizes, axis=0)
    n = frames[0].height * frames[0].width
    lines = [f"extract_object on QHD {frames[0].width}x{frames[0].height} frames "
             f"(noise {'on' if args.noise else 'off'}), {args.frames} calls",
             f"wall p50 {p50:.1f} ms, p95 {p95:.1f} ms; process CPU p50 {cpu50:.1f} ms",
             "object 1..99 % extent / top above plane [m]: "
             + " x ".join(f"{v:.3f}" for v in size) + f" (truth {BOX})",
             f"1-min load average at the end: {load:.1f}"]
    return {"p50_ms": p50, "p95_ms": p95, "cpu_p50_ms": cpu50, "frames": args.frames,
            "points": int(n), "noise": bool(args.noise), "object_size_m": size.tolist(),
            "load_average_1min": load, "lines": lines}
