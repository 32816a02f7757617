"""Approach and retreat motions checked against the scene (issue #23; ROS-free).

The scene comes from the segmentation node's SegmentedObject (unicontact_msgs): the
support plane (a, b, c, d) with the convex outline of its points (the table top) and the
obstacle cloud (scene points above the support that are not the object: clutter), all
in base_link. The object itself is never an obstacle: the approach ends on it.

Obstacles as coal geometry (the field's collision library, as the IK uses):
  table    a coal.Box under the outline: its top face on the plane, `table_thickness`
           deep, spanning the outline's extent along its principal axes (the outline's
           bounding rectangle in the plane: a convex top is inside it);
  clutter  a coal.OcTree of the obstacle points at `octree_resolution`.
A configuration collides when a moving robot body (a collision geometry whose parent
joint moves: arm links and fingers; the static base, torso and head are not the
motion's) comes within `clearance` of either (coal.collide, security margin). A
trajectory segment is checked at its sample times, refined so no joint moves more than
`max_step` [rad] between two checked configurations.
Units: [m], [rad].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicontact_perception.errors import InvalidInput, SceneCollision, WrongFrame
from unicontact_perception.scene_steps import support_box as table_box

BASE_FRAME = "base_link"


@dataclass(frozen=True)
class SceneCheckConfig:
    clearance: float = 0.005          # [m] closer than this to an obstacle is a collision
    table_thickness: float = 0.04     # [m] depth of the support's box under the plane
    octree_resolution: float = 0.01   # [m] clutter voxels
    max_step: float = 0.02            # [rad] largest joint change between checks


@dataclass(frozen=True)
class Scene:
    """Obstacles in base_link: plane [4] (or None), outline [P, 3], clutter [M, 3]."""

    plane: np.ndarray | None
    outline: np.ndarray
    clutter: np.ndarray

    @property
    def empty(self) -> bool:
        return (self.plane is None or len(self.outline) < 3) and len(self.clutter) == 0


def scene_from_msg(msg) -> Scene:
    """A duck-typed unicontact_msgs/SegmentedObject -> Scene (WrongFrame unless base_link;
    InvalidInput on a malformed plane or non-finite points)."""
    frame = str(msg.header.frame_id)
    if frame != BASE_FRAME:
        raise WrongFrame(f"scene in frame '{frame}', expected {BASE_FRAME}", frame=frame)
    plane = np.asarray(list(msg.support_plane), float)
    if plane.size == 0:
        plane = None
    elif plane.shape != (4,) or not np.all(np.isfinite(plane)) or \
            not 0.5 < np.linalg.norm(plane[:3]) < 2.0:
        raise InvalidInput(f"support_plane must be 4 finite numbers with a unit normal, got "
                           f"{plane.tolist()}")
    else:
        plane = plane / np.linalg.norm(plane[:3])
    outline = np.array([[p.x, p.y, p.z] for p in msg.support_outline], float).reshape(-1, 3)
    clutter = np.zeros((0, 3))
    if int(msg.obstacles.width) * int(msg.obstacles.height):
        from unicontact_perception.cloud_io import cloud_to_xyz

        clutter = cloud_to_xyz(msg.obstacles, organised=False, remove_nans=True)
    if not np.all(np.isfinite(outline)):
        raise InvalidInput("support_outline has non-finite points")
    return Scene(plane, outline, clutter)


class PathChecker:
    """Checks joint paths of one RobotModel against one Scene (module doc)."""

    def __init__(self, robot, scene: Scene, config: SceneCheckConfig = SceneCheckConfig()
                 ) -> None:
        import coal
        import pinocchio as pin

        self._coal, self._pin = coal, pin
        self.robot, self.scene, self.config = robot, scene, config
        self._data = robot.model.createData()
        self._gdata = pin.GeometryData(robot.collision_model)
        objs = robot.collision_model.geometryObjects
        self._moving = [i for i, g in enumerate(objs) if g.parentJoint > 0]
        self._obstacles = []
        if scene.plane is not None and len(scene.outline) >= 3:
            half, R, c = table_box(scene.plane, scene.outline, config.table_thickness)
            self._obstacles.append(("support", coal.Box(*(2 * half)), coal.Transform3s(R, c)))
        if len(scene.clutter):
            tree = coal.makeOctree(np.ascontiguousarray(scene.clutter, float),
                                   config.octree_resolution)
            self._obstacles.append(("clutter", tree, coal.Transform3s()))
        self._request = coal.CollisionRequest()
        self._request.security_margin = float(config.clearance)

    def collisions(self, q: np.ndarray, extra: float = 0.0) -> list[tuple[str, str]]:
        """(robot body, obstacle) pairs within the clearance (+ `extra` [m]) at model
        configuration q."""
        pin, coal = self._pin, self._coal
        request = self._request
        if extra:
            request = coal.CollisionRequest()
            request.security_margin = float(self.config.clearance + extra)
        pin.updateGeometryPlacements(self.robot.model, self._data, self.robot.collision_model,
                                     self._gdata, np.asarray(q, float))
        objs = self.robot.collision_model.geometryObjects
        hits = []
        for i in self._moving:
            m = self._gdata.oMg[i]
            tf = coal.Transform3s(m.rotation, m.translation)
            for name, geometry, where in self._obstacles:
                result = coal.CollisionResult()
                if coal.collide(objs[i].geometry, tf, geometry, where, request, result):
                    hits.append((objs[i].name, name))
        return hits

    def check_path(self, phase: str, path: np.ndarray) -> int:
        """Raise SceneCollision at the first configuration of `path` [T, nq] (model
        vectors, consecutive rows joined by straight joint-space steps) that collides;
        returns the number of configurations checked."""
        if not self._obstacles:
            return 0
        path = np.atleast_2d(np.asarray(path, float))
        if not np.all(np.isfinite(path)):
            raise InvalidInput(f"{phase}: path contains NaN/inf")
        checked = 0
        for k in range(len(path)):
            if k == 0:
                steps = [path[0]]
            else:
                n = max(1, int(np.ceil(np.abs(path[k] - path[k - 1]).max() / self.config.max_step)))
                steps = [path[k - 1] + (path[k] - path[k - 1]) * (j / n) for j in range(1, n + 1)]
            for q in steps:
                checked += 1
                hits = self.collisions(q)
                if hits:
                    body, obstacle = hits[0]
                    raise SceneCollision(
                        f"the {phase} passes through the scene: robot body '{body}' comes "
                        f"within {self.config.clearance * 1e3:.0f} mm of the {obstacle}",
                        phase=phase, body=body, obstacle=obstacle, q=q.tolist())
        return checked
