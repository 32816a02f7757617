"""Flat pads tilted against the object touch it with their edge (ik_stage_one.realign).

A parallel jaw's pads keep one angle (180 deg), so two contacts whose normals are not
antiparallel leave each pad tilted against its contact's tangent plane. The pad can only
touch there with its edge, the rest of it leaning away from the object. Reference: the
analytic signed distance of the sphere (not the solver's potential field) and forward
kinematics of the returned configuration.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.clouds import sphere_cloud
from helpers.ik_results import contact_positions, counted_mask

from unicontact_planner.ik.solver import solve_contact_ik
from unicontact_planner.robots import load_robot
from unicontact_planner.stages import PIPELINE_IK

RADIUS = 0.03  # [m]


def tilted_pair(tilt_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Two contacts on the sphere, mirrored about the y-z plane and raised by beta = tilt / 2
    above the equator: their inward normals miss antiparallel by `tilt_deg`."""
    beta = np.radians(tilt_deg / 2)
    contacts = RADIUS * np.array([[np.cos(beta), np.sin(beta), 0.0],
                                  [-np.cos(beta), np.sin(beta), 0.0]])
    return contacts, -contacts / RADIUS


@pytest.mark.parametrize("tilt_deg", [30.0, 50.0])
def test_tilted_pads_touch_with_their_edge_and_stay_out(tilt_deg):
    robot = load_robot("panda_hand")
    points, normals = sphere_cloud(2048, radius=RADIUS, center=(0, 0, 0), rng=0)
    contacts, inward = tilted_pair(tilt_deg)
    angle = np.degrees(np.arccos(inward[0] @ inward[1]))
    assert angle == pytest.approx(180.0 - tilt_deg)
    result = solve_contact_ik(robot, contacts, inward, points, normals, config=PIPELINE_IK,
                              rng=np.random.default_rng(0))
    assert result.success, result.message
    tips = contact_positions(robot, result.q, result)
    assert np.linalg.norm(tips - contacts, axis=1).max() < 1e-3
    # Every robot sample outside the contacts' immediate neighbourhood is outside the
    # true sphere (1 mm tolerance, as the pipeline's IK acceptance).
    samples = robot.link_samples
    keep = counted_mask(robot, result, PIPELINE_IK)
    world = robot.point_positions(result.q, samples.frame_ids[keep], samples.points[keep])
    depth = RADIUS - np.linalg.norm(world, axis=1)
    assert depth.max() <= 1e-3
    # The contacts are at the pads' edges, not their centres: the pad centre of a pad
    # tilted by tilt/2 would sit ~ half a pad inside the tangent plane.
    for link, point in zip(result.assignment, result.link_points):
        surface = robot.contact_surfaces[link]
        assert np.linalg.norm(point - surface.points[surface.tip_index]) > 5e-3
