"""refinement_node: contact refinement (paper §3.3, eqs. 2-3) as a service.

Service  unicontact/refine_contacts  unicontact_msgs/srv/RefineContacts (relative: in the
         root namespace /unicontact/refine_contacts)
Out      /diagnostics
One proposal (K cloud indices of the SegmentedObject) -> refined contacts and forces
(stages.refine_stage = the pipeline's refine() call). error_code SUCCESS only when the
refinement converged with forces in the cones; else INFEASIBLE_WRENCH / OPTIMIZATION_FAILED
with the stop reason, and the contacts reached are still returned. The object's region
surfaces (KD-trees) are kept for the next call on the same object.
"""

from __future__ import annotations

import time

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from unicontact_msgs.srv import RefineContacts

from unicontact_perception.errors import ERROR_CODES, status_of
from unicontact_perception.limits import check_contacts
from unicontact_perception.nodes.toolkit import RELIABLE, Param, UniContactNode, run_node

from ..refine.trust_region import RegionSurfaces
from ..refine.config import DEFAULT_FRICTION_MARGIN, MAX_FRICTION_MARGIN
from ..ros_conversions import (fill_refined_contacts, request_max_normal_force,
                               request_wrench_and_mu, segmented_object_from_msg64)
from .common import (DiagnosticsPublisher, LastObject, StageStats, elapsed_ms, error_answer,
                     request_deadline)
from ..stages import ADAPT_REFINE, refine_stage

PARAMS = (Param("diagnostics_period_s", 1.0, "/diagnostics period [s]", 0.05, 60.0),
          Param("friction_margin", DEFAULT_FRICTION_MARGIN, "forces planned in the cones of "
                "mu x (1 - margin)", 0.0, MAX_FRICTION_MARGIN))


def _decode(msg):
    cloud, regions = segmented_object_from_msg64(msg)
    return cloud, regions, RegionSurfaces.of_cloud(cloud, regions.labels,
                                                   exact_points=bool(msg.exact_points))


class RefinementNode(UniContactNode):
    def __init__(self) -> None:
        super().__init__("refinement_node", PARAMS)
        self.stats = StageStats()
        self.objects = LastObject(_decode)
        self.create_service(RefineContacts, "unicontact/refine_contacts", self._on_request,
                            qos_profile=RELIABLE, callback_group=MutuallyExclusiveCallbackGroup())
        self.diagnostics = DiagnosticsPublisher(self, self.stats, self.p["diagnostics_period_s"])
        self.get_logger().info("refinement_node ready")

    def _on_request(self, request, response):
        start = time.perf_counter()
        deadline = request_deadline(request)
        status = "SUCCESS"
        try:
            cloud, regions, surfaces = self.objects.get(request.object)
            w, mu = request_wrench_and_mu(request.target_wrench, request.friction_coefficient)
            f_max = request_max_normal_force(request.max_normal_force)
            indices = np.asarray(request.point_indices, dtype=np.int64)
            check_contacts(indices.size)  # bounded before work (limits.py)
            margin = (request.friction_margin if request.use_friction_margin
                      else self.p["friction_margin"])  # refine_stage checks its range
            refined = refine_stage(cloud, regions.labels, indices, w, mu, surfaces,
                                   ADAPT_REFINE if request.adapted else None,
                                   deadline=deadline, max_normal_force=f_max,
                                   friction_margin=margin)
            fill_refined_contacts(response.contacts, refined, regions.labels, w, cloud.com, mu,
                                  cloud.frame)
            response.point_indices = [int(i) for i in refined.contact_indices]
            response.iterations = int(refined.iterations)
            response.time_ms = float(refined.time_ms)
            status = refined.status
            response.error_code = ERROR_CODES[status]
            response.error_message = "" if refined.success else f"refinement stopped: {refined.stop_reason}"
        except Exception as exc:  # noqa: BLE001 - bad input is an answer, never a crash
            status = status_of(exc)
            error_answer(response, exc, self.get_logger())
        self.stats.record(status, {"optimization": elapsed_ms(start)})
        return response


def main(args=None) -> int:
    return run_node(RefinementNode, args, threads=4)


if __name__ == "__main__":
    raise SystemExit(main())
