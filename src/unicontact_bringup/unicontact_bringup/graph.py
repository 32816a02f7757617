"""A small process launcher for the UniContact node graph (the `launch` package is not
available here; on the robot use the thin files in launch/).

    from unicontact_bringup.graph import NodeGraph, config_file

    with NodeGraph(log_dir="/tmp/graph") as graph:          # stop() on exit
        graph.add("unicontact_planner", "synthesis_node",
                  params_files=[config_file("planner.yaml")],
                  params={"mode": "in_process"},              # -p overrides (after the files)
                  remaps={"joint_states": "/joint_states"},   # -r old:=new
                  namespace="in_process")                     # -r __ns:=/in_process
        # node names are relative: the namespace moves them (no remaps needed)
        graph.wait_for_services(["/in_process/unicontact/synthesize_contacts"],
                                timeout=60.0)                 # raises GraphError
        ...
        print(graph["in_process_synthesis_node"].log_text())   # key: [ns_]name

- `add(package, executable, ...)` starts `<prefix>/lib/<package>/<executable>` (prefix from
  the ament index, i.e. AMENT_PREFIX_PATH) as a subprocess with
  `--ros-args [-r __node:=NAME] [--params-file F]... [-p k:=v]... [-r old:=new]...`,
  stdout + stderr to `<log_dir>/<name>.log`; returns a `ManagedNode` (.process, .log_path,
  .alive, .returncode, .wait(timeout), .log_text()). The environment is inherited (so a
  test's ROS_DOMAIN_ID reaches the nodes) plus `env` overrides.
- `wait_for_services(names, timeout)` / `wait_for_topics(names, timeout)` poll the ROS
  graph from a private rclpy context (so the caller's rclpy.init state is untouched);
  they raise GraphError early, with the log tail, if a node process exits meanwhile.
- `node_endpoints(fqn, timeout, expected)`: the topic / service / action names one node
  has (`endpoint_names`), once they include `expected` (the same way).
- `stop(timeout)`: SIGINT to every node, then SIGTERM, then SIGKILL, each after `timeout`
  seconds; returns {name: returncode}. Also run at interpreter exit.
- `restart(name)`: start a node again with the command it was started with (after it
  died or was killed: fault tests); the old process is killed first if still running.
"""

from __future__ import annotations

import atexit
import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

__all__ = ["NodeGraph", "ManagedNode", "GraphError", "find_executable", "config_file",
           "endpoint_names", "ENDPOINT_KINDS"]

ENDPOINT_KINDS = ("publishers", "subscriptions", "services", "clients", "actions")
# Every node's infrastructure, not the node's interface
_INFRASTRUCTURE = {"/rosout", "/parameter_events"}


class GraphError(RuntimeError):
    """A node could not be started, exited early, or the graph did not come up in time."""


