"""Batched torch kinematics (ik/batch_kinematics.py) against pinocchio and finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import torch

from unicontact_planner.ik.batch_kinematics import BatchKinematics
from unicontact_planner.robots import load_robot

ROBOTS = ("allegro", "panda_hand", "kinova_kg3", "movo_right", "m_allegro",
          "negative_mimic")


def _box_link(name: str, size: str = "0.02 0.02 0.04") -> str:
    return (f'<link name="{name}"><collision><origin xyz="0 0 0.02"/><geometry>'
            f'<box size="{size}"/></geometry></collision></link>')


# A gripper whose followers move against their leaders (negative <mimic> multipliers, as
# the Robotiq 2F-140's linkage and 3-finger scissor are in robosuite's MJCF): pinocchio's
# mimic motion subspaces carry the multiplier, a sign the batched axes must not take twice.
NEGATIVE_MIMIC_URDF = f"""<robot name="negative_mimic">
  {_box_link("palm", "0.06 0.03 0.02")}{_box_link("finger_a")}{_box_link("finger_b")}
  {_box_link("tip_b")}{_box_link("slider")}
  <joint name="a" type="revolute"><parent link="palm"/><child link="finger_a"/>
    <origin xyz="0.03 0 0.01" rpy="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="b" type="revolute"><parent link="palm"/><child link="finger_b"/>
    <origin xyz="-0.03 0 0.01" rpy="0 0 0.2"/><axis xyz="0.6 0.8 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/>
    <mimic joint="a" multiplier="-0.6667" offset="0.1"/></joint>
  <joint name="b_tip" type="revolute"><parent link="finger_b"/><child link="tip_b"/>
    <origin xyz="0 0 0.04"/><axis xyz="1 0 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/>
    <mimic joint="a" multiplier="-0.1905"/></joint>
  <joint name="slide" type="prismatic"><parent link="palm"/><child link="slider"/>
    <origin xyz="0 0.02 0.01"/><axis xyz="0 1 0"/>
    <limit lower="-0.02" upper="0.02" effort="1" velocity="1"/>
    <mimic joint="a" multiplier="-0.01"/></joint>
