"""Rigid pad pairs (ik_pads.py): detected from FK, and the IK refuses contact normals the
pads cannot face before trying anything."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.clouds import sphere_cloud

from unicontact_planner.ik import IKConfig, solve_contact_ik
from unicontact_planner.ik_pads import pad_mismatch, rigid_pad_pairs
from unicontact_planner.robots import load_robot


def pad_angles(robot, a, b, n=6):
    """Angle [deg] between the pad normals of links a, b at n random configurations (FK)."""
    rng = np.random.default_rng(3)
    out = []
    for _ in range(n):
        q = robot.random_configuration(rng)
        na, nb = (robot.frame_placement(q, f).rotation @ s.normals[s.tip_index]
                  for f, s in ((a, robot.contact_surfaces[a]), (b, robot.contact_surfaces[b])))
        out.append(np.degrees(np.arccos(np.clip(na @ nb, -1, 1))))
    return np.array(out)


def test_parallel_jaw_is_a_rigid_pair_and_fingered_hands_are_not():
    panda = load_robot("panda_hand")
    pairs = rigid_pad_pairs(panda)
    assert set(pairs) == {frozenset(("panda_leftfinger", "panda_rightfinger"))}
    angles = pad_angles(panda, "panda_leftfinger", "panda_rightfinger")
    assert np.allclose(angles, 180.0, atol=0.5)                     # pads face each other
    assert np.degrees(next(iter(pairs.values()))) == pytest.approx(180.0, abs=0.5)
    kg3 = load_robot("kinova_kg3")
    assert rigid_pad_pairs(kg3) == {}
    names = list(kg3.contact_surfaces)
    assert np.ptp(pad_angles(kg3, names[0], names[1])) > 1.0       # flexion turns them
    assert rigid_pad_pairs(load_robot("allegro")) == {}


@pytest.mark.parametrize("tilt_deg, refused", [(30.0, True), (5.0, False)])
def test_contacts_the_pads_cannot_face_are_refused_before_stage_one(tilt_deg, refused):
    robot = load_robot("panda_hand")
    points, normals = sphere_cloud(2048, radius=0.03, center=(0, 0, 0), rng=0)
    t = np.radians(tilt_deg)
    inward = np.array([[-1.0, 0.0, 0.0], [np.cos(t), np.sin(t), 0.0]])  # tilt from opposite
    contacts = np.array([[0.03, 0, 0], [-0.03, 0, 0]])
    assert np.degrees(pad_mismatch(robot, inward)) == pytest.approx(tilt_deg, abs=1e-6)
    config = IKConfig(pad_mismatch_limit=np.radians(20.0))
    result = solve_contact_ik(robot, contacts, inward, points, normals, config=config)
    if refused:
        assert not result.success and result.failure_reason == "unreachable"
        assert result.attempts == 0 and "pads' fixed angle" in result.message
    else:
        assert result.attempts >= 1 and "pads' fixed angle" not in result.message
    # off by default: the paper's IK tries every pair
    assert solve_contact_ik(robot, contacts, inward, points, normals).attempts >= 1
