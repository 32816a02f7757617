"""synthesis_node: the task planner's service unicontact/synthesize_contacts.

    ros2 run unicontact_planner synthesis_node --ros-args --params-file planner.yaml

Names are relative (in the root namespace those of interfaces.md §3; /diagnostics absolute):
Service  unicontact/synthesize_contacts  unicontact_msgs/srv/SynthesizeContacts
In       joint_states  sensor_msgs/JointState (MOVO head + torso: cloud -> base_link)
Out      /diagnostics   (requests, failures, stage times, queue, models, joint state age)
Parameter `mode` (read-only):
  in_process   the pipeline (ContactSynthesizer) runs inside this node;
  distributed  segmentation here, then ProposeContacts -> RefineContacts -> SolveContactIK
               over ROS (inference_node, refinement_node, ik_node) with per-call timeouts,
               the next proposal on a refinement / IK failure (distributed.py).
Requests (issue #23): the service callback checks the bounds that need no decoding
(synthesis_request.admit_request: an absurd request is answered INVALID_INPUT at once),
then puts the request in a bounded queue served by `workers` threads
(request_pool.RequestPool; a full queue answers BUSY with a retry hint) and awaits its
answer: the callback is a coroutine, so no executor thread is held while a request
waits or runs, and /diagnostics, /joint_states and further requests are served
meanwhile. The answer comes when the work ends or when the request's deadline
(timeout_sec, 0 = time_budget_s, from arrival) + answer_grace_s passes, whichever is
first (then TIMED_OUT naming the stage the request was in). Pipelines are built on their
own threads (synthesizers.py), so a first request waits for a build at most until its
deadline (TIMED_OUT, failed_stage "setup"; the model is kept for the next one).
Request handling: synthesis_request.py; the result equals SynthesisResult.to_json() as
messages. A request's optional scene (support_plane, obstacles) keeps the robot
scene_clearance_m from it (ik_node's parameter in distributed mode); max_normal_force
caps every contact's pressing force [N].
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.task import Future
from sensor_msgs.msg import JointState
from unicontact_msgs.srv import SynthesizeContacts

from unicontact_perception.deadline import Deadline
from unicontact_perception.nodes.toolkit import (JOINT_STATE_QOS, RELIABLE, Param,
                                                 UniContactNode, run_node)

from ..ik.object_sdf import SCENE_CLEARANCE
from ..pipeline import SynthesisConfig
from ..refine.config import MAX_FRICTION_MARGIN
from .common import DiagnosticsPublisher, StageStats
from .request_pool import RequestPool, Ticket
from .synthesis_request import (HEAD_JOINTS, Answer, JointStateCache, admit_request,
                                busy_result, error_answer, run_request, timeout_result)
from .synthesizers import SynthesizerCache

_D = SynthesisConfig()
PARAMS = (
    Param("mode", "in_process", "in_process: pipeline in this node; distributed: call the "
          "inference / refinement / IK services", choices=("in_process", "distributed")),
    Param("init", _D.init, "default initializer of requests with init ''",
          choices=("heuristic", "random", "network")),
    Param("time_budget_s", _D.time_budget_s, "default time budget of a request with "
          "timeout_sec 0, from its arrival [s]", 0.05, 600.0),
    Param("num_regions", _D.num_regions, "S, contact regions", 1, 62),
    Param("friction_margin", _D.friction_margin, "forces planned in the cones of mu x (1 - "
          "margin) (in_process; distributed: refinement_node's own)",
          0.0, MAX_FRICTION_MARGIN),
    Param("max_region_sets", _D.max_region_sets, "feasible region sets tried", 1, 10000),
    Param("proposals_per_set", _D.proposals_per_set, "initializer proposals per region set", 1, 1000),
    Param("max_points", _D.max_points, "larger clouds are subsampled to this many", 16, 1_000_000),
    Param("preload_robots", "", "comma-separated robots whose pipeline is built at start-up"),
    Param("workers", 2, "requests served at once (worker threads)", 1, 64),
    Param("queue_size", 8, "requests waiting for a worker; more are answered BUSY", 0, 1024),
    Param("answer_grace_s", 0.25, "a request's answer comes by its deadline + this [s]",
          0.0, 5.0),
    Param("joint_state_max_age_s", 0.5, "MOVO: older /joint_states -> ROBOT_STATE_STALE [s]", 0.001, 3600.0),
    Param("torso_quantum_m", 0.001, "MOVO: torso value rounding of cached arm models [m]", 1e-6, 0.05),
    Param("head_quantum_rad", 0.05, "MOVO: head pan/tilt rounding of cached arm models [rad]", 1e-6, 0.5),
    Param("diagnostics_period_s", 1.0, "/diagnostics period [s]", 0.01, 60.0),
    Param("scene_clearance_m", SCENE_CLEARANCE, "the robot keeps this far from a request's "
          "support and obstacles [m] (distributed: ik_node's too)",
          0.0, 0.1),
    # distributed mode
    Param("propose_service", "unicontact/propose_contacts", "ProposeContacts service"),
    Param("refine_service", "unicontact/refine_contacts", "RefineContacts service"),
    Param("ik_service", "unicontact/solve_contact_ik", "SolveContactIK service"),
    Param("service_wait_s", 5.0, "wait for a stage service to appear [s] (at most until "
          "the request's deadline)", 0.0, 600.0),
    Param("propose_timeout_s", 10.0, "ProposeContacts call timeout [s]", 0.01, 600.0),
    Param("refine_timeout_s", 10.0, "RefineContacts call timeout [s]", 0.01, 600.0),
    Param("ik_timeout_s", 30.0, "SolveContactIK call timeout [s] (at most until the "
          "request's deadline)", 0.01, 600.0),
)


class SynthesisNode(UniContactNode):
    def __init__(self) -> None:
        super().__init__("synthesis_node", PARAMS)
        self.config = SynthesisConfig(init=self.p["init"], time_budget_s=self.p["time_budget_s"],
                                      num_regions=self.p["num_regions"],
                                      friction_margin=self.p["friction_margin"],
                                      max_region_sets=self.p["max_region_sets"],
                                      proposals_per_set=self.p["proposals_per_set"],
                                      max_points=self.p["max_points"])
        self.stats = StageStats()
        self.joints = JointStateCache()
        self.synthesizers = None
        self.create_subscription(JointState, "joint_states", self._on_joint_state, JOINT_STATE_QOS,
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
        self.pool = RequestPool(self.p["workers"], self.p["queue_size"],
                                self.p["answer_grace_s"], late=lambda _ticket: None,
                                name="synthesis")
        # Reentrant: several requests await their answers at once (the callback is a
        # coroutine; a mutually exclusive group would hold the others until it returns).
        self.create_service(SynthesizeContacts, "unicontact/synthesize_contacts", self._on_request,
                            qos_profile=RELIABLE, callback_group=ReentrantCallbackGroup())
        self.diagnostics = DiagnosticsPublisher(self, self.stats, self.p["diagnostics_period_s"],
                                                extra=self._diagnostic_values,
                                                level=self._diagnostic_level)
        self.get_logger().info(f"synthesis_node ready (mode {self.p['mode']}, "
                               f"{self.p['workers']} workers, queue {self.p['queue_size']})")

    def _on_joint_state(self, msg: JointState) -> None:
        if len(msg.name) == len(msg.position):
            self.joints.update(msg.name, msg.position)

    # ----- requests ---------------------------------------------------------------
    async def _on_request(self, request, response):
        start = time.perf_counter()
        try:
            budget = admit_request(request, self.p["time_budget_s"])
        except Exception as exc:  # noqa: BLE001 - refused before any work
            return self._answer(response, error_answer(request, exc, start))
        ticket = self.pool.submit(lambda t: self._work(request, t, start),
                                  Deadline.after(budget))
        if ticket is None:
            return self._answer(response, busy_result(request, self.pool.capacity,
                                                      self.pool.retry_after_s()))
        done = Future(executor=self.executor)
        done.add_done_callback(lambda _future: None)  # completing it wakes the executor
        ticket.add_done_callback(lambda t: done.set_result(t))
        await done
        return self._answer(response, self._answer_of(request, ticket, start, budget))

    def _work(self, request, ticket: Ticket, start: float) -> Answer:
        def solve(task, robot, locked):
            return self._solve(task, robot, locked, ticket)

        return run_request(request, solve, ticket.deadline,
                           default_budget_s=self.p["time_budget_s"], joints=self.joints,
                           max_joint_age_s=self.p["joint_state_max_age_s"],
                           quantum=(self.p["torso_quantum_m"], self.p["head_quantum_rad"]),
                           logger=self.get_logger(), start=start)

    @staticmethod
    def _answer_of(request, ticket: Ticket, start: float, budget: float) -> Answer:
        if ticket.late:
            return timeout_result(request, budget, ticket.stage, time.perf_counter() - start)
        if ticket.error is not None or not isinstance(ticket.result, Answer):
            return error_answer(request, ticket.error or RuntimeError("no answer"), start)
        return ticket.result

    def _answer(self, response, answer: Answer):
        result = answer.result
        self.stats.record(result["status"], result.get("timing_ms", {}))
        if result["status"] != "SUCCESS":
            self.get_logger().info(f"request for {result.get('robot', '')!r}: {result['status']} "
                                   f"({result.get('failed_stage', '')}): {result.get('message', '')}")
        return answer.fill(response)

    def _solve_in_process(self, task, robot: str, locked: dict | None, ticket: Ticket) -> dict:
        ticket.stage = "setup"
        with self.synthesizers.use(robot, task.contact_frames, locked, task.deadline) as synth:
            ticket.stage = "synthesis"
            result = synth.synthesize(task.cloud, task.wrench, num_contacts=task.num_contacts,
                                      seed=task.seed, init=task.init or None, mu=task.mu,
                                      deadline=task.deadline,
                                      obstacles=task.obstacles(self.p["scene_clearance_m"]),
                                      max_normal_force=task.max_normal_force)
        return result.to_json()

    # ----- health -----------------------------------------------------------------
    def _diagnostic_values(self) -> list[tuple[str, str]]:
        kv = [("mode", self.p["mode"]), ("joint_state_messages", str(self.joints.messages))]
        kv += [(f"{name}_age_s", f"{self.joints.age(name):.3f}") for name in HEAD_JOINTS]
        kv += [(f"pool_{k}", f"{v:.3f}" if isinstance(v, float) else str(v))
               for k, v in self.pool.stats().items()]
        kv.append(("active_stages", ",".join(self.pool.active_stages())))
        if self.synthesizers is not None:
            status = self.synthesizers.status()
            kv += [("models_ready", ",".join(status["ready"])),
                   ("models_building", ",".join(status["building"]))]
        return kv

    def _diagnostic_level(self) -> tuple[bytes, str]:
        stats = self.pool.stats()
        if stats["in_pool"] >= self.pool.capacity:
            return DiagnosticStatus.WARN, "request queue full: new requests are answered BUSY"
        return DiagnosticStatus.OK, "ok"

    def destroy_node(self):
        self.pool.close()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(SynthesisNode, args, threads=4)


if __name__ == "__main__":
    raise SystemExit(main())
