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
