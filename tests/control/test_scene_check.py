"""scene_check (issue #23): approach / retreat against the table and clutter (ROS-free).

Reference (independent of coal): the moving bodies of MOVO's right arm sampled densely on
their surfaces (~1.6 mm apart), world points by forward kinematics; the distance to the
table box computed analytically (box SDF), to the clutter by a KD-tree. Where that
reference is unambiguous (clearly inside the clearance, or clearly outside it by the
sampling spacing plus the clutter octree's voxel), PathChecker must agree; every such
case is counted, both kinds must occur. Paths: a sweep down through the table is refused
at the first configuration that reaches it, naming the phase and the body; one that
stays above passes. Messages: a scene in another frame, a malformed plane are refused.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from unicontact_control.arms import arm_spec
from unicontact_control.scene_check import (PathChecker, Scene, SceneCheckConfig,
                                            scene_from_msg, table_box)
from unicontact_perception.errors import InvalidInput, SceneCollision, WrongFrame
from unicontact_planner.robots import load_robot
from unicontact_planner.robots.samples import SamplingConfig, link_samples

HOME = np.array([-1.5, -0.2, -0.15, -2.0, 2.0, -1.2354, -1.1, 0.0])  # 7 arm + finger1
SPACING = 1.6e-3


@pytest.fixture(scope="module")
def arm():
    robot = load_robot("movo_right")
    fids, pts, *_ = link_samples(robot.model, robot.collision_model, set(),
                                 SamplingConfig(link_density=1.0 / SPACING ** 2,
                                                min_per_body=200, max_per_body=20000))
    moving = np.array([robot.model.frames[int(f)].parentJoint > 0 for f in fids])
    spec = arm_spec("right")

    def q_of(model8):
        return robot.configuration_from(dict(zip(spec.model_joints, model8)))

    def surface(q):
        return robot.point_positions(q, fids[moving], pts[moving])

    return robot, q_of, surface


def _box_distance(points, half, R, centre):
    local = (points - centre) @ R
    outside = np.linalg.norm(np.maximum(np.abs(local) - half, 0.0), axis=1)
    inside = np.minimum(np.max(np.abs(local) - half, axis=1), 0.0)
    return outside + inside


def _outline(centre_xy, size, z):
    cx, cy = centre_xy
    return np.array([[cx - size, cy - size, z], [cx + size, cy - size, z],
                     [cx + size, cy + size, z], [cx - size, cy + size, z]])


def test_decisions_agree_with_a_sampled_reference(arm):
    robot, q_of, surface = arm
    cfg = SceneCheckConfig(clearance=0.005)
    rng = np.random.default_rng(4)
    counts = {"collide": 0, "clear": 0, "ambiguous": 0}
    for trial in range(24):
        q = q_of(HOME + np.concatenate([rng.uniform(-0.4, 0.4, 7), [rng.uniform(0, 0.9)]]))
        world = surface(q)
        low = world[world[:, 2].argmin()]
        if trial % 2 == 0:  # a table near the lowest point of the arm
            z = low[2] + rng.uniform(-0.03, 0.03)
            scene = Scene(np.array([0.0, 0.0, 1.0, -z]), _outline(low[:2], 0.3, z),
                          np.zeros((0, 3)))
            half, R, c = table_box(scene.plane, scene.outline, cfg.table_thickness)
            d = _box_distance(world, half, R, c).min()
            slack = SPACING
        else:  # clutter around a random surface point
            centre = world[rng.integers(len(world))] + rng.uniform(-0.03, 0.03, 3)
            clutter = centre + rng.normal(scale=0.01, size=(200, 3))
            scene = Scene(None, np.zeros((0, 3)), clutter)
            d = cKDTree(clutter).query(world)[0].min()
            slack = SPACING + cfg.octree_resolution * np.sqrt(3)
        hit = bool(PathChecker(robot, scene, cfg).collisions(q))
        if d < cfg.clearance:
            counts["collide"] += 1
            assert hit, (trial, d)
        elif d > cfg.clearance + slack:
            counts["clear"] += 1
            assert not hit, (trial, d)
        else:
            counts["ambiguous"] += 1
    print(f"\nscene check vs sampled reference: {counts}")
    assert counts["collide"] >= 4 and counts["clear"] >= 4


def test_a_sweep_through_the_table_is_refused_where_it_reaches_it(arm):
    robot, q_of, surface = arm
    down = HOME.copy()
    down[1] -= 0.6   # shoulder lift: the hand goes down
    path = np.linspace(HOME, down, 25)
    lows = np.array([surface(q_of(p))[:, 2].min() for p in path])
    assert lows[-1] < lows[0] - 0.05
    z = 0.5 * (lows[0] + lows[-1])
    gripper = surface(q_of(HOME)).mean(axis=0)
    scene = Scene(np.array([0.0, 0.0, 1.0, -z]), _outline(gripper[:2], 0.6, z), np.zeros((0, 3)))
    checker = PathChecker(robot, scene, SceneCheckConfig(clearance=0.0, max_step=0.01))
    with pytest.raises(SceneCollision) as info:
        checker.check_path("approach", np.array([q_of(p) for p in path]))
    assert info.value.details["phase"] == "approach" and "approach" in str(info.value)
    assert info.value.details["obstacle"] == "support"
    reached = np.array(info.value.details["q"])
    # it stopped where the arm's lowest point first came down to the table top
    first = np.flatnonzero(lows <= z + 1e-3)[0]
    assert surface(reached)[:, 2].min() <= z + SPACING
    assert np.abs(reached - q_of(path[max(first - 1, 0)])).max() <= 0.6 / 24 + 0.011
    above = Scene(np.array([0.0, 0.0, 1.0, -(lows.min() - 0.05)]),
                  _outline(gripper[:2], 0.6, lows.min() - 0.05), np.zeros((0, 3)))
    assert PathChecker(robot, above).check_path("retreat", [q_of(p) for p in path]) > 25


def _msg(frame="base_link", plane=(0.0, 0.0, 1.0, -0.7), outline=(), clutter=None):
    from unicontact_perception.cloud_io import xyz_to_cloud

    pts = np.zeros((0, 3), np.float32) if clutter is None else np.asarray(clutter, np.float32)
    cloud = xyz_to_cloud(pts) if len(pts) else SimpleNamespace(width=0, height=0)
    return SimpleNamespace(header=SimpleNamespace(frame_id=frame), support_plane=list(plane),
                           support_outline=[SimpleNamespace(x=x, y=y, z=z) for x, y, z in outline],
                           obstacles=cloud)


def test_scene_messages_are_validated():
    scene = scene_from_msg(_msg(outline=_outline((0.8, 0.0), 0.3, 0.7),
                                clutter=[[0.8, 0.1, 0.8], [np.nan, 0, 0]]))
    assert scene.clutter.shape == (1, 3) and len(scene.outline) == 4 and not scene.empty
    np.testing.assert_allclose(scene.plane, [0, 0, 1, -0.7])
    assert scene_from_msg(_msg(plane=())).empty
    with pytest.raises(WrongFrame):
        scene_from_msg(_msg(frame="kinect2_rgb_optical_frame"))
    with pytest.raises(InvalidInput):
        scene_from_msg(_msg(plane=(0.0, 0.0, 0.0, 1.0)))
