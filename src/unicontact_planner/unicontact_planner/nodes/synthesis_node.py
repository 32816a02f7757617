"""synthesis_node: the task planner's service /unicontact/synthesize_contacts.

    ros2 run unicontact_planner synthesis_node --ros-args --params-file planner.yaml

Service  /unicontact/synthesize_contacts  unicontact_msgs/srv/SynthesizeContacts
In       /joint_states  sensor_msgs/JointState (MOVO head + torso: cloud -> base_link)
Out      /diagnostics   (requests, failures, stage times, joint state age)
Parameter `mode` (read-only):
  in_process   the pipeline (ContactSynthesizer) runs inside this node;
  distributed  segmentation here, then ProposeContacts -> RefineContacts -> SolveContactIK
               over ROS (inference_node, refinement_node, ik_node) with per-call timeouts,
               the next proposal on a refinement / IK failure (distributed.py).
Requests are answered one at a time (a mutually exclusive group); the service calls of
the distributed mode complete on other executor threads (their own callback group), so
the request callback waits on futures with timeouts and never deadlocks. Request
handling: synthesis_request.py; the result equals SynthesisResult.to_json() as messages.
"""

from __future__ import annotations

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from unicontact_msgs.srv import SynthesizeContacts

from ..pipeline import SynthesisConfig
from .common import (RELIABLE, STATE_QOS, DiagnosticsPublisher, Param, StageStats,
                     declare_parameters, main as run_node)
from .synthesis_request import HEAD_JOINTS, JointStateCache, handle_request
from .synthesizers import SynthesizerCache, with_budget

_D = SynthesisConfig()
PARAMS = {
    "mode": Param("in_process", "in_process: pipeline in this node; distributed: call the "
                  "inference / refinement / IK services", choices=("in_process", "distributed")),
    "init": Param(_D.init, "default initializer of requests with init ''",
                  choices=("heuristic", "random", "network")),
    "time_budget_s": Param(_D.time_budget_s, "default refine + IK budget per request [s]", 0.05, 600.0),
    "num_regions": Param(_D.num_regions, "S, contact regions", 1, 62),
    "friction_margin": Param(_D.friction_margin, "forces planned in the cones of mu x (1 - margin) "
                             "(in_process; distributed: the inference / refinement nodes' own)",
                             0.0, 0.9),
    "max_region_sets": Param(_D.max_region_sets, "feasible region sets tried", 1, 10000),
    "proposals_per_set": Param(_D.proposals_per_set, "initializer proposals per region set", 1, 1000),
    "max_points": Param(_D.max_points, "larger clouds are subsampled to this many", 16, 1_000_000),
    "preload_robots": Param("", "comma-separated robots whose pipeline is built at start-up"),
    "joint_state_max_age_s": Param(0.5, "MOVO: older /joint_states -> ROBOT_STATE_STALE [s]", 0.001, 3600.0),
    "torso_quantum_m": Param(0.001, "MOVO: torso value rounding of cached arm models [m]", 1e-6, 0.05),
    "head_quantum_rad": Param(0.05, "MOVO: head pan/tilt rounding of cached arm models [rad]", 1e-6, 0.5),
    "diagnostics_period_s": Param(1.0, "/diagnostics period [s]", 0.05, 60.0),
    # distributed mode
    "propose_service": Param("/unicontact/propose_contacts", "ProposeContacts service"),
    "refine_service": Param("/unicontact/refine_contacts", "RefineContacts service"),
    "ik_service": Param("/unicontact/solve_contact_ik", "SolveContactIK service"),
    "service_wait_s": Param(5.0, "wait for a stage service to appear [s]", 0.0, 600.0),
    "propose_timeout_s": Param(10.0, "ProposeContacts call timeout [s]", 0.01, 600.0),
    "refine_timeout_s": Param(10.0, "RefineContacts call timeout [s]", 0.01, 600.0),
    "ik_timeout_s": Param(30.0, "SolveContactIK call timeout (first call may build a robot) [s]",
                          0.01, 600.0),
}


class SynthesisNode(Node):
    def __init__(self) -> None:
        super().__init__("synthesis_node")
        self.p = declare_parameters(self, PARAMS)
        self.config = SynthesisConfig(init=self.p["init"], time_budget_s=self.p["time_budget_s"],
                                      num_regions=self.p["num_regions"],
                                      friction_margin=self.p["friction_margin"],
                                      max_region_sets=self.p["max_region_sets"],
                                      proposals_per_set=self.p["proposals_per_set"],
                                      max_points=self.p["max_points"])
        self.stats = StageStats()
        self.joints = JointStateCache()
        self.create_subscription(JointState, "/joint_states", self._on_joint_state, STATE_QOS,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        if self.p["mode"] == "in_process":
            self.synthesizers = SynthesizerCache(self.config, logger=self.get_logger())
            robots = [r.strip() for r in self.p["preload_robots"].split(",") if r.strip()]
            if robots:
                self.synthesizers.preload(robots)
            self._solve = self._solve_in_process
        else:
            from .distributed import DistributedSynthesis
            self.distributed = DistributedSynthesis(self, self.config, self.p)
            self._solve = self.distributed.solve
        self.create_service(SynthesizeContacts, "/unicontact/synthesize_contacts", self._on_request,
                            qos_profile=RELIABLE, callback_group=MutuallyExclusiveCallbackGroup())
        self.diagnostics = DiagnosticsPublisher(self, self.stats, self.p["diagnostics_period_s"],
                                                extra=self._diagnostic_values)
        self.get_logger().info(f"synthesis_node ready (mode {self.p['mode']})")

    def _on_joint_state(self, msg: JointState) -> None:
        if len(msg.name) == len(msg.position):
            self.joints.update(msg.name, msg.position)

    def _solve_in_process(self, task, robot: str, locked: dict | None) -> dict:
        synth = with_budget(self.synthesizers.get(robot, task.contact_frames, locked), task.budget_s)
        result = synth.synthesize(task.cloud, task.wrench, num_contacts=task.num_contacts,
                                  seed=task.seed, init=task.init or None, mu=task.mu)
        return result.to_json()

    def _on_request(self, request, response):
        response, result = handle_request(
            request, response, self._solve, default_budget_s=self.p["time_budget_s"],
            joints=self.joints, max_joint_age_s=self.p["joint_state_max_age_s"],
            quantum=(self.p["torso_quantum_m"], self.p["head_quantum_rad"]),
            logger=self.get_logger())
        self.stats.record(result["status"], result.get("timing_ms", {}))
        if result["status"] != "SUCCESS":
            self.get_logger().info(f"request for {request.robot!r}: {result['status']} "
                                   f"({result.get('failed_stage', '')}): {result.get('message', '')}")
        return response

    def _diagnostic_values(self) -> list[tuple[str, str]]:
        kv = [("mode", self.p["mode"]), ("joint_state_messages", str(self.joints.messages))]
        kv += [(f"{name}_age_s", f"{self.joints.age(name):.3f}") for name in HEAD_JOINTS]
        return kv


def main(args=None) -> int:
    return run_node(SynthesisNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
