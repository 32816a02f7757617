"""Phase targets (unicontact_control.plan): approach/retreat offsets checked by forward
kinematics, the squeeze offset against J^T f / k with a finite-difference Jacobian, the
ContactSet frame transform, and refusals of unusable contact sets."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from unicontact_control.arms import arm_spec
from unicontact_control.plan import (ContactInput, PlanParams, contact_input_from_msg,
                                     phase_targets)
from unicontact_perception.errors import InvalidInput
from unicontact_planner.robots import load_robot

HOMED = [-1.5, -0.2, -0.15, -2.0, 2.0, -1.2354, -1.1]


def fingertip_contacts(side: str, q_arm, finger: float, force: float = 3.0):
    """Contacts at the fingertip pad centres of MOVO's gripper at (q_arm, finger):
    inward object normal = the pad's outward normal (the pad pushes into the object)."""
    robot = load_robot(f"movo_{side}")
    spec = arm_spec(side)
    q = robot.configuration_from(dict(zip(spec.model_joints, list(q_arm) + [finger])))
    links = list(robot.contact_frames)
    lp, n = [], []
    for link in links:
        surf = robot.contact_surfaces[link]
        lp.append(surf.points[surf.tip_index])
        rot = robot.frame_placement(q, link).rotation
        n.append(rot @ surf.normals[surf.tip_index])
    fids = np.array([robot.frame_id(x) for x in links])
    lp, n = np.array(lp), np.array(n)
    p = robot.point_positions(q, fids, lp)
    joints = robot.joint_positions(q)
    return robot, q, ContactInput(robot.name, joints, p, n, force * n, links, lp)


def _fd_point_jacobian(robot, q, fid, lp, eps=1e-6):
    cols = []
    for i in range(robot.model.nv):
        dq = np.zeros(robot.model.nv)
        dq[i] = eps
        plus = robot.point_positions(robot.integrate(q, dq), [fid], [lp])[0]
        minus = robot.point_positions(robot.integrate(q, -dq), [fid], [lp])[0]
        cols.append((plus - minus) / (2 * eps))
    return np.array(cols).T


@pytest.mark.parametrize("side", ["right", "left"])
def test_squeeze_offset_is_joint_compliance_of_the_planned_forces(side):
    q_arm = HOMED if side == "right" else [-x for x in HOMED]
    robot, q, contacts = fingertip_contacts(side, q_arm, 0.5)
    params = PlanParams(arm_stiffness=150.0, finger_stiffness=2.0)
    targets = phase_targets(side, contacts, params)
    # Independent: finite-difference Jacobians of the contact points, tau = sum J^T f.
    tau = sum(_fd_point_jacobian(robot, q, robot.frame_id(link), lp).T @ f
              for link, lp, f in zip(contacts.links, contacts.link_points, contacts.forces))
    k = np.array([150.0] * 7 + [2.0])
    assert np.allclose(targets.squeeze - targets.contact, tau / k, atol=1e-7)
    assert np.allclose(targets.contact, q, atol=1e-12)
    # The forces push the pads into the object: the fingers close further.
    assert targets.squeeze[7] > targets.contact[7] + 1e-3


@pytest.mark.parametrize("distance, clearance", [(0.02, 0.8), (0.05, 0.5)])
def test_approach_backs_every_contact_out_along_its_normal(distance, clearance):
    robot, q, contacts = fingertip_contacts("right", HOMED, 0.6)
    params = PlanParams(approach_distance=distance, retreat_distance=distance)
    targets = phase_targets("right", contacts, params)
    fids = [robot.frame_id(x) for x in contacts.links]
    got = robot.point_positions(targets.approach, fids, contacts.link_points)
    want = contacts.positions - distance * contacts.normals
    assert np.linalg.norm(got - want, axis=1).max() == pytest.approx(
        targets.approach_residual, abs=1e-9)
    # Opposed pads can only part by opening the gripper: a best fit, but every contact
    # point ends up out of the object by a good part of the distance (FK, independent).
    outward = np.einsum("ij,ij->i", got - contacts.positions, -contacts.normals)
    assert np.all(outward > clearance * distance), outward / distance
    assert targets.approach[7] < targets.contact[7] - 0.05   # the gripper opened
    assert np.allclose(targets.retreat, targets.approach)    # same distance, same fit
    spec = arm_spec("right")
    lo, hi = spec.model_lower + 0.05, spec.model_upper - 0.05
    lo[7], hi[7] = spec.model_lower[7] + 0.02, spec.model_upper[7] - 0.02
    assert np.all(targets.approach >= lo - 1e-12) and np.all(targets.approach <= hi + 1e-12)


