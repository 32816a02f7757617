"""`unicontact bench ros`: /unicontact/synthesize_contacts round trip vs the same pipeline
in-process, on a 2048-point sphere (lift 0.2 kg, K = 3).

Starts the installed nodes with unicontact_bringup.graph on a private ROS domain
(localhost only): synthesis_node mode in_process (and, with --mode both, the distributed
graph: synthesis_node + inference_node + refinement_node + ik_node), waits until their
pipelines are built, then, seed by seed (0..N-1, interleaved so that all see the same
machine load), runs the request through a ContactSynthesizer in this process and sends it
to each service. Figures [ms]:
  p50_ms / p95_ms        round trip of the in_process service, seen by the client
  inprocess_p50_ms       ContactSynthesizer.synthesize + to_json in this process
  overhead_ms_p50/p95    round trip - the node's own total (ROS transport, CDR, message
                         <-> core conversion): the ROS cost; target <= 30 ms
  distributed_*          the same for mode distributed (its node total already contains
                         its stage service calls: compare distributed_p50_ms with p50_ms)
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

ROBOT, K, LIFT = "kinova_kg3", 3, (0.0, 0.0, 0.2 * 9.80665, 0.0, 0.0, 0.0)
# The in-process node runs in the namespace bench/in_process: its relative service name
# resolves there, next to the distributed one in the root namespace.
IN_PROCESS = "/bench/in_process/unicontact/synthesize_contacts"
DISTRIBUTED = "/unicontact/synthesize_contacts"


def add_arguments(parser) -> None:
    parser.add_argument("--requests", type=int, default=20, help="requests per service (default 20)")
    parser.add_argument("--points", type=int, default=2048, help="object cloud size (default 2048)")
    parser.add_argument("--mode", choices=("in_process", "both"), default="both",
                        help="also measure the distributed graph (default both)")
    parser.add_argument("--robot", default=ROBOT, help=f"floating hand (default {ROBOT})")


def _percentiles(values) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(np.percentile(a, 50)), float(np.percentile(a, 95))


def _sphere(n: int, seed: int):
    from unicontact_perception.object_cloud import ObjectCloud

    d = np.random.default_rng(seed).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return ObjectCloud.create(0.04 * d, -d, frame="object", com=np.zeros(3))


def run(args) -> dict:
    os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 80))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from unicontact_msgs.srv import SynthesizeContacts

    from unicontact_bringup.graph import NodeGraph, config_file

    from unicontact_planner.pipeline import ContactSynthesizer, SynthesisConfig
    from unicontact_planner.ros_conversions import fill_synthesis_request

    yaml = [config_file("planner.yaml")]
    preload = {"preload_robots": args.robot}
    cloud = _sphere(args.points, args.seed)
    services = {"in_process": IN_PROCESS}
    graph = NodeGraph(log_dir=tempfile.mkdtemp(prefix="bench_ros_"))
    context = rclpy.Context()
    try:
        graph.add("unicontact_planner", "synthesis_node", namespace="bench/in_process",
                  params_files=yaml, params={"mode": "in_process", **preload})
        if args.mode == "both":
            services["distributed"] = DISTRIBUTED
            graph.add("unicontact_planner", "synthesis_node", params_files=yaml,
                      params={"ik_timeout_s": 300.0})
            graph.add("unicontact_planner", "inference_node", params_files=yaml, params=preload)
            graph.add("unicontact_planner", "refinement_node", params_files=yaml)
            graph.add("unicontact_planner", "ik_node", params_files=yaml, params=preload)
        graph.wait_for_services(list(services.values()), timeout=120.0)
        local = ContactSynthesizer(args.robot, SynthesisConfig())  # built while the nodes build

        rclpy.init(context=context)
        node = rclpy.create_node("bench_ros_client", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        threading.Thread(target=executor.spin, daemon=True).start()
        clients = {m: node.create_client(SynthesizeContacts, s) for m, s in services.items()}

        def call(mode, req, timeout=600.0):
            done = threading.Event()
            future = clients[mode].call_async(req)
            future.add_done_callback(lambda _: done.set())
            return future.result() if done.wait(timeout) else None

        def request(seed):
            return fill_synthesis_request(SynthesizeContacts.Request(), cloud, LIFT, args.robot, K,
                                          seed=seed)

        for mode in services:
            clients[mode].wait_for_service(timeout_sec=30.0)
            warm_until = time.monotonic() + 900.0
            while True:  # warm-up: until the pipeline is built (TIMED_OUT in "setup" before)
                response = call(mode, request(0))
                if response is None:
                    raise TimeoutError(f"{services[mode]} gave no answer")
                if response.failed_stage not in ("setup", "ik") or \
                        response.error_code != -5 or time.monotonic() > warm_until:
                    break
        figures: dict[str, float | int | list] = {"robot": args.robot, "points": args.points,
                                                 "requests": args.requests}
        # Interleaved (seed by seed: local, then each service) so that all see the same
        # machine load; the overhead is per request: round trip - the node's own total.
        local_ms, trips = [], {m: ([], [], []) for m in services}
        for seed in range(args.requests):
            t = time.perf_counter()
            local.synthesize(cloud, LIFT, num_contacts=K, seed=seed).to_json()
            local_ms.append((time.perf_counter() - t) * 1e3)
            for mode, (round_trip, overhead, ok) in trips.items():
                t = time.perf_counter()
                response = call(mode, request(seed))
                round_trip.append((time.perf_counter() - t) * 1e3)
                total = dict(zip(response.stage_names, response.stage_times_ms)).get("total", 0.0)
                overhead.append(round_trip[-1] - total)
                ok.append(response.error_code == 1)
        figures["inprocess_p50_ms"], figures["inprocess_p95_ms"] = _percentiles(local_ms)
        for mode, (round_trip, overhead, ok) in trips.items():
            prefix = "" if mode == "in_process" else "distributed_"
            figures[f"{prefix}p50_ms"], figures[f"{prefix}p95_ms"] = _percentiles(round_trip)
            (figures[f"{prefix}overhead_ms_p50"],
             figures[f"{prefix}overhead_ms_p95"]) = _percentiles(overhead)
            figures[f"{prefix}successes"] = int(sum(ok))
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        graph.stop()
    lines = [f"{args.robot}, {args.points}-point sphere, lift, K={K}, {args.requests} requests "
             "per service [ms]",
             f"  in-process pipeline        p50 {figures['inprocess_p50_ms']:8.1f}  p95 {figures['inprocess_p95_ms']:8.1f}",
             f"  service in_process  round trip p50 {figures['p50_ms']:8.1f}  p95 {figures['p95_ms']:8.1f}"
             f"  ROS overhead p50 {figures['overhead_ms_p50']:6.1f}  p95 {figures['overhead_ms_p95']:6.1f}"
             f"  ({figures['successes']}/{args.requests} ok)"]
    if "distributed_p50_ms" in figures:
        lines.append(f"  service distributed round trip p50 {figures['distributed_p50_ms']:8.1f}  p95 "
                     f"{figures['distributed_p95_ms']:8.1f}  ROS overhead p50 "
                     f"{figures['distributed_overhead_ms_p50']:6.1f}  p95 "
                     f"{figures['distributed_overhead_ms_p95']:6.1f}  ({figures['distributed_successes']}"
                     f"/{args.requests} ok)")
    figures["lines"] = lines
    return figures
