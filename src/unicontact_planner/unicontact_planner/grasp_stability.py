"""Stability of a two-contact grasp about its chord (ROS-free).

Two point contacts cannot resist any torque about the line through them (the chord):
the plan balances the wrench's moment about it exactly, but whether that equilibrium
holds under the load is second order. Turning the object by theta about the chord
(axis a through contact p1) moves the centre of mass by a x r (r: the com's offset
from the chord, perpendicular to it); the load the hand resists is -f (f the wrench's
force part, applied at the com), so the potential is V(theta) = f . p_com(theta) and

    V''(0) = -f . r        (a constant world torque adds nothing)

The grasp is stable (a potential minimum) iff f . r <= 0: the com hangs on the far side
of the chord from where the force pushes it. A "cradle" that lifts an object with both
contacts below its com (f . r > 0, the cheapest forces the minimum-force QP finds) is
an inverted pendulum: in MuJoCo such pinches on spheres, superquadrics and unions
rolled out (docs/physical_validity.md).

Fingertips are soft pads, not points: a pad of radius rho pressed by f_n resists twisting
about its normal n by up to (2/3) mu rho f_n (the MuJoCo soft contact simcheck uses), so
about the chord by that times |n . a|. A tipping torque (f . r) theta stays within that
sum up to theta = tip_angle when f . r <= capacity / tip_angle: an equator pinch whose
chord passes 0.1 mm below the com is accepted, a cradle 2 cm below it is not.
"""

from __future__ import annotations

import numpy as np

# [N m / rad]: f . r within rounding of zero counts as neutral (com on the chord).
NEUTRAL_TOLERANCE = 1e-9


def chord_tipping_stiffness(positions: np.ndarray, force: np.ndarray, com: np.ndarray) -> float:
    """f . r [N m / rad] of a two-contact grasp (module doc): > 0 unstable about the chord.
    positions [2, 3] [m], force [3] [N] (the target wrench's force), com [3] [m]."""
    p = np.asarray(positions, dtype=float).reshape(2, 3)
    chord = p[1] - p[0]
    length = float(np.linalg.norm(chord))
    if length < 1e-12:
        return 0.0
    a = chord / length
    offset = np.asarray(com, dtype=float).reshape(3) - p[0]
    r = offset - (offset @ a) * a
    return float(np.asarray(force, dtype=float).reshape(3) @ r)


def torsional_capacity(normals: np.ndarray, forces: np.ndarray, chord: np.ndarray, mu: float,
                       pad_radius: float) -> float:
    """Largest torque [N m] soft pads of radius `pad_radius` [m] resist about the unit
    `chord` axis: sum_i (2/3) mu rho f_n,i |n_i . a| (normals [K, 3] inward unit, forces
    [K, 3] [N])."""
    n = np.asarray(normals, dtype=float)
    fn = np.maximum(np.einsum("ij,ij->i", np.asarray(forces, dtype=float), n), 0.0)
    return float((2.0 / 3.0) * mu * pad_radius * np.sum(fn * np.abs(n @ chord)))


def stable_about_chord(positions: np.ndarray, normals: np.ndarray, forces: np.ndarray,
                       load_force: np.ndarray, com: np.ndarray, mu: float,
                       pad_radius: float, tip_angle: float) -> bool:
    """True unless a two-contact grasp tips about its chord by `tip_angle` [rad] under the
    target wrench's force `load_force` [3] [N] (module doc; pad_radius [m], mu the
    planning coefficient); always True for K != 2."""
    p = np.asarray(positions, dtype=float)
    if p.shape[0] != 2:
        return True
    chord = p[1] - p[0]
    if np.linalg.norm(chord) < 1e-12:
        return True
    allowed = torsional_capacity(normals, forces, chord / np.linalg.norm(chord), mu,
                                 pad_radius) / tip_angle
    return bool(chord_tipping_stiffness(p, load_force, com) <= allowed + NEUTRAL_TOLERANCE)
