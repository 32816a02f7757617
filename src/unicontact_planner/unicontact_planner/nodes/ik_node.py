"""ik_node: two-stage collision-free IK (paper §3.4) as a service.

Service  unicontact/solve_contact_ik  unicontact_msgs/srv/SolveContactIK (relative: in the
         root namespace /unicontact/solve_contact_ik)
Out      /diagnostics
Contacts (positions, inward normals) on the SegmentedObject -> the robot configuration that
makes them (stages.IKStage = the pipeline's IK step and its dense penetration check).
seed_state: values of joints the bundled robot locks (MOVO linear_joint, pan_joint,
tilt_joint) override the locked values, so the arm model stands where the robot is; other
joints are ignored (the pipeline starts from its own seeds). `seed` seeds the random
restarts (the pipeline uses seed + attempt number). Robot models are built once per
(robot, contact frames, locked joints) and kept; `preload_robots` builds at start-up.
time_ms is the solve alone (a first-time model build is not in it: the caller's time
budget does not pay for set-up, as the in-process pipeline's does not). NO_IK_SOLUTION
carries the reason (unreachable / joint_limits / collision /
self_collision, or the penetration depth); the configuration reached is still returned.
The object's scene (support_plane, obstacles) is kept scene_clearance_m away.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from unicontact_msgs.srv import SolveContactIK

from unicontact_perception.errors import ERROR_CODES, InvalidInput, status_of
from unicontact_perception.limits import check_contacts
from unicontact_perception.nodes.toolkit import RELIABLE, Param, UniContactNode, run_node

from ..ik.solver import PotentialField
from ..refine.trust_region import RegionSurfaces
from ..ik.object_sdf import SCENE_CLEARANCE, scene_obstacles
from ..robots import load_robot
from ..ros_conversions import (contact_arrays, joint_state_dict, scene_from_msg,
                               segmented_object_from_msg64, set_joint_state, set_pose, set_xyz)
from .common import (DiagnosticsPublisher, LastObject, StageStats, elapsed_ms, error_answer,
                     request_deadline)
from ..stages import VERIFY_PENETRATION, IKStage, adapted_contacts, locked_joints

PARAMS = (
    Param("preload_robots", "", "comma-separated robots built at start-up"),
    Param("diagnostics_period_s", 1.0, "/diagnostics period [s]", 0.05, 60.0),
    Param("scene_clearance_m", SCENE_CLEARANCE, "the robot keeps this far from the "
          "object's support plane and obstacles [m]", 0.0, 0.1),
)


def _decode(msg):
    cloud, _ = segmented_object_from_msg64(msg)
    return cloud, PotentialField(cloud.points, cloud.normals)


def _decode_regions(msg):
    """(labels [N], RegionSurfaces) of the object the contacts lie on (adaptation)."""
    cloud, regions = segmented_object_from_msg64(msg)
    return regions.labels, RegionSurfaces.of_cloud(cloud, regions.labels,
                                                   exact_points=bool(msg.exact_points))


def _penetration_limit(value: float) -> float:
    """A request's penetration_limit [m]; 0 = VERIFY_PENETRATION (InvalidInput if < 0)."""
    limit = float(value)
    if not (np.isfinite(limit) and limit >= 0):
        raise InvalidInput(f"penetration_limit must be >= 0 [m] (0 = default), got {limit}")
    return limit or VERIFY_PENETRATION