def find_executable(package: str, executable: str) -> Path:
    """`<prefix>/lib/<package>/<executable>` of an installed package (ros2 run's lookup)."""
    prefixes: list[str] = []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
        try:
            prefixes.append(get_package_prefix(package))
        except PackageNotFoundError:
            pass
    except ImportError:  # no ament_index_python: walk AMENT_PREFIX_PATH ourselves
        pass
    prefixes += [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        path = Path(prefix) / "lib" / package / executable
        if path.is_file() and os.access(path, os.X_OK):
            return path
    raise GraphError(f"executable '{executable}' of package '{package}' not found under "
                     f"lib/{package} of {prefixes or 'AMENT_PREFIX_PATH (empty)'}")


def config_file(name: str) -> Path:
    """A params file of unicontact_bringup: the installed share/ copy, else the source."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory("unicontact_bringup")) / "config" / name
        if path.is_file():
            return path
    except (ImportError, LookupError):
        pass
    path = Path(__file__).resolve().parents[1] / "config" / name
    if not path.is_file():
        raise GraphError(f"params file {name} not found in unicontact_bringup/config")
    return path


def endpoint_names(probe, node_fqn: str) -> dict[str, set[str]]:
    """{kind: names} of node `node_fqn` as `probe` (an rclpy node) sees it, kinds as in
    ENDPOINT_KINDS: an action's services and topics (<name>/_action/...) are the one name
    under "actions"; the node's private names (<fqn>/..., e.g. its parameter services) and
    /rosout, /parameter_events are left out. Raises rclpy's NodeNameNonExistentError
    (an RCLError) before the node is discovered."""
    namespace, _, name = node_fqn.rpartition("/")
    namespace = namespace or "/"
    listed = {
        "publishers": probe.get_publisher_names_and_types_by_node(name, namespace),
        "subscriptions": probe.get_subscriber_names_and_types_by_node(name, namespace),
        "services": probe.get_service_names_and_types_by_node(name, namespace),
        "clients": probe.get_client_names_and_types_by_node(name, namespace),
    }
    out: dict[str, set[str]] = {kind: set() for kind in ENDPOINT_KINDS}
    for kind, pairs in listed.items():
        for topic, _types in pairs:
            if topic in _INFRASTRUCTURE or topic.startswith(node_fqn + "/"):
                continue
            if "/_action/" in topic:
                if kind in ("services", "publishers"):  # the server side of an action
                    out["actions"].add(topic.split("/_action/")[0])
                continue
            out[kind].add(topic)
    return out


def _param_text(value) -> str:
    """A -p value in YAML syntax (what rcl parses)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_param_text(v) for v in value) + "]"
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    return repr(value)


@dataclass
class ManagedNode:
    name: str
    command: list[str]
    log_path: Path
    process: subprocess.Popen
    _log: object = field(repr=False, default=None)
    env: dict | None = field(repr=False, default=None)

    @property
    def alive(self) -> bool:
        return self.process.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.process.poll()

    def wait(self, timeout: float) -> int:
        """Exit status; raises subprocess.TimeoutExpired if still running after timeout [s]."""
        return self.process.wait(timeout=timeout)

    def log_text(self, tail: int | None = None) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return text[-tail:] if tail else text


