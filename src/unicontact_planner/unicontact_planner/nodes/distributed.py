"""The synthesis loop over ROS: ProposeContacts -> RefineContacts -> SolveContactIK.

The one loop (synthesis_loop.run_synthesis, as ContactSynthesizer runs it in process)
with its stages behind the inference / refinement / IK services (RosBackend; the
stage nodes call the same functions of unicontact_planner.stages):
  segmentation here; proposals = ProposeContacts for the first P (P = proposals_per_set,
  doubled whenever they are used up: the answer is a prefix of one seeded sequence, so
  the proposals tried are exactly the in-process ones); refinement = RefineContacts
  (`adapted`: the adaptation round's trust region); IK = SolveContactIK with the
  pipeline's penetration limit for the cloud's depth noise, the warm start, and the
  contacts' cloud indices, from which ik_node computes where they move (adapted_indices)
  and the configuration to start from next (clear_q).
The request's deadline (task.deadline: timeout_sec from its arrival, issue #23) bounds
everything: segmentation checks it, no proposal starts after it, and every call waits at
most until it (and at most its own *_timeout_s), so a stage node that dies or hangs
mid-call gives TIMED_OUT with failed_stage = that stage (SERVICE_UNAVAILABLE when its
service has gone from the graph) within the time budget, and the next request uses the
node again once it is back. Time a stage service reports outside its work (transport,
building a robot model on first use) is left out of the stage times (not of the total).
A service that does not appear within service_wait_s is SERVICE_UNAVAILABLE. Requests
run on synthesis_node's worker threads; the calls complete on its executor (a
ReentrantCallbackGroup) while a worker waits.
"""

from __future__ import annotations

import functools
import threading
import time
from dataclasses import replace
from typing import Any, Callable

import numpy as np
from rclpy.callback_groups import ReentrantCallbackGroup
from sensor_msgs.msg import JointState
from unicontact_msgs.msg import SegmentedObject
from unicontact_msgs.srv import ProposeContacts, RefineContacts, SolveContactIK

from unicontact_perception.deadline import Deadline
from unicontact_perception.errors import ERROR_CODES, Timeout
from unicontact_perception.nodes.toolkit import RELIABLE
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.ros_conversions import regions_from_labels
from unicontact_perception.segmentation import Regions, SegmentationConfig

from ..pipeline import ContactResult, SynthesisResult
from ..robots import load_robot
from ..robots.catalog import bundled_specs
from ..ros_conversions import (contact_arrays, fill_scene64, fill_segmented_object64,
                               joint_state_dict, pose_arrays, set_joint_state, set_wrench,
                               wrench_array, xyz)
from ..stages import (bounded_cloud, contact_cloud, penetration_limit, planning_mu,
                      points_on_surface)
from ..synthesis_loop import (IKAttempt, LoopSettings, Refinement, StageFailure, StageTracker,
                              run_synthesis)

STATUS_OF = {v: k for k, v in ERROR_CODES.items()}


@functools.lru_cache(maxsize=1)
def _bundled_names() -> frozenset:
    return frozenset(bundled_specs())


# The refinement's own outcomes; any other code is a failure of the call itself.
REFINE_OUTCOMES = {ERROR_CODES[s] for s in ("SUCCESS", "INFEASIBLE_WRENCH", "OPTIMIZATION_FAILED")}

__all__ = ["DistributedSynthesis", "RosBackend", "StageFailure"]