</robot>"""


def _robot(name: str):
    if name == "negative_mimic":
        return load_robot(NEGATIVE_MIMIC_URDF, contact_frames=["finger_a", "tip_b"])
    return load_robot(name)


def _random_qs(robot, rng, n):
    qs = []
    for _ in range(n):
        q = robot.random_configuration(rng)
        if robot.floating_base:
            quat = rng.normal(size=4)
            q = robot.with_base_pose(q, rng.uniform(-0.2, 0.2, 3), quat / np.linalg.norm(quat))
        qs.append(q)
    return np.stack(qs)


@pytest.mark.parametrize("name", ROBOTS)
def test_frame_placements_and_round_trip_match_pinocchio(name):
    robot = _robot(name)
    kin = BatchKinematics(robot)
    rng = np.random.default_rng(0)
    qs = _random_qs(robot, rng, 16)
    config = kin.from_pinocchio(qs)
    np.testing.assert_allclose(kin.to_pinocchio(config)[:, robot.floating_base * 7:],
                               qs[:, robot.floating_base * 7:], atol=1e-12)
    poses = kin.forward(config)
    frames = np.arange(robot.model.nframes)
    joints, local = kin.frame_points(frames, np.zeros((len(frames), 3)))
    origins = kin.points(poses, joints, local).numpy()
    data = robot.model.createData()
    for b, q in enumerate(qs):
        pin.framesForwardKinematics(robot.model, data, q)
        want = np.stack([data.oMf[int(f)].translation for f in frames])
        assert np.abs(origins[b] - want).max() < 1e-9


@pytest.mark.parametrize("name", ROBOTS)
def test_point_jacobians_match_pinocchio_and_finite_differences(name):
    robot = _robot(name)
    kin = BatchKinematics(robot)
    rng = np.random.default_rng(1)
    qs = _random_qs(robot, rng, 4)
    samples = robot.link_samples
    pick = rng.choice(len(samples.points), 40, replace=False)
    joints, local = kin.frame_points(samples.frame_ids[pick], samples.points[pick])
    config = kin.from_pinocchio(qs)
    poses = kin.forward(config)
    world = kin.points(poses, joints, local)
    jac = kin.jacobian(poses, joints, world, config.base_t).numpy()
    # joint columns: pinocchio's LOCAL_WORLD_ALIGNED point Jacobians
    off = kin.base_offset
    for b, q in enumerate(qs):
        J = robot.point_jacobians(q, samples.frame_ids[pick], samples.points[pick])
        assert np.abs(jac[b, :, :, off:] - J[:, :, off:]).max() < 1e-9
    # every column (base ones too) by central differences of retract
    eps = 1e-6
    for c in range(kin.nv):
        step = torch.zeros(config.batch, kin.nv, dtype=torch.float64)
        step[:, c] = eps
        plus = kin.points(kin.forward(kin.retract(config, step)), joints, local)
        minus = kin.points(kin.forward(kin.retract(config, -step)), joints, local)
        fd = ((plus - minus) / (2 * eps)).numpy()
        # joints sitting on a limit are clipped by retract: skip those columns
        theta = config.theta.numpy()
        if c >= off:
            lo, hi = kin.theta_lower[c - off].item(), kin.theta_upper[c - off].item()
            ok = (theta[:, c - off] > lo + 2 * eps) & (theta[:, c - off] < hi - 2 * eps)
        else:
            ok = np.ones(len(theta), bool)
        assert np.abs(fd[ok] - jac[ok][..., c]).max() < 1e-6


@pytest.mark.parametrize("name", ("allegro", "movo_right"))
def test_direction_jacobians_match_finite_differences(name):
    robot = load_robot(name)
    kin = BatchKinematics(robot)
    rng = np.random.default_rng(2)
    config = kin.from_pinocchio(_random_qs(robot, rng, 3))
    surface = robot.contact_surfaces[robot.contact_frames[0]]
    joints, _ = kin.frame_points([surface.frame_id] * 5, surface.points[:5])
    local = kin.frame_directions([surface.frame_id] * 5, surface.normals[:5])
    poses = kin.forward(config)
    dirs = kin.directions(poses, joints, local)
    jac = kin.direction_jacobian(poses, joints, dirs).numpy()
    eps = 1e-6
    for c in range(kin.nv):
        step = torch.zeros(config.batch, kin.nv, dtype=torch.float64)
        step[:, c] = eps
        plus = kin.directions(kin.forward(kin.retract(config, step)), joints, local)
        minus = kin.directions(kin.forward(kin.retract(config, -step)), joints, local)
        fd = ((plus - minus) / (2 * eps)).numpy()
        assert np.abs(fd - jac[..., c]).max() < 1e-6


def test_rotation_exp_matches_scipy_row_by_row():
    from scipy.spatial.transform import Rotation

    from unicontact_planner.ik.batch_kinematics import rotation_exp

    rng = np.random.default_rng(3)
    w = rng.normal(size=(50, 3)) * rng.uniform(0, 3, size=(50, 1))
    w[0] = 0.0
    w[1] = [1e-12, 0, 0]
    got = rotation_exp(torch.as_tensor(w)).numpy()
    np.testing.assert_allclose(got, Rotation.from_rotvec(w).as_matrix(), atol=1e-12)


def test_retract_moves_each_row_by_its_own_step():
    robot = load_robot("allegro")
    kin = BatchKinematics(robot)
    rng = np.random.default_rng(4)
    qs = _random_qs(robot, rng, 8)
    config = kin.from_pinocchio(qs)
    step = torch.as_tensor(rng.normal(scale=0.2, size=(8, kin.nv)))
    moved = kin.to_pinocchio(kin.retract(config, step))
    for b in range(8):
        # pinocchio's integrate takes the base twist in the local frame: convert ours
        R = config.base_R[b].numpy()
        dq = step[b].numpy().copy()
        dq[0:3] = R.T @ dq[0:3]
        dq[3:6] = R.T @ dq[3:6]
        # our translation and rotation are applied separately (not a screw motion):
        q_rot = pin.integrate(robot.model, qs[b], np.concatenate([np.zeros(3), dq[3:]]))
        q_rot[:3] = qs[b][:3] + step[b].numpy()[:3]
        want = robot.clamp(q_rot)
        assert np.abs(moved[b, :3] - want[:3]).max() < 1e-9
        assert min(np.abs(moved[b, 3:7] - want[3:7]).max(),
                   np.abs(moved[b, 3:7] + want[3:7]).max()) < 1e-9
        assert np.abs(moved[b, 7:] - want[7:]).max() < 1e-9
