"""`unicontact bench field` (bench/field_readings.py): its counts and its geometry against values
worked out by hand."""

from __future__ import annotations

import numpy as np

from unicontact_perception.shapes import Box, Sphere
from unicontact_planner.bench.field_readings import (Queries, _sphere_trace, feature_samples,
                                                     reading_figures, summarise)
from unicontact_planner.bench.objects_shapes import Placed


def test_counts_follow_the_definitions():
    # depth (> 0 inside) and reading [mm]; the first two are edge queries
    depth = np.array([-2.0, 2.0, -0.3, -1.0, 1.5, 3.0]) * 1e-3
    reading = np.array([1.5, -0.1, 2.0, 1.0, 0.5, 0.0]) * 1e-3
    edge = np.array([True, True, False, False, False, False])
    ones = np.ones(6, bool)
    closed = reading_figures(reading, Queries(np.zeros((6, 3)), depth, edge, ones,
                                              ~ones, ones), view=False)
    # edge: one truly outside read deeper than 1.2 mm, one inside read free
    assert (closed["edge"]["false_inside"], closed["edge"]["outside"]) == (1, 1)
    assert (closed["edge"]["false_outside"], closed["edge"]["inside"]) == (1, 1)
    # smooth: -0.3 mm is not "outside" (margin 0.5 mm); 3.0 mm read 0.0 is free
    assert (closed["smooth"]["false_inside"], closed["smooth"]["outside"]) == (0, 1)
    assert (closed["smooth"]["false_outside"], closed["smooth"]["inside"]) == (1, 2)
    s = summarise([closed["edge"], closed["smooth"]])
    assert s["false_inside_rate"] == 0.5 and s["false_outside_rate"] == 2 / 3
    errors = np.abs(reading - depth) * 1e3
    assert s["err_max_mm"] == np.max(errors) and s["n"] == 6
    # a view: unseen outside queries read free count, unobserved ones give no errors
    unseen = np.array([False, False, True, True, False, False])
    observed = np.array([True, True, True, False, True, True])
    view = reading_figures(reading, Queries(np.zeros((6, 3)), depth, edge, ~unseen, unseen,
                                            observed), view=True)
    assert view["smooth"]["unseen_outside"] == 2 and view["smooth"]["unseen_free"] == 0
    assert view["smooth"]["outside"] == 0      # both truly outside ones are unseen
    assert len(view["smooth"]["errors"]) == 2  # the two inside ones


def test_sphere_tracing_hits_a_sphere_where_it_is():
    shape = Placed(Sphere(0.03), np.eye(3), np.zeros(3))
    camera = np.array([0.0, 0.0, 0.9])
    rng = np.random.default_rng(0)
    target = rng.uniform(-0.02, 0.02, size=(200, 3))
    dirs = target - camera
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    hit = _sphere_trace(shape, 0.05)(camera, dirs, np.full(200, 2.0))
    # ray-sphere intersection: |c + t d| = r, nearest root
    b = dirs @ camera
    exact = -b - np.sqrt(b ** 2 - (camera @ camera - 0.03 ** 2))
    np.testing.assert_allclose(hit, exact, atol=5e-5)   # stops within 2e-5 of the surface


def test_feature_samples_are_those_near_edges():
    box = Placed(Box((0.1, 0.08, 0.06)), np.eye(3), np.zeros(3))
    points, normals = box.sample(20000, np.random.default_rng(1))
    near = feature_samples(points, normals)
    gap = np.sort(box.shape.half - np.abs(points), axis=1)[:, 1]   # to the nearest edge
    assert np.all(gap[near] < 5e-3) and np.all(near[gap < 0.5e-3])