class IKNode(UniContactNode):
    def __init__(self) -> None:
        super().__init__("ik_node", PARAMS)
        self.stats = StageStats()
        self.objects = LastObject(_decode)
        self.contact_objects = LastObject(_decode_regions)
        self._stages: dict[tuple, IKStage] = {}
        self._lock = threading.Lock()
        robots = [r.strip() for r in self.p["preload_robots"].split(",") if r.strip()]
        if robots:
            threading.Thread(target=self._preload, args=(robots,), daemon=True).start()
        self.create_service(SolveContactIK, "unicontact/solve_contact_ik", self._on_request,
                            qos_profile=RELIABLE, callback_group=MutuallyExclusiveCallbackGroup())
        self.diagnostics = DiagnosticsPublisher(
            self, self.stats, self.p["diagnostics_period_s"],
            extra=lambda: [("robot_models", str(len(self._stages)))])
        self.get_logger().info("ik_node ready")

    def _preload(self, robots) -> None:
        for name in robots:
            try:
                self.stage(name, (), {})
                self.get_logger().info(f"IK model for {name} ready")
            except Exception as exc:  # noqa: BLE001 - a bad name must not kill the node
                self.get_logger().error(f"cannot preload robot {name!r}: {exc}")

    def stage(self, robot: str, frames: tuple, seed_joints: dict[str, float]) -> IKStage:
        locked = locked_joints(robot, frames, seed_joints)
        key = (robot, frames, tuple(sorted(locked.items())))
        with self._lock:  # one build at a time; requests are serialised anyway
            if key not in self._stages:
                model = load_robot(robot, list(frames) or None, locked_joints=locked or None)
                self._stages[key] = IKStage(model)
            return self._stages[key]

    def _on_request(self, request, response):
        start = time.perf_counter()
        deadline = request_deadline(request)
        status = "SUCCESS"
        try:
            cloud, field = self.objects.get(request.object)
            positions, normals, _ = contact_arrays(request.contacts)
            if positions.shape[0] == 0:
                raise InvalidInput("no contacts to reach")
            check_contacts(positions.shape[0])  # bounded before work (limits.py)
            frames = tuple(str(f) for f in request.contact_frames if str(f))
            stage = self.stage(str(request.robot), frames, joint_state_dict(request.seed_state))
            plane, points, outline = scene_from_msg(request.object)
            obstacles = scene_obstacles(plane, points, cloud.com,
                                        self.p["scene_clearance_m"], outline)
            limit = _penetration_limit(request.penetration_limit)
            warm = np.asarray(request.warm_q, dtype=np.float64)
            if warm.size not in (0, stage.robot.model.nq) or not np.all(np.isfinite(warm)):
                raise InvalidInput(f"warm_q must be empty or {stage.robot.model.nq} finite "
                                   f"values ({request.robot}'s nq), got {warm.size}")
            on = self._contact_object(request, positions.shape[0])  # checked before work
            solve_start = time.perf_counter()  # time_ms: the solve, not a first model build
            ik, failure = stage.solve(positions, normals, field, int(request.seed),
                                      None if deadline is None else deadline.remaining(),
                                      limit, obstacles=obstacles,
                                      warm=(warm,) if warm.size else ())
            self._fill(response, request, ik, cloud.frame)
            if failure and on is not None:
                adapted = adapted_contacts(stage.robot, ik, *on)
                response.adapted_indices = [] if adapted is None else [int(i) for i in adapted]
                response.clear_q = [] if ik.clear_q is None else [float(v) for v in ik.clear_q]
            status = "NO_IK_SOLUTION" if failure else "SUCCESS"
            response.error_code = ERROR_CODES[status]
            response.error_message = failure
            response.time_ms = elapsed_ms(solve_start)
        except Exception as exc:  # noqa: BLE001 - bad input is an answer, never a crash
            status = status_of(exc)
            error_answer(response, exc, self.get_logger())
            response.time_ms = elapsed_ms(start)
        self.stats.record(status, {"ik": response.time_ms, "total": elapsed_ms(start)})
        return response

    def _contact_object(self, request, num_contacts: int):
        """(point_indices [K], RegionSurfaces, labels [N]) of the object the contacts lie
        on (the request's contact_object, else its object): what stages.adapted_contacts
        needs after a failed IK; None without point_indices. InvalidInput unless they
        name one point of it per contact."""
        if not len(request.point_indices):
            return None
        msg = request.contact_object if int(request.contact_object.cloud.width) * int(
            request.contact_object.cloud.height) else request.object
        labels, surfaces = self.contact_objects.get(msg)
        indices = np.asarray(request.point_indices, dtype=np.int64)
        if indices.size != num_contacts or indices.min() < 0 or indices.max() >= labels.size:
            raise InvalidInput(f"point_indices must be {num_contacts} indices into the "
                               f"{labels.size}-point contact object, got {indices.tolist()}")
        return indices, surfaces, labels

    @staticmethod
    def _fill(response, request, ik, frame: str) -> None:
        solution = response.solution
        solution.header.frame_id = frame
        solution.robot = str(request.robot)
        contacts = list(request.contacts.contacts)
        for i, contact in enumerate(contacts):
            contact.link = str(ik.assignment[i]) if i < len(ik.assignment) else ""
            set_xyz(contact.link_point, ik.link_points[i] if i < len(ik.link_points) else np.zeros(3))
        solution.contacts = contacts
        for name in ("wrench_target", "wrench_achieved", "center_of_mass", "force_error",
                     "torque_error", "optimization_distance", "friction_coefficient"):
            setattr(solution, name, getattr(request.contacts, name))
        set_pose(solution.base_pose, ik.base_position, ik.base_orientation_xyzw)
        set_joint_state(solution.joint_state, dict(ik.joint_positions))
        response.reach_error = [float(v) for v in np.asarray(ik.reach_error).reshape(-1)]
        response.max_penetration = float(ik.max_penetration)


def main(args=None) -> int:
    return run_node(IKNode, args, threads=4)


if __name__ == "__main__":
    raise SystemExit(main())
