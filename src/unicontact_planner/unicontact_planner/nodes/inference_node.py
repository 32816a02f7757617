"""inference_node: contact proposals (paper §3.2) as a service.

Service  unicontact/propose_contacts  unicontact_msgs/srv/ProposeContacts (relative: in the
         root namespace /unicontact/propose_contacts)
Out      /diagnostics
The request's SegmentedObject (cloud + region labels) and target wrench give the feasible
region sets (eq. 1, best margin first; decided in the cones of mu x (1 - friction_margin)
the refinement plans in) and, per set, `proposals_per_set` initializer
proposals from one rng seeded with `seed` (stages.ProposalStage, the pipeline's own loop):
answer = the first max_proposals (0 = parameter) of them, flattened K per proposal,
region_sets[i] the set proposal i was drawn from. No feasible set -> INFEASIBLE_WRENCH;
feasible sets but no proposal (a robot-aware initializer may refuse them) -> SUCCESS with
empty lists. The `init` initializer (random | heuristic | network) is built at start-up
(for each of `preload_robots`, else without a robot where it can be); an unavailable one
(the network without weights) is logged, and requests that need it get INVALID_INPUT.
"""

from __future__ import annotations

import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from unicontact_msgs.msg import RegionSet
from unicontact_msgs.srv import ProposeContacts

from unicontact_perception.errors import ERROR_CODES, UniContactError, status_of
from unicontact_perception.limits import check_contacts
from unicontact_perception.nodes.toolkit import RELIABLE, Param, UniContactNode, run_node

from ..pipeline import SynthesisConfig
from ..refine.config import DEFAULT_FRICTION_MARGIN, MAX_FRICTION_MARGIN
from ..ros_conversions import request_wrench_and_mu, segmented_object_from_msg64
from .common import (SUCCESS, DiagnosticsPublisher, StageStats, elapsed_ms, error_answer,
                     request_deadline)
from ..stages import ProposalStage, no_region_set_message, planning_mu

_D = SynthesisConfig()
PARAMS = (
    Param("init", _D.init, "initializer of requests with init ''",
          choices=("heuristic", "random", "network")),
    Param("max_region_sets", _D.max_region_sets, "feasible region sets proposed for", 1, 10000),
    Param("proposals_per_set", _D.proposals_per_set, "proposals per region set", 1, 1000),
    Param("max_proposals", _D.max_region_sets * _D.proposals_per_set,
          "request max_proposals = 0 uses this", 1, 65535),
    Param("preload_robots", "", "comma-separated robots the initializer is built for at start-up"),
    Param("friction_margin", DEFAULT_FRICTION_MARGIN, "region sets decided in the cones of "
          "mu x (1 - margin) (refinement_node's friction_margin)", 0.0, MAX_FRICTION_MARGIN),
    Param("diagnostics_period_s", 1.0, "/diagnostics period [s]", 0.05, 60.0),
)


class InferenceNode(UniContactNode):
    def __init__(self) -> None:
        super().__init__("inference_node", PARAMS)
        self.stage = ProposalStage(self.p["max_region_sets"], self.p["proposals_per_set"])
        self.stats = StageStats()
        self.load_error = ""
        robots = [r.strip() for r in self.p["preload_robots"].split(",") if r.strip()]
        if not robots and self.p["init"] == "heuristic":
            robots = []  # robot-aware: built on the first request for each robot
        elif not robots:
            robots = [""]  # random / network: no robot needed to build it now
        for robot in robots:
            try:
                self.stage.initializer(self.p["init"], robot)
            except UniContactError as exc:  # e.g. no network weights: answer, do not die
                self.load_error = f"initializer {self.p['init']!r} for {robot or 'any robot'}: {exc}"
                self.get_logger().warning(self.load_error + " (requests that need it get INVALID_INPUT)")
        self.create_service(ProposeContacts, "unicontact/propose_contacts", self._on_request,
                            qos_profile=RELIABLE, callback_group=MutuallyExclusiveCallbackGroup())
        self.diagnostics = DiagnosticsPublisher(
            self, self.stats, self.p["diagnostics_period_s"],
            extra=lambda: [("init", self.p["init"]), ("load_error", self.load_error)])
        self.get_logger().info(f"inference_node ready (init {self.p['init']})")

    def _on_request(self, request, response):
        start = time.perf_counter()
        deadline = request_deadline(request)
        status, times = "SUCCESS", {}
        try:
            cloud, regions = segmented_object_from_msg64(request.object)
            w, mu = request_wrench_and_mu(request.target_wrench, request.friction_coefficient)
            K = check_contacts(int(request.num_contacts))  # bounded before work
            limit = int(request.max_proposals) or self.p["max_proposals"]
            init = str(request.init).strip() or self.p["init"]
            margin = (request.friction_margin if request.use_friction_margin
                      else self.p["friction_margin"])
            mu_plan = planning_mu(mu, margin)   # checks the margin's range
            pairs, feasible, times = self.stage.propose(
                cloud, regions, w, str(request.robot), K, mu_plan, int(request.seed), init,
                limit, deadline)
            response.feasible_sets, response.init = int(feasible), init
            response.region_sets = [RegionSet(regions=list(s.regions), feasible=s.feasible,
                                              margin=float(s.margin)) for s, _ in pairs]
            response.point_indices = [int(i) for _, p in pairs for i in p]
            response.stage_times_ms = [times["region_sets"], times["initialization"]]
            if feasible == 0:
                status = "INFEASIBLE_WRENCH"
                response.error_code = ERROR_CODES["INFEASIBLE_WRENCH"]
                response.error_message = no_region_set_message(K, regions.num_regions, mu,
                                                               mu_plan)
            else:
                response.error_code = SUCCESS
        except Exception as exc:  # noqa: BLE001 - bad input is an answer, never a crash
            status = status_of(exc)
            error_answer(response, exc, self.get_logger())
        self.stats.record(status, {**times, "total": elapsed_ms(start)})
        return response


def main(args=None) -> int:
    return run_node(InferenceNode, args, threads=4)


if __name__ == "__main__":
    raise SystemExit(main())
