"""The synthesis loop over ROS: ProposeContacts -> RefineContacts -> SolveContactIK.

The same loop as ContactSynthesizer.synthesize (pipeline.py), with its stages behind the
inference / refinement / IK services (unicontact_planner.stages holds their bodies):
  segment here (seeded, S regions; S halved down to max(K, MIN_REGIONS) while no region
  set is feasible) -> ProposeContacts for the first P proposals (P =
  proposals_per_set, doubled whenever they are used up: the answer is a prefix of one
  seeded sequence, so the proposals tried are exactly the in-process ones) -> per proposal,
  while the time budget lasts: RefineContacts; on success SolveContactIK with seed + attempt;
  the first accepted IK wins, else the failure that got furthest.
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

import numpy as np
from rclpy.callback_groups import ReentrantCallbackGroup
from sensor_msgs.msg import JointState
from unicontact_msgs.msg import SegmentedObject
from unicontact_msgs.srv import ProposeContacts, RefineContacts, SolveContactIK

from unicontact_perception.deadline import Deadline
from unicontact_perception.errors import ERROR_CODES, Timeout, UniContactError
from unicontact_perception.nodes.toolkit import RELIABLE
from unicontact_perception.ros_conversions import regions_from_labels
from unicontact_perception.segmentation import SegmentationConfig, segment

from ..pipeline import MIN_REGIONS, ContactResult, SynthesisResult

from ..robots import load_robot
from ..robots.catalog import bundled_specs
from ..ros_conversions import (contact_arrays, fill_scene64, fill_segmented_object64,
                               joint_state_dict, pose_arrays, set_joint_state, set_wrench,
                               wrench_array, xyz)
from ..stages import (bounded_cloud, contact_cloud, further_failure, no_proposal_failure,
                      penetration_limit)

STATUS_OF = {v: k for k, v in ERROR_CODES.items()}


@functools.lru_cache(maxsize=1)
def _bundled_names() -> frozenset:
    return frozenset(bundled_specs())
# The refinement's own outcomes; any other code is a failure of the call itself.
REFINE_OUTCOMES = {ERROR_CODES[s] for s in ("SUCCESS", "INFEASIBLE_WRENCH", "OPTIMIZATION_FAILED")}


class StageFailure(UniContactError):
    """A stage call failed for a reason other than the stage's own outcome."""

    def __init__(self, status: str, message: str, stage: str) -> None:
        super().__init__(message, stage=stage)
        self.status, self.stage = status, stage