class DistributedSynthesis:
    """synthesis_node's distributed mode: the stage service clients (on `node`), the
    pipeline settings (config: a SynthesisConfig) and the node's parameters."""

    def __init__(self, node, config, params: dict) -> None:
        self.node, self.config, self.p = node, config, params
        group = ReentrantCallbackGroup()
        self.clients = {
            "initialization": node.create_client(ProposeContacts, params["propose_service"],
                                                 qos_profile=RELIABLE, callback_group=group),
            "optimization": node.create_client(RefineContacts, params["refine_service"],
                                               qos_profile=RELIABLE, callback_group=group),
            "ik": node.create_client(SolveContactIK, params["ik_service"],
                                     qos_profile=RELIABLE, callback_group=group)}
        self.timeouts = {"initialization": params["propose_timeout_s"],
                         "optimization": params["refine_timeout_s"], "ik": params["ik_timeout_s"]}

    def _call(self, stage: str, request, deadline: Deadline, ticket=None):
        """The stage service's response, waiting at most until `deadline` (module doc)."""
        client = self.clients[stage]
        if ticket is not None:
            ticket.stage = stage
        if deadline.expired():
            raise StageFailure("TIMED_OUT", f"time budget {deadline.budget_s:g} s spent "
                               f"before calling {client.srv_name}", stage)
        wait_s = min(self.p["service_wait_s"], max(deadline.remaining(), 0.0))
        if not client.service_is_ready() and not client.wait_for_service(timeout_sec=wait_s):
            if wait_s < self.p["service_wait_s"]:  # the request's deadline cut the wait
                raise StageFailure("TIMED_OUT", f"time budget {deadline.budget_s:g} s spent "
                                   f"waiting for service {client.srv_name}", stage)
            raise StageFailure("SERVICE_UNAVAILABLE", f"service {client.srv_name} is not "
                               f"available (waited {wait_s:.2f} s)", stage)
        if hasattr(request, "timeout_sec"):  # the stage node stops when this request does
            request.timeout_sec = max(deadline.remaining(), 1e-3) if deadline.at < float("inf") \
                else 0.0
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        timeout = min(self.timeouts[stage], max(deadline.remaining(), 0.0))
        if not done.wait(timeout):
            client.remove_pending_request(future)
            if not client.service_is_ready():
                raise StageFailure("SERVICE_UNAVAILABLE", f"service {client.srv_name} went "
                                   f"away during the call ({timeout:.2f} s without an "
                                   "answer)", stage)
            why = ("the request's time budget of " f"{deadline.budget_s:g} s" if
                   timeout < self.timeouts[stage] else f"{self.timeouts[stage]} s")
            raise StageFailure("TIMED_OUT", f"{client.srv_name} gave no answer within {why}",
                               stage)
        return future.result()

    def timed_call(self, stage: str, request, deadline: Deadline, ms: dict[str, float],
                   ticket: StageTracker | None,
                   work_ms: Callable[[Any], dict[str, float]] | None = None):
        """_call, its wall time charged to ms: to the stages by `work_ms(response)` (what
        the service reports as its own work, the rest to "setup": transport, a first
        model build) or, without work_ms, all to `stage`; a failed call's to `stage`."""
        start = time.perf_counter()
        try:
            response = self._call(stage, request, deadline, ticket)
        except StageFailure:
            ms[stage] += (time.perf_counter() - start) * 1e3
            raise
        wall = (time.perf_counter() - start) * 1e3
        work = {stage: wall} if work_ms is None else work_ms(response)
        for name, value in work.items():
            ms[name] += value
        ms["setup"] += max(0.0, wall - sum(work.values()))
        return response

    def solve(self, task, robot: str, locked: dict | None, ticket=None) -> dict:
        """Result JSON (SynthesisResult.to_json()) of one robot; never raises for a stage.
        ticket (request_pool.Ticket): its `stage` follows the calls (a late answer names it)."""
        start = time.perf_counter()
        deadline = task.deadline or Deadline.after(task.budget_s)
        ms = {"segmentation": 0.0, "region_sets": 0.0, "initialization": 0.0,
              "optimization": 0.0, "ik": 0.0, "setup": 0.0}  # setup: not charged to the budget
        if robot not in _bundled_names():  # UnknownRobot before any call (bundled: known)
            load_robot(robot, list(task.contact_frames) or None)
        whole, noise = bounded_cloud(task.cloud, self.config, task.seed)
        # contacts only where they can be approached clear of the scene (as the pipeline);
        # the IK node avoids the whole cloud and the scene
        cloud = contact_cloud(whole, task.obstacles(self.p["scene_clearance_m"]),
                              self.config.approach_distance)
        backend = RosBackend(self, task, robot, locked, whole, cloud, penetration_limit(noise),
                             deadline, ms, ticket,
                             exact_points=points_on_surface(self.config, noise))
        c = self.config
        settings = LoopSettings(
            num_contacts=task.num_contacts, mu=task.mu, seed=task.seed,
            segmentation=replace(c.segmentation or SegmentationConfig(),
                                 num_regions=c.num_regions, seed=task.seed),
            max_attempts=c.max_attempts, adapt_rounds=c.adapt_rounds,
            # messages only: inference_node decides in its own margin, set equal to this
            planning_mu=planning_mu(task.mu, c.friction_margin, c.refine))
        base = dict(robot=robot, wrench_target=task.wrench, mu=task.mu,
                    com=np.asarray(cloud.com))

        def result(success, status, message, stage="", **extra) -> dict:
            timing = {**ms, "total": (time.perf_counter() - start) * 1e3}  # wall, set-up included
            return SynthesisResult(success, status, message, failed_stage=stage,
                                   timing_ms=timing, **base, **extra).to_json()

        try:
            outcome = run_synthesis(backend, cloud, settings, deadline, ms, ticket)
        except Timeout as exc:  # segmentation noticed the deadline
            return result(False, exc.status, str(exc), str(exc.details.get("stage", "")),
                          attempts=0)
        if not outcome.success:
            return result(False, outcome.status, outcome.message, outcome.failed_stage,
                          attempts=outcome.attempts)
        refined, ik = outcome.refinement.contacts, outcome.ik.solution
        positions, normals, forces = contact_arrays(refined.contacts)
        contacts = tuple(ContactResult(position=positions[i], normal=normals[i], force=forces[i],
                                       link=c.link, link_point=xyz(c.link_point),
                                       region=int(refined.contacts.contacts[i].region))
                         for i, c in enumerate(ik.solution.contacts))
        position, orientation = pose_arrays(ik.solution.base_pose)
        return result(True, "SUCCESS", "", base_position=position,
                      base_orientation_xyzw=orientation,
                      joint_positions=joint_state_dict(ik.solution.joint_state), contacts=contacts,
                      wrench_achieved=wrench_array(refined.contacts.wrench_achieved),
                      optimization_distance=float(refined.contacts.optimization_distance),
                      attempts=outcome.attempts)