def test_single_contact_approach_is_exact():
    robot, q, c = fingertip_contacts("right", HOMED, 0.4)
    one = ContactInput(c.robot, c.joint_positions, c.positions[:1], c.normals[:1],
                       c.forces[:1], c.links[:1], c.link_points[:1])
    targets = phase_targets("right", one, PlanParams(approach_distance=0.04))
    got = robot.point_positions(targets.approach, [robot.frame_id(c.links[0])],
                                c.link_points[:1])[0]
    assert np.linalg.norm(got - (c.positions[0] - 0.04 * c.normals[0])) < 1e-4
    assert targets.approach_residual < 1e-4


def test_offsets_shorten_until_the_scene_is_clear():
    """A wall behind the contact, `wall` [m] out along -n: a configuration is clear when
    its contact point (forward kinematics, independent of plan.py) stays in front of it.
    The approach (nominal 5 cm) and retreat (8 cm) halve until clear; a wall closer than
    the shortest offset keeps the nominal target (for the scene check to refuse)."""
    robot, q, c = fingertip_contacts("right", HOMED, 0.4)
    one = ContactInput(c.robot, c.joint_positions, c.positions[:1], c.normals[:1],
                       c.forces[:1], c.links[:1], c.link_points[:1])
    fid = [robot.frame_id(c.links[0])]

    def out_along_normal(qm):
        p = robot.point_positions(qm, fid, c.link_points[:1])[0]
        return float((p - c.positions[0]) @ -c.normals[0])

    params = PlanParams(approach_distance=0.05, retreat_distance=0.08)
    wall = lambda d: (lambda qm: out_along_normal(qm) < d)  # noqa: E731
    calls = []
    counted = lambda d: (lambda qm: calls.append(qm) or out_along_normal(qm) < d)  # noqa: E731
    got = phase_targets("right", one, params, counted(0.035), wall(0.035))
    assert (got.approach_distance, got.retreat_distance) == (0.025, 0.02)
    assert out_along_normal(got.approach) == pytest.approx(0.025, abs=1e-4)
    assert out_along_normal(got.retreat) == pytest.approx(0.02, abs=1e-4)
    assert len(calls) == 2                     # 5 cm tried, then 2.5 cm
    free = phase_targets("right", one, params, wall(1.0), wall(1.0))
    assert (free.approach_distance, free.retreat_distance) == (0.05, 0.08)
    nominal = phase_targets("right", one, params)
    blocked = phase_targets("right", one, params, wall(0.004), wall(0.004))
    assert (blocked.approach_distance, blocked.retreat_distance) == (0.05, 0.08)
    assert np.allclose(blocked.approach, nominal.approach, atol=1e-12)
    assert np.allclose(blocked.retreat, nominal.retreat, atol=1e-12)


