"""The node graph a bag is replayed into, for the demo and the replay regression tests.

    with NodeGraph(log_dir=...) as graph:
        start_replay_graph(graph, bag)      # separate processes, installed executables
        ... BagPlayer(ReplayOptions(exclude=["/joint_states"], ...)).play(bag)

Nodes (params from unicontact_bringup/config/*.yaml, with replay overrides):
  segmentation_node   continuous: false (objects only on request, so the recorded
                      /unicontact/object is the one each task used); cloud_reliability:
                      reliable (the player publishes reliably; no lost 16 MB frames);
                      stale_timeout_s 5 (a bag snippet holds only a frame or two)
  synthesis_node      mode in_process (default) or distributed (+ inference_node,
                      refinement_node, ik_node); time_budget_s 60 (the pipeline's cap:
                      its work budget decides, a success returns early); no preload by default: MOVO models
                      are keyed by the head/torso joints of /joint_states, which a
                      preload does not know, so the first request builds its own
  joint_command_node  the ExecuteContacts action
  sim_arm_driver      MOVO's arm controllers: starts at the bag's first /joint_states
                      (arms, fingers, torso, head), so the bag's /joint_states must not be
                      played as well (exclude it): the simulated robot is the state source.
"""

from __future__ import annotations

from pathlib import Path

from .graph import NodeGraph, config_file

READY_SERVICES = ("/unicontact/segment_object", "/unicontact/synthesize_contacts",
                  "/unicontact/execute_contacts/_action/send_goal")


def initial_state(bag: str | Path) -> dict:
    """sim_arm_driver parameters from the bag's first /joint_states ({} if none)."""
    from unicontact_control.arms import ARM_JOINT_SUFFIXES, FINGER_JOINT_SUFFIXES

    from .bags.bagio import BagReader

    for m in BagReader(bag).messages(topics=["/joint_states"]):
        js = m.deserialize()
        q = dict(zip(js.name, js.position))
        params = {}
        for side in ("right", "left"):
            for kind, suffixes in (("arm", ARM_JOINT_SUFFIXES), ("gripper", FINGER_JOINT_SUFFIXES)):
                names = [f"{side}_{s}" for s in suffixes]
                if all(n in q for n in names):
                    params[f"initial_positions.{side}_{kind}"] = [float(q[n]) for n in names]
        for joint in ("linear_joint", "pan_joint", "tilt_joint"):
            if joint in q:
                params[joint] = float(q[joint])
        return params
    return {}


def start_replay_graph(graph: NodeGraph, bag: str | Path | None = None, *,
                       mode: str = "in_process", robots: str = "",
                       time_budget_s: float = 60.0, cloud_topic: str | None = None,
                       timeout_s: float = 120.0) -> None:
    """Start the nodes (module doc) and wait until their services are up."""
    perception, planner, control = (config_file(n) for n in
                                    ("perception.yaml", "planner.yaml", "control.yaml"))
    seg = {"continuous": False, "cloud_reliability": "reliable", "stale_timeout_s": 5.0}
    if cloud_topic:
        seg["cloud_topic"] = cloud_topic
    graph.add("unicontact_perception", "segmentation_node", params_files=[perception],
              params=seg)
    graph.add("unicontact_control", "sim_arm_driver", params_files=[control],
              params=initial_state(bag) if bag else {})
    graph.add("unicontact_control", "joint_command_node", params_files=[control])
    synth = {"mode": mode, "time_budget_s": float(time_budget_s)}
    if mode == "in_process" and robots:
        synth["preload_robots"] = robots
    else:
        for name in ("inference_node", "refinement_node", "ik_node"):
            graph.add("unicontact_planner", name, params_files=[planner])
    graph.add("unicontact_planner", "synthesis_node", params_files=[planner], params=synth)
    graph.wait_for_services(READY_SERVICES, timeout=timeout_s)
