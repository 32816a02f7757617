"""`unicontact demo`: the whole graph on the bundled bag, with a live log and a figure.

Starts the node graph as separate processes (replay_graph: segmentation, in-process
synthesis, joint commands, the sim arm driver seeded from the bag), plays the bundled bag
(bags/ball_lift: MOVO's Kinect sees a ball on a table; one task request: lift it with
two fingers of the right arm, execute), records the outputs bag DIR/outputs (segmented object, solution,
trajectories, joint states) and draws DIR/demo.png. Exit status 0 when the task succeeded.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

DEMO_BAG = "ball_lift"


def bundled_bag(name: str = DEMO_BAG) -> Path:
    """The installed share/unicontact_bringup/bags/NAME, else the source tree's copy."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("unicontact_bringup")) / "bags" / name)
    except (ImportError, LookupError):
        pass
    candidates.append(Path(__file__).resolve().parents[1] / "bags" / name)
    for path in candidates:
        if (path / "metadata.yaml").is_file():
            return path
    raise FileNotFoundError(f"bundled bag '{name}' not found in {[str(c) for c in candidates]}")


def run_demo(out: Path, bag: Path | None = None, log=print, mode: str = "in_process") -> int:
    from .bags.replay import BagPlayer, ReplayOptions
    from .bags.scene_bag import CLOUD_TOPIC
    from .demo_plot import write_demo_png
    from .graph import NodeGraph
    from .replay_graph import start_replay_graph

    t_start = time.monotonic()
    _private_ros_domain(log)
    bag = Path(bag) if bag else bundled_bag()
    out = Path(out)
    outputs = out / "outputs"
    if outputs.exists():  # a previous demo's outputs: rosbag2 never overwrites, so clear it
        shutil.rmtree(outputs)
    out.mkdir(parents=True, exist_ok=True)
    log(f"[demo] bag {bag}")
    with NodeGraph(log_dir=out / "logs") as graph:
        log(f"[demo] starting the graph ({mode} synthesis, sim arm driver); node logs in "
            f"{graph.log_dir}")
        start_replay_graph(graph, bag, mode=mode)
        log(f"[demo] graph up in {time.monotonic() - t_start:.1f} s; playing the bag")
        options = ReplayOptions(exclude=["/joint_states"], record=outputs, log=log,
                                wait_for=[CLOUD_TOPIC])
        outcomes = BagPlayer(options).play(bag)
        stopped = graph.stop()
    log(f"[demo] outputs bag {outputs}")
    drawn = write_demo_png(bag, outputs, out / "demo.png",
                           title=_title(outcomes))
    log(f"[demo] figure {out / 'demo.png'} ({', '.join(f'{k} {v}' for k, v in drawn.items())})")
    ok = bool(outcomes) and all(o.success for o in outcomes)
    crashed = {n: c for n, c in stopped.items() if c not in (0, None, -2, -15)}
    if crashed:
        log(f"[demo] nodes that did not exit cleanly: {crashed}")
    log(f"[demo] {'done' if ok else 'FAILED'} in {time.monotonic() - t_start:.1f} s")
    return 0 if ok else 1


def _private_ros_domain(log) -> None:
    """Keep the demo's graph to itself: unless ROS_DOMAIN_ID is set, a domain derived from
    the process id, discovery on this host only (a stray node elsewhere on domain 0 must not
    answer the demo's service calls)."""
    if not os.environ.get("ROS_DOMAIN_ID"):
        # 90-101: clear of the tests' 10-89, inside Linux's safe 0-101
        os.environ["ROS_DOMAIN_ID"] = str(90 + os.getpid() % 12)
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        log(f"[demo] ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} (set ROS_DOMAIN_ID to choose)")


def _title(outcomes) -> str:
    if not outcomes:
        return "unicontact demo: no task ran"
    o = outcomes[0]
    state = "succeeded" if o.success else f"failed at {o.stage or o.execute_phase} ({o.error_code})"
    return f"unicontact demo: task '{o.id}' {state}; arm {o.arm or '-'}; {len(o.contacts)} contacts"
