"""pytest helpers over unicontact_bringup.graph.NodeGraph: start installed nodes once per
module, call their services from a client node in the test process.

    graph = start_graph(tmp_path_factory, [("unicontact_planner", "ik_node", {})], services=[...])
    client = RosClient()                       # rclpy.init + one node + an executor thread
    response = client.call(SynthesizeContacts, "/unicontact/synthesize_contacts", request, 30.0)
    client.close(); graph.stop()

`synthesis_request(cloud, wrench, robot, K, ...)` builds a SynthesizeContacts request from
an ObjectCloud (float32 x y z normal_* cloud, as a task planner would send it).
`Diagnostics(client)` keeps the newest /diagnostics key-values of every node and waits on
predicates over them (e.g. until a node's preloaded model is ready): tests wait on events,
never on time.
"""

from __future__ import annotations

import threading
import time

from unicontact_bringup.graph import NodeGraph, config_file

PLANNER_YAML = config_file("planner.yaml")


def start_graph(log_dir, nodes, services=(), timeout: float = 60.0) -> NodeGraph:
    """nodes: (package, executable, add() keyword arguments) triples; waits for `services`."""
    graph = NodeGraph(log_dir=log_dir)
    try:
        for package, executable, kwargs in nodes:
            graph.add(package, executable, **kwargs)
        if services:
            graph.wait_for_services(services, timeout=timeout)
    except BaseException:
        graph.stop()
        raise
    return graph


class RosClient:
    """One rclpy node in the test process, spun by a background executor thread."""

    def __init__(self, name: str = "test_client") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()
        self._clients = {}

    def client(self, srv_type, name: str):
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
        return self._clients[name]

    def call(self, srv_type, name: str, request, timeout: float = 30.0):
        client = self.client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        assert done.wait(timeout), f"no answer from {name} within {timeout} s"
        return future.result()

    def timed_call(self, srv_type, name: str, request, timeout: float = 30.0):
        start = time.perf_counter()
        response = self.call(srv_type, name, request, timeout)
        return response, (time.perf_counter() - start) * 1e3

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def synthesis_request(cloud, wrench, robot: str, num_contacts: int, **kwargs):
    """A SynthesizeContacts request: cloud (with inward normals), wrench [6] about cloud.com
    (keywords: seed, init, timeout_sec, frame, mu; ros_conversions.fill_synthesis_request)."""
    from unicontact_msgs.srv import SynthesizeContacts
    from unicontact_planner.ros_conversions import fill_synthesis_request

    return fill_synthesis_request(SynthesizeContacts.Request(), cloud, wrench, robot,
                                  num_contacts, **kwargs)


class Diagnostics:
    """The newest /diagnostics values per status name (node), with arrival times."""

    def __init__(self, client: RosClient) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self._lock = threading.Condition()
        self.latest: dict[str, tuple[float, dict[str, str], int]] = {}
        self._sub = client.node.create_subscription(DiagnosticArray, "/diagnostics",
                                                    self._on_msg, 50)
        self._node = client.node

    def _on_msg(self, msg) -> None:
        with self._lock:
            for status in msg.status:
                self.latest[status.name] = (time.monotonic(),
                                            {kv.key: kv.value for kv in status.values},
                                            int.from_bytes(status.level, "little")
                                            if isinstance(status.level, bytes) else int(status.level))
            self._lock.notify_all()

    def node_values(self, suffix: str, since: float = 0.0) -> dict[str, str] | None:
        """Values of the status whose name ends with `suffix` (e.g. " /ik_node"), if one
        arrived after `since` (time.monotonic())."""
        with self._lock:
            for name, (t, values, _level) in self.latest.items():
                if name.endswith(suffix) and t >= since:
                    return values
        return None

    def wait_for(self, suffix: str, predicate, timeout: float, since: float = 0.0) -> dict:
        """Block until the status ending with `suffix` satisfies predicate(values)."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while True:
                for name, (t, values, _level) in self.latest.items():
                    if name.endswith(suffix) and t >= since and predicate(values):
                        return values
                left = deadline - time.monotonic()
                assert left > 0, (f"no /diagnostics from *{suffix} satisfying the predicate "
                                  f"within {timeout} s; newest: "
                                  f"{ {n: v for n, (_, v, _l) in self.latest.items()} }")
                self._lock.wait(min(left, 1.0))

    def close(self) -> None:
        self._node.destroy_subscription(self._sub)


# ----- names (interfaces.md §3) ---------------------------------------------------------
_ARM_COMMANDS = {f"/movo/{side}_{kind}_controller/joint_trajectory"
                 for side in ("right", "left") for kind in ("arm", "gripper")}
_SYNTHESIS = {"publishers": {"/diagnostics"}, "subscriptions": {"/joint_states"},
              "services": {"/unicontact/synthesize_contacts"}}
# Each node's names in the root namespace (interfaces.md §3; segment_object and the stage
# services are the nodes' own), by kind as in unicontact_bringup.graph.endpoint_names.
INTERFACE_NAMES = {
    "segmentation_node": {
        "publishers": {"/unicontact/object", "/unicontact/markers", "/diagnostics"},
        "subscriptions": {"/movo_camera/point_cloud/points", "/joint_states"},
        "services": {"/unicontact/segment_object"}},
    "synthesis_node": {**_SYNTHESIS, "clients": {
        "/unicontact/propose_contacts", "/unicontact/refine_contacts",
        "/unicontact/solve_contact_ik"}},                 # mode distributed
    "synthesis_node (in_process)": _SYNTHESIS,
    "inference_node": {"publishers": {"/diagnostics"},
                       "services": {"/unicontact/propose_contacts"}},
    "refinement_node": {"publishers": {"/diagnostics"},
                        "services": {"/unicontact/refine_contacts"}},
    "ik_node": {"publishers": {"/diagnostics"}, "services": {"/unicontact/solve_contact_ik"}},
    "joint_command_node": {
        "publishers": _ARM_COMMANDS | {"/diagnostics"},
        "subscriptions": {"/joint_states", "/unicontact/object"},
        "services": {"/unicontact/stop"}, "actions": {"/unicontact/execute_contacts"}},
    "sim_arm_driver": {
        "publishers": {"/joint_states", "/movo/head/joint_states",
                       "/movo/linear_actuator/joint_states"} |
                      {f"/movo/{side}_{kind}/joint_states"
                       for side in ("right", "left") for kind in ("arm", "gripper")},
        "subscriptions": _ARM_COMMANDS},
}


def expected_names(node: str, namespace: str = "") -> dict[str, set[str]]:
    """INTERFACE_NAMES[node] for a node started in `namespace`: every name below it but
    /diagnostics, which stays absolute (what aggregators read)."""
    from unicontact_bringup.graph import ENDPOINT_KINDS

    prefix = "/" + namespace.strip("/") if namespace.strip("/") else ""
    names = INTERFACE_NAMES[node]
    return {kind: {n if n == "/diagnostics" else prefix + n for n in names.get(kind, ())}
            for kind in ENDPOINT_KINDS}


def check_node_names(graph, node: str, namespace: str = "", timeout: float = 60.0) -> None:
    """The node `node` (an INTERFACE_NAMES key; its ROS name is the first word) started in
    `namespace` has exactly expected_names(node, namespace): waits until it is discovered
    with all of them, then compares."""
    want = expected_names(node, namespace)
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    got = graph.node_endpoints(f"{ns}/{node.split()[0]}", timeout=timeout, expected=want)
    assert got == want, {k: (sorted(got[k] - want[k]), sorted(want[k] - got[k]))
                         for k in want if got[k] != want[k]}