class DistributedSynthesis:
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

    def solve(self, task, robot: str, locked: dict | None, ticket=None) -> dict:
        """Result JSON (SynthesisResult.to_json()) of one robot; never raises for a stage.
        ticket (request_pool.Ticket): its `stage` follows the calls (a late answer names it)."""
        start = time.perf_counter()
        deadline = task.deadline or Deadline.after(task.budget_s)
        ms = {"segmentation": 0.0, "region_sets": 0.0, "initialization": 0.0,
              "optimization": 0.0, "ik": 0.0, "setup": 0.0}  # setup: not charged to the budget
        w, mu, K, seed = task.wrench, task.mu, task.num_contacts, task.seed
        if robot not in _bundled_names():  # UnknownRobot before any call (bundled: known)
            load_robot(robot, list(task.contact_frames) or None)
        whole, noise = bounded_cloud(task.cloud, self.config, seed)
        depth_limit = penetration_limit(noise)  # the IK node sees the smoothed cloud only
        # contacts only where they can be approached clear of the scene (as the pipeline);
        # the IK node avoids the whole cloud and the scene
        cloud = contact_cloud(whole, task.obstacles(self.p["scene_clearance_m"]),
                              self.config.approach_distance)
        ik_whole = None if cloud is whole else fill_scene64(
            fill_segmented_object64(SegmentedObject(), whole, regions_from_labels(
                whole, np.zeros(whole.num_points, dtype=np.int64), num_regions=1)),
            task.support_plane, task.scene_points, task.support_outline)
        base = dict(robot=robot, wrench_target=w, mu=mu, com=np.asarray(cloud.com))

        def result(success, status, message, stage="", **extra) -> dict:
            timing = {**ms, "total": (time.perf_counter() - start) * 1e3}  # wall, set-up included
            return SynthesisResult(success, status, message, failed_stage=stage,
                                   timing_ms=timing, **base, **extra).to_json()

        seg_cfg = replace(self.config.segmentation or SegmentationConfig(),
                          num_regions=self.config.num_regions, seed=seed)
        seed_state = set_joint_state(JointState(), locked or {})
        furthest, message, attempts, tried = "INFEASIBLE_WRENCH", "", 0, 0
        limit = self.config.proposals_per_set
        try:
            # Fewer, larger regions while no set of K of them is feasible (as the pipeline).
            num_regions = seg_cfg.num_regions
            while True:
                t = time.perf_counter()
                if ticket is not None:
                    ticket.stage = "segmentation"
                regions = segment(cloud, replace(seg_cfg, num_regions=num_regions), deadline)
                obj = fill_segmented_object64(SegmentedObject(), cloud, regions)
                ik_obj = ik_whole or fill_scene64(obj, task.support_plane, task.scene_points,
                                                  task.support_outline)
                ms["segmentation"] += (time.perf_counter() - t) * 1e3
                proposals = self._propose(obj, w, robot, K, mu, seed, task.init, limit, ms,
                                          deadline, ticket)
                if proposals is not None or num_regions <= max(K, MIN_REGIONS):
                    break
                num_regions = max(num_regions // 2, K, MIN_REGIONS)
            if proposals is None:
                return result(False, "INFEASIBLE_WRENCH",
                              f"no set of {K} contact regions can produce the wrench "
                              f"(S={regions.num_regions}, mu={mu})", "region_sets", attempts=0)
            while True:
                if proposals is None:  # cannot happen: the same object was feasible
                    raise StageFailure("INTERNAL_ERROR", "region sets changed", "region_sets")
                for indices in proposals[tried:]:
                    if deadline.expired():
                        return self._failure("TIMED_OUT", f"time budget {deadline.budget_s:g} s "
                                             f"spent; furthest failure: {furthest} {message}",
                                             furthest, attempts, result)
                    attempts += 1
                    refined = self._refine(obj, w, indices, mu, task.max_normal_force, ms,
                                           deadline, ticket)
                    if refined.error_code != ERROR_CODES["SUCCESS"]:
                        furthest, message = further_failure(furthest, message,
                                                     STATUS_OF[refined.error_code],
                                                     refined.error_message)
                        continue
                    ik = self._ik(ik_obj, refined.contacts, robot, task.contact_frames, seed_state,
                                  seed + attempts, ms, deadline, ticket)
                    if ik.error_code != ERROR_CODES["SUCCESS"]:
                        furthest, message = further_failure(furthest, message, "NO_IK_SOLUTION",
                                                     ik.error_message)
                        continue
                    if ik.max_penetration > depth_limit:
                        furthest, message = further_failure(
                            furthest, message, "NO_IK_SOLUTION",
                            f"robot {ik.max_penetration * 1e3:.1f} mm inside the object "
                            f"(limit {depth_limit * 1e3:.1f} mm for its depth noise)")
                        continue
                    return self._success(refined, ik, attempts, result)
                tried = len(proposals)
                if len(proposals) < limit:  # every feasible set has been proposed for
                    if attempts == 0:
                        status, text, stage = no_proposal_failure(None, task.init)
                        return result(False, status, text, stage, attempts=0)
                    return self._failure(furthest, message or "every proposal failed", furthest,
                                         attempts, result)
                limit *= 2
                proposals = self._propose(obj, w, robot, K, mu, seed, task.init, limit, ms,
                                          deadline, ticket)
        except StageFailure as exc:
            return result(False, exc.status, str(exc), exc.stage, attempts=attempts)
        except Timeout as exc:  # segmentation noticed the deadline
            return result(False, exc.status, str(exc), str(exc.details.get("stage", "")),
                          attempts=attempts)

    def _propose(self, obj, w, robot, K, mu, seed, init, limit, ms, deadline, ticket):
        """[K] index arrays of the first `limit` proposals; None when no set is feasible."""
        req = ProposeContacts.Request(object=obj, robot=robot, num_contacts=K,
                                      friction_coefficient=mu, max_proposals=min(limit, 65535),
                                      seed=seed, init=init)
        set_wrench(req.target_wrench, w)
        t = time.perf_counter()
        try:
            res = self._call("initialization", req, deadline, ticket)
        except StageFailure:
            ms["initialization"] += (time.perf_counter() - t) * 1e3
            raise
        wall = (time.perf_counter() - t) * 1e3
        region_ms, init_ms = (list(res.stage_times_ms) + [0.0, 0.0])[:2]
        ms["region_sets"] += region_ms
        ms["initialization"] += init_ms
        ms["setup"] += max(0.0, wall - region_ms - init_ms)  # transport, initializer build
        if res.error_code == ERROR_CODES["INFEASIBLE_WRENCH"]:
            return None
        if res.error_code != ERROR_CODES["SUCCESS"]:
            raise StageFailure(STATUS_OF.get(res.error_code, "INTERNAL_ERROR"),
                               res.error_message, "initialization")
        flat = np.asarray(res.point_indices, dtype=np.int64)
        return [flat[i:i + K] for i in range(0, flat.size, K)]

    def _refine(self, obj, w, indices, mu, max_normal_force, ms, deadline, ticket):
        req = RefineContacts.Request(object=obj, point_indices=[int(i) for i in indices],
                                     friction_coefficient=mu,
                                     max_normal_force=float(max_normal_force or 0.0))
        set_wrench(req.target_wrench, w)
        t = time.perf_counter()
        try:
            res = self._call("optimization", req, deadline, ticket)
        finally:
            ms["optimization"] += (time.perf_counter() - t) * 1e3
        if res.error_code not in REFINE_OUTCOMES:
            raise StageFailure(STATUS_OF.get(res.error_code, "INTERNAL_ERROR"),
                               res.error_message, "optimization")
        return res

    def _ik(self, obj, contacts, robot, frames, seed_state, seed, ms, deadline, ticket):
        req = SolveContactIK.Request(object=obj, contacts=contacts, robot=robot,
                                     contact_frames=list(frames), seed_state=seed_state, seed=seed)
        t = time.perf_counter()
        try:
            res = self._call("ik", req, deadline, ticket)
        except StageFailure:
            ms["ik"] += (time.perf_counter() - t) * 1e3
            raise
        wall = (time.perf_counter() - t) * 1e3
        ms["ik"] += res.time_ms
        ms["setup"] += max(0.0, wall - res.time_ms)  # transport, a first model build
        if res.error_code not in (ERROR_CODES["SUCCESS"], ERROR_CODES["NO_IK_SOLUTION"]):
            raise StageFailure(STATUS_OF.get(res.error_code, "INTERNAL_ERROR"),
                               res.error_message, "ik")
        return res

    @staticmethod
    def _success(refined, ik, attempts, result) -> dict:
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
                      attempts=attempts)

    @staticmethod
    def _failure(status, message, furthest, attempts, result) -> dict:
        stage = {"INFEASIBLE_WRENCH": "optimization", "OPTIMIZATION_FAILED": "optimization",
                 "NO_IK_SOLUTION": "ik"}.get(furthest, "")
        return result(False, status, message, stage, attempts=attempts)
