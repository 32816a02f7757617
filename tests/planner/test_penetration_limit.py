"""The pipeline's acceptance depth (stages.penetration_limit, IKStage.solve): a result is
accepted only when the densely sampled robot surface lies no deeper in the cloud than the
limit, and the limit shrinks with the cloud's depth noise (object_cloud.smoothing)."""

from __future__ import annotations

import numpy as np
import pytest

from unicontact_planner.bench.ik import reachable_sphere_case
from unicontact_planner.ik.solver import PotentialField
from unicontact_planner.robots import load_robot
from unicontact_planner.stages import (NOISE_MARGIN, NOISY_FLOOR, VERIFY_PENETRATION,
                                       IKStage, penetration_limit)


def test_limit_shrinks_with_noise_down_to_a_floor():
    assert penetration_limit(0.0) == VERIFY_PENETRATION
    assert penetration_limit(0.3e-3) == pytest.approx(VERIFY_PENETRATION - NOISE_MARGIN * 0.3e-3)
    # the bench's false success: a 1.20 mm reading on a cloud of 0.58 mm noise is refused
    assert penetration_limit(0.58e-3) < 1.2e-3 - 0.3e-3
    assert penetration_limit(5e-3) == NOISY_FLOOR


def test_accepted_results_respect_the_limit_by_the_analytic_distance():
    """Sphere-union objects grasped at reachable contacts: whenever IKStage accepts under a
    limit, the dense robot surface is no deeper in the true (analytic) object than the limit
    plus the cloud's discretisation error, and the reported depth is that surface's; a
    limit below what the solution reached is never accepted."""
    robot = load_robot("allegro")
    stage = IKStage(robot)
    rng = np.random.default_rng(3)
    accepted = {1.2e-3: 0, 0.2e-3: 0}
    for case_index in range(4):
        case = reachable_sphere_case(robot, 3, rng, num_points=4096)
        field = PotentialField(case.cloud_points, case.cloud_normals)
        for limit in accepted:
            ik, failure = stage.solve(case.contacts, case.normals, field, seed=case_index,
                                      max_penetration=limit)
            dense = robot.point_positions(ik.q, stage._verify.frame_ids, stage._verify.points)
            if failure:
                assert ik.max_penetration > limit or "IK failed" in failure
                continue
            accepted[limit] += 1
            assert ik.max_penetration <= limit
            assert ik.max_penetration == pytest.approx(field.penetration(dense), abs=1e-9)
            true_depth = max(0.0, -float(case.signed_distance(dense).min()))
            assert true_depth <= limit + 0.5e-3
    assert accepted[1.2e-3] >= 2 and accepted[0.2e-3] >= 1, accepted
