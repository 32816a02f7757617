"""Independent table clearance of a robot: the coal distance [m] from every moving
collision body of its URDF (parent joint not the universe) to a table box (< 0: inside)."""

from __future__ import annotations

import numpy as np


class TableClearance:
    """Table top at height `top` [m], `size` (x, y) [m] centred at `centre_xy` [m],
    `thickness` [m] under the top; calling it with a model configuration q gives the
    smallest distance of a moving body to that box."""

    def __init__(self, robot, size, centre_xy, top: float, thickness: float = 0.04) -> None:
        import coal
        import pinocchio as pin

        self._coal, self._pin, self.robot = coal, pin, robot
        self.box = coal.Box(float(size[0]), float(size[1]), float(thickness))
        self.where = coal.Transform3s(np.eye(3), np.array([*centre_xy, top - 0.5 * thickness]))
        self._data = robot.model.createData()
        self._gdata = pin.GeometryData(robot.collision_model)
        self._moving = [i for i, g in enumerate(robot.collision_model.geometryObjects)
                        if g.parentJoint > 0]

    def __call__(self, q: np.ndarray) -> float:
        coal, model = self._coal, self.robot.collision_model
        self._pin.updateGeometryPlacements(self.robot.model, self._data, model, self._gdata,
                                           np.asarray(q, float))
        out = np.inf
        for i in self._moving:
            m = self._gdata.oMg[i]
            out = min(out, coal.distance(model.geometryObjects[i].geometry,
                                         coal.Transform3s(m.rotation, m.translation),
                                         self.box, self.where, coal.DistanceRequest(),
                                         coal.DistanceResult()))
        return float(out)
