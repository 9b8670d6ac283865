"""The hit boxes' polygons and centroids, built for the hits only, equal the whole observation's."""

from __future__ import annotations

import numpy as np
import shapely

from navsafe.pdms.observation import Observation


def test_polygons_and_centroids_of_some_boxes_equal_the_full_arrays():
    rng = np.random.default_rng(3)
    s, m = 11, 7
    present = rng.random((s, m)) < 0.7
    obs = Observation.from_boxes([f"t{i}" for i in range(m)], ["vehicle"] * m, rng.uniform(-50, 50, (s, m, 2)),
                                 rng.uniform(-3, 3, (s, m)), rng.uniform(3, 6, m), rng.uniform(1.5, 2.5, m),
                                 present=present)
    t, j = rng.integers(0, s, 40), rng.integers(0, m, 40)  # present and absent boxes
    lazy_polygons, lazy_centroids = obs.polygons_of(t, j), obs.centroids_of(t, j)  # before the full arrays exist
    full_polygons, full_centroids = obs.polygons[t, j], obs.centroids[t, j]
    for a, b in zip(lazy_polygons, full_polygons):
        assert (a is None) == (b is None) and (a is None or shapely.equals_exact(a, b, tolerance=0.0))
    np.testing.assert_array_equal(lazy_centroids, full_centroids)
    assert np.isnan(lazy_centroids[~present[t, j]]).all() and not np.isnan(lazy_centroids[present[t, j]]).any()


def test_boxes_asked_for_again_come_from_what_was_built_and_stay_equal():
    # the vocabulary's many proposals hit the same boxes: each box is built once, later calls reuse it
    rng = np.random.default_rng(5)
    s, m = 9, 6
    present = rng.random((s, m)) < 0.6
    make = lambda: Observation.from_boxes(  # noqa: E731 - two equal observations
        [f"t{i}" for i in range(m)], ["vehicle"] * m, np.random.default_rng(8).uniform(-40, 40, (s, m, 2)),
        np.random.default_rng(9).uniform(-3, 3, (s, m)), np.full(m, 4.5), np.full(m, 2.0), present=present)
    lazy, full = make(), make()
    batches = [(rng.integers(0, s, 50), rng.integers(0, m, 50)) for _ in range(3)]
    batches.append((np.zeros(0, dtype=int), np.zeros(0, dtype=int)))
    absent = np.argwhere(~present)
    batches.append((absent[:, 0], absent[:, 1]))
    for t, j in batches:
        np.testing.assert_array_equal(lazy.centroids_of(t, j), full.centroids[t, j])
        for a, b in zip(lazy.polygons_of(t, j), full.polygons[t, j]):
            assert (a is None) == (b is None) and (a is None or shapely.equals_exact(a, b, tolerance=0.0))
    built = lazy.__dict__["_box_polygons"][1]
    asked = np.zeros((s, m), dtype=bool)
    for t, j in batches:
        asked[t, j] = True
    assert (built == (asked & present)).all()  # exactly the present boxes asked for, each once
    t, j = batches[0]
    first = lazy.polygons_of(t, j)
    again = lazy.polygons_of(t, j)
    assert all(a is b for a, b in zip(first, again))  # the same objects, not rebuilt