def test_contact_set_message_is_moved_into_base_link():
    robot, q, c = fingertip_contacts("right", HOMED, 0.5)
    # Express the contact set in an "object" frame: base_link sits at (t, R) in it.
    rot = Rotation.from_euler("xyz", [0.3, -0.2, 1.1])
    t = np.array([0.4, -0.1, 0.2])
    to_obj = lambda v: rot.apply(v)                                   # noqa: E731
    vec = lambda a: NS(x=a[0], y=a[1], z=a[2])                        # noqa: E731
    xyzw = rot.as_quat()
    msg = NS(robot="movo_right",
             joint_state=NS(name=list(c.joint_positions),
                            position=list(c.joint_positions.values())),
             base_pose=NS(position=vec(t), orientation=NS(x=xyzw[0], y=xyzw[1], z=xyzw[2],
                                                          w=xyzw[3])),
             contacts=[NS(position=vec(to_obj(p) + t), normal=vec(to_obj(n)), force=vec(to_obj(f)),
                          link=link, link_point=vec(lp))
                       for p, n, f, link, lp in zip(c.positions, c.normals, c.forces, c.links,
                                                    c.link_points)])
    got = contact_input_from_msg(msg)
    assert np.allclose(got.positions, c.positions, atol=1e-12)
    assert np.allclose(got.normals, c.normals, atol=1e-12)
    assert np.allclose(got.forces, c.forces, atol=1e-12)
    msg.contacts[0].normal.x = float("nan")
    with pytest.raises(InvalidInput):
        contact_input_from_msg(msg)


def test_unusable_contact_sets_are_invalid_input():
    robot, q, c = fingertip_contacts("right", HOMED, 0.5)
    params = PlanParams()
    with pytest.raises(InvalidInput, match="missing"):
        joints = dict(c.joint_positions)
        del joints["right_elbow_joint"]
        phase_targets("right", ContactInput(c.robot, joints, c.positions, c.normals, c.forces,
                                            c.links, c.link_points), params)
    with pytest.raises(InvalidInput, match="unknown"):
        phase_targets("right", ContactInput(c.robot, {**c.joint_positions, "nope_joint": 0.0},
                                            c.positions, c.normals, c.forces, c.links,
                                            c.link_points), params)
    with pytest.raises(InvalidInput, match="cannot run"):
        phase_targets("left", c, params)                   # movo_right set on the left arm
    with pytest.raises(InvalidInput, match="squeeze offset"):
        phase_targets("right", ContactInput(c.robot, c.joint_positions, c.positions, c.normals,
                                            100.0 * c.forces, c.links, c.link_points), params)
    with pytest.raises(InvalidInput):
        phase_targets("middle", c, params)


def test_dual_arm_movo_joint_state_drives_one_side():
    """A ContactSet of the two-arm model `movo` lists both arms: the other side is
    ignored, this side's targets equal those of the one-arm set."""
    _, q, c = fingertip_contacts("left", [-x for x in HOMED], 0.4)
    both = load_robot("movo")
    joints = both.joint_positions(both.neutral())
    joints.update(c.joint_positions)
    dual = ContactInput("movo", joints, c.positions, c.normals, c.forces, c.links,
                        c.link_points)
    params = PlanParams()
    one, two = phase_targets("left", c, params), phase_targets("left", dual, params)
    for a, b in ((one.approach, two.approach), (one.squeeze, two.squeeze),
                 (one.contact, two.contact)):
        assert np.allclose(a, b, atol=1e-12)
    with pytest.raises(InvalidInput, match="locked|disagrees|torso"):
        phase_targets("left", ContactInput("movo", {**joints, "linear_joint": 0.2},
                                           c.positions, c.normals, c.forces, c.links,
                                           c.link_points), params)


def test_head_pan_tilt_of_the_plan_do_not_block_the_arm():
    """The planner solves MOVO at the measured head pan/tilt (camera extrinsics); the head
    does not move the arm, so a tilted head gives the same arm targets as a level one."""
    _, q, c = fingertip_contacts("left", [-x for x in HOMED], 0.4)
    both = load_robot("movo")
    joints = both.joint_positions(both.neutral())
    joints.update(c.joint_positions)
    params = PlanParams()
    level = phase_targets("left", ContactInput("movo", joints, c.positions, c.normals,
                                               c.forces, c.links, c.link_points), params)
    tilted = phase_targets("left", ContactInput("movo", {**joints, "tilt_joint": -0.7,
                                                         "pan_joint": 0.2},
                                                c.positions, c.normals, c.forces, c.links,
                                                c.link_points), params)
    assert np.allclose(level.contact, tilted.contact, atol=1e-12)
    assert np.allclose(level.approach, tilted.approach, atol=1e-12)