class RosBackend:
    """The synthesis loop's stages as service calls (synthesis_loop.SynthesisBackend):
    one request of DistributedSynthesis for one robot. whole: the bounded cloud the robot
    avoids; cloud: the contact cloud; limit [m]: the accepted depth for the cloud's depth
    noise (stages.penetration_limit: the IK node sees the smoothed cloud only). The
    friction margin is refinement_node's and inference_node's own parameter (the request
    carries none)."""

    def __init__(self, synthesis: DistributedSynthesis, task, robot: str, locked: dict | None,
                 whole: ObjectCloud, cloud: ObjectCloud, limit: float, deadline: Deadline,
                 ms: dict[str, float], ticket: StageTracker | None = None,
                 exact_points: bool = False) -> None:
        self.synthesis, self.task, self.robot, self.cloud = synthesis, task, robot, cloud
        self.exact_points = exact_points    # the cloud has no depth noise (bounded_cloud)
        self.limit, self.deadline, self.ms, self.ticket = limit, deadline, ms, ticket
        self.seed_state = set_joint_state(JointState(), locked or {})
        # the object the contacts lie on (set by propose) and what the IK node avoids: the
        # whole cloud (one region) and the scene when it is larger than the contact cloud
        self.obj: SegmentedObject | None = None
        self.whole_obj = None if cloud is whole else self._with_scene(fill_segmented_object64(
            SegmentedObject(), whole, regions_from_labels(
                whole, np.zeros(whole.num_points, dtype=np.int64), num_regions=1),
            exact_points))

    def _with_scene(self, msg: SegmentedObject) -> SegmentedObject:
        t = self.task
        return fill_scene64(msg, t.support_plane, t.scene_points, t.support_outline)

    def fetch_proposals(self, limit: int):
        """The ProposeContacts response for the first `limit` proposals on self.obj."""
        t = self.task
        req = ProposeContacts.Request(object=self.obj, robot=self.robot,
                                      num_contacts=t.num_contacts, friction_coefficient=t.mu,
                                      max_proposals=min(limit, 65535), seed=t.seed, init=t.init,
                                      use_friction_margin=False)
        set_wrench(req.target_wrench, t.wrench)
        res = self.synthesis.timed_call(
            "initialization", req, self.deadline, self.ms, self.ticket,
            lambda r: dict(zip(("region_sets", "initialization"),
                               (list(r.stage_times_ms) + [0.0, 0.0])[:2])))
        if res.error_code not in (ERROR_CODES["SUCCESS"], ERROR_CODES["INFEASIBLE_WRENCH"]):
            raise StageFailure(STATUS_OF.get(res.error_code, "INTERNAL_ERROR"),
                               res.error_message, "initialization")
        return res

    def propose(self, regions: Regions) -> _RosProposals | None:
        self.obj = self._with_scene(fill_segmented_object64(SegmentedObject(), self.cloud,
                                                            regions, self.exact_points))
        limit = self.synthesis.config.proposals_per_set
        res = self.fetch_proposals(limit)
        if res.error_code == ERROR_CODES["INFEASIBLE_WRENCH"]:
            return None
        return _RosProposals(self, res, limit)

    def refine(self, indices: np.ndarray, adapted: bool) -> Refinement:
        t = self.task
        req = RefineContacts.Request(object=self.obj, point_indices=[int(i) for i in indices],
                                     friction_coefficient=t.mu,
                                     max_normal_force=float(t.max_normal_force or 0.0),
                                     adapted=bool(adapted), use_friction_margin=False)
        set_wrench(req.target_wrench, t.wrench)
        res = self.synthesis.timed_call("optimization", req, self.deadline, self.ms, self.ticket)
        if res.error_code not in REFINE_OUTCOMES:
            raise StageFailure(STATUS_OF.get(res.error_code, "INTERNAL_ERROR"),
                               res.error_message, "optimization")
        return Refinement(STATUS_OF[res.error_code], res.error_message, res)

    def solve_ik(self, contacts, seed: int, warm_q: np.ndarray | None) -> IKAttempt:
        req = SolveContactIK.Request(
            object=self.whole_obj or self.obj, contacts=contacts.contacts, robot=self.robot,
            contact_frames=list(self.task.contact_frames), seed_state=self.seed_state,
            seed=int(seed), penetration_limit=float(self.limit),
            warm_q=[] if warm_q is None else [float(v) for v in warm_q],
            point_indices=[int(i) for i in contacts.point_indices])
        if self.whole_obj is not None:
            req.contact_object = self.obj
        res = self.synthesis.timed_call("ik", req, self.deadline, self.ms, self.ticket,
                                        lambda r: {"ik": r.time_ms})
        if res.error_code == ERROR_CODES["SUCCESS"]:
            return IKAttempt("", res)
        if res.error_code != ERROR_CODES["NO_IK_SOLUTION"]:
            raise StageFailure(STATUS_OF.get(res.error_code, "INTERNAL_ERROR"),
                               res.error_message, "ik")
        adapted = np.asarray(res.adapted_indices, dtype=np.int64)
        clear_q = np.asarray(res.clear_q, dtype=np.float64)
        return IKAttempt(res.error_message, res, adapted if adapted.size else None,
                         clear_q if clear_q.size else None)


class _RosProposals:
    """ProposeContacts answers as one lazily extended sequence: a prefix of `limit`
    proposals, fetched again twice as long when it is used up (the same seeded sequence,
    so the proposals read are the in-process ones)."""

    def __init__(self, backend: RosBackend, response, limit: int) -> None:
        self._backend, self._limit = backend, limit
        self.feasible_sets, self.init = int(response.feasible_sets), str(response.init)
        self._take(response)

    def _take(self, response) -> None:
        K = self._backend.task.num_contacts
        self._drawn = np.asarray(response.point_indices, dtype=np.int64).reshape(-1, K)

    def get(self, index: int) -> np.ndarray | None:
        if index >= len(self._drawn) and len(self._drawn) == self._limit:  # full: maybe more
            self._limit = max(2 * self._limit, index + 1)
            response = self._backend.fetch_proposals(self._limit)
            if response.error_code == ERROR_CODES["INFEASIBLE_WRENCH"]:
                raise StageFailure("INTERNAL_ERROR", "region sets changed between calls on "
                                   "the same object", "region_sets")
            self._take(response)
        return self._drawn[index] if index < len(self._drawn) else None
