"""Two-contact stability about the chord (grasp_stability.py, refine's "unstable_chord")."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers.clouds import sphere_cloud
from unicontact_planner.grasp_stability import (chord_tipping_stiffness, stable_about_chord,
                                                torsional_capacity)
from unicontact_planner.refine import RefineConfig, refine


def test_tipping_stiffness_is_the_second_derivative_of_the_load_potential():
    """f . r against minus a central second difference of V(theta) = f . p_com(theta), the com
    turned about the chord by scipy's rotation (the load is -f at the com)."""
    rng = np.random.default_rng(5)
    h = 1e-4
    for _ in range(20):
        p = rng.normal(scale=0.03, size=(2, 3))
        com, f = rng.normal(scale=0.02, size=3), rng.normal(scale=5.0, size=3)
        a = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])

        def potential(theta):
            return f @ (p[0] + Rotation.from_rotvec(theta * a).apply(com - p[0]))

        second = (potential(h) - 2 * potential(0.0) + potential(-h)) / h ** 2
        assert chord_tipping_stiffness(p, f, com) == pytest.approx(-second, rel=1e-5, abs=1e-9)


def test_cradle_tips_and_hanging_pinch_holds():
    """Lifting (f up) with the chord 2 cm below the com tips, 2 cm above it hangs; a chord
    0.1 mm below the com is held by 5 mm pads squeezing 5 N along the chord; K = 3 is not
    judged here."""
    f = np.array([0.0, 0.0, 4.5])
    normals = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    forces = np.array([[5.0, 0.0, 2.25], [-5.0, 0.0, 2.25]])
    for z, stable in ((-0.02, False), (0.02, True), (-1e-4, True)):
        p = np.array([[-0.03, 0.0, z], [0.03, 0.0, z]])
        assert stable_about_chord(p, normals, forces, f, np.zeros(3), 0.4, 0.005,
                                  np.radians(10.0)) is stable
    capacity = torsional_capacity(normals, forces, np.array([1.0, 0.0, 0.0]), 0.4, 0.005)
    assert capacity == pytest.approx(2 * (2 / 3) * 0.4 * 0.005 * 5.0)
    assert stable_about_chord(np.zeros((3, 3)), normals, forces, f, np.ones(3), 0.4, 0.0, 1.0)


def test_refinement_refuses_a_two_contact_cradle_on_a_sphere():
    """Two contacts on a sphere 45 deg below its equator lifting it: the plan balances the
    wrench (it converges without the check) but is an inverted pendulum about its chord
    (the chord well below the com), so refine stops "unstable_chord"; started 45 deg above,
    the refinement converges and passes."""
    p, n = sphere_cloud(2048, 0.03, rng=3)
    labels = (p[:, 0] > 0).astype(np.int64)
    wrench = np.array([0.0, 0.0, 4.5, 0.0, 0.0, 0.0])
    outcomes = {}
    for side in (-1.0, 1.0):
        targets = 0.03 * np.array([[np.sqrt(0.5), 0.0, side * np.sqrt(0.5)],
                                   [-np.sqrt(0.5), 0.0, side * np.sqrt(0.5)]])
        idx = np.array([int(np.argmin(np.linalg.norm(p - t, axis=1))) for t in targets])
        for check in (True, False):
            r = refine(p, n, labels, idx, wrench, np.zeros(3), RefineConfig(chord_stability=check))
            outcomes[side, check] = r.stop_reason
            if (side, check) == (-1.0, True):
                assert chord_tipping_stiffness(r.positions, wrench[:3], np.zeros(3)) > 0.05
    assert outcomes[-1.0, False] == "converged" and outcomes[-1.0, True] == "unstable_chord"
    assert outcomes[1.0, True] == "converged"