class NodeGraph:
    """Node processes started together and stopped together (module doc)."""

    def __init__(self, log_dir: str | Path | None = None, env: Mapping[str, str] | None = None
                 ) -> None:
        self.log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="unicontact_graph_"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = {**os.environ, **(env or {})}
        self.nodes: dict[str, ManagedNode] = {}
        atexit.register(self.stop)

    def __enter__(self) -> NodeGraph:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def __getitem__(self, name: str) -> ManagedNode:
        return self.nodes[name]

    def add(self, package: str, executable: str, *, name: str | None = None,
            namespace: str | None = None, params_files: Iterable[str | Path] = (), params: Mapping[str, object] | None = None,
            remaps: Mapping[str, str] | None = None, args: Iterable[str] = (),
            env: Mapping[str, str] | None = None) -> ManagedNode:
        """Start one node executable now (module doc). `name` (-r __node:=) also names the
        log file; `namespace` (-r __ns:=) prefixes it there ('/ns/name')."""
        label = (namespace.strip("/").replace("/", "_") + "_" if namespace else "") + (name or executable)
        if label in self.nodes:
            raise GraphError(f"a node called '{label}' is already in this graph")
        command = [str(find_executable(package, executable)), *map(str, args), "--ros-args"]
        if name:
            command += ["-r", f"__node:={name}"]
        if namespace:
            command += ["-r", f"__ns:=/{namespace.strip('/')}"]
        for path in params_files:
            if not Path(path).is_file():
                raise GraphError(f"params file not found: {path}")
            command += ["--params-file", str(path)]
        for key, value in (params or {}).items():
            command += ["-p", f"{key}:={_param_text(value)}"]
        for old, new in (remaps or {}).items():
            command += ["-r", f"{old}:={new}"]
        log_path = self.log_dir / f"{label}.log"
        log = log_path.open("w")
        log.write("$ " + " ".join(command) + "\n")
        log.flush()
        node_env = {**self.env, **(env or {})}
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL, env=node_env,
                                   start_new_session=True)  # our signals only, not the tty's
        node = ManagedNode(label, command, log_path, process, log, node_env)
        self.nodes[label] = node
        return node

    def restart(self, label: str) -> ManagedNode:
        """Start node `label` again (same command, log appended); returns the new one."""
        old = self.nodes[label]
        if old.alive:
            old.process.kill()
            old.process.wait(timeout=10.0)
        if old._log is not None and not old._log.closed:
            old._log.close()
        log = old.log_path.open("a")
        log.write(f"\n--- restarted (previous exit {old.returncode}) ---\n$ "
                  + " ".join(old.command) + "\n")
        log.flush()
        process = subprocess.Popen(old.command, stdout=log, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL, env=old.env or self.env,
                                   start_new_session=True)
        node = ManagedNode(label, old.command, old.log_path, process, log, old.env)
        self.nodes[label] = node
        return node

    def check_alive(self) -> None:
        """GraphError naming the first node process that has exited, with its log tail."""
        for node in self.nodes.values():
            if not node.alive:
                raise GraphError(f"node '{node.name}' exited with {node.returncode}; log "
                                 f"{node.log_path}:\n{node.log_text(tail=3000)}")

    def _poll(self, look, timeout: float, what: str):
        """look(probe) -> (result, missing) on a private rclpy context until nothing is
        missing; GraphError when a node exits or after `timeout` [s]."""
        import rclpy
        from rclpy.context import Context

        context = Context()
        rclpy.init(context=context)
        try:
            probe = rclpy.create_node(f"graph_probe_{os.getpid()}", context=context,
                                      enable_rosout=False, start_parameter_services=False)
            deadline = time.monotonic() + timeout
            while True:
                self.check_alive()
                result, missing = look(probe)
                if not missing:
                    return result
                if time.monotonic() > deadline:
                    logs = "\n".join(f"--- {n.name}:\n{n.log_text(tail=1500)}"
                                     for n in self.nodes.values())
                    raise GraphError(f"{what} {missing} did not appear within "
                                     f"{timeout} s\n{logs}")
                time.sleep(0.1)  # rclpy has no graph-change wait for Python (it polls too)
        finally:
            rclpy.try_shutdown(context=context)

    def _wait_for(self, names: Iterable[str], timeout: float, kind: str) -> None:
        wanted = set(names)

        def look(probe):
            listed = (probe.get_service_names_and_types() if kind == "services"
                      else probe.get_topic_names_and_types())
            return None, sorted(wanted - {n for n, _ in listed})

        self._poll(look, timeout, kind)

    def wait_for_services(self, names: Iterable[str], timeout: float = 30.0) -> None:
        """Block until every service name is advertised (GraphError on timeout/exit)."""
        self._wait_for(names, timeout, "services")

    def wait_for_topics(self, names: Iterable[str], timeout: float = 30.0) -> None:
        """Block until every topic name has a publisher or subscriber."""
        self._wait_for(names, timeout, "topics")

    def node_endpoints(self, node_fqn: str, timeout: float = 30.0,
                       expected: Mapping[str, Iterable[str]] | None = None
                       ) -> dict[str, set[str]]:
        """endpoint_names(node_fqn) once the node is discovered with every name of
        `expected` ({kind: names}); GraphError on timeout or a node's exit."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        def look(probe):
            try:
                names = endpoint_names(probe, node_fqn)
            except _rclpy.NodeNameNonExistentError:
                return None, [node_fqn]
            return names, sorted(f"{kind} {n}" for kind, want in (expected or {}).items()
                                 for n in set(want) - names[kind])

        return self._poll(look, timeout, f"endpoints of {node_fqn}:")

    def stop(self, timeout: float = 5.0) -> dict[str, int | None]:
        """SIGINT, then SIGTERM, then SIGKILL (each after `timeout` s); {name: returncode}."""
        running = [n for n in self.nodes.values() if n.alive]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            for node in running:
                try:
                    node.process.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + timeout
            for node in running:
                try:
                    node.process.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
            running = [n for n in running if n.alive]
            if not running:
                break
        for node in self.nodes.values():
            if node._log is not None and not node._log.closed:
                node._log.close()
        return {name: node.returncode for name, node in self.nodes.items()}
