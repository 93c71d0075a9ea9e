"""Sources from the geometry: one per vessel cross-section, at its centre, on a mask with known
vessels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from taichi_capillary.applications.sources import vessel_centre_sources
from taichi_capillary.geometry import Geometry, GeometryError


def _three_vessels() -> Geometry:
    """Vessels at columns [2, 6), [10, 13) and (rows >= 8 only) [20, 28), dx = 0.5 um."""
    mask = np.zeros((16, 32), dtype=np.uint8)
    mask[:, 2:6] = 1
    mask[:, 10:13] = 1
    mask[8:, 20:28] = 1
    return Geometry(mask, 0.5)


def test_sources_sit_at_the_centres_of_the_vessels_crossing_the_height() -> None:
    geometry = _three_vessels()
    low = vessel_centre_sources(geometry, y_um=1.2)          # row 2: two vessels
    assert np.asarray(low) == pytest.approx(np.array([[2.0, 1.25], [5.75, 1.25]]))
    high = vessel_centre_sources(geometry, y_um=5.0)         # row 10: three vessels
    assert [x for x, _ in high] == pytest.approx([2.0, 5.75, 12.0])
    assert all(y == pytest.approx(5.25) for _, y in high)


def test_sources_wrap_the_height_and_skip_narrow_vessels() -> None:
    geometry = _three_vessels()
    assert vessel_centre_sources(geometry, 5.0 + geometry.height_um) == \
        vessel_centre_sources(geometry, 5.0)
    wide = vessel_centre_sources(geometry, 5.0, min_width_um=2.0)   # widths 2.0, 1.5, 4.0 um
    assert [x for x, _ in wide] == pytest.approx([2.0, 12.0])


def test_a_height_with_no_wide_enough_vessel_is_a_clear_error() -> None:
    with pytest.raises(GeometryError, match="by hand"):
        vessel_centre_sources(_three_vessels(), 1.0, min_width_um=5.0)


def test_distances_are_to_the_nearest_active_source_with_the_minimum_image_in_y() -> None:
    from taichi_capillary.applications.sources import nearest_source_distance_um

    height = 50.0
    sources = np.array([[10.0, 2.0], [30.0, 25.0], [10.0, 40.0]])
    robots = np.array([[10.0, 48.0], [28.0, 25.0], [20.0, 30.0]])
    rng = np.random.default_rng(3)
    for active in ([True, True, True], [False, True, True], [True, False, False],
                   [False, False, True]):
        got = nearest_source_distance_um(robots, sources, height, np.array(active))
        expected = []
        for x, y in robots:  # brute force over the active sources and three images in y
            expected.append(min(math.hypot(x - sx, y - sy + k * height)
                                for (sx, sy), on in zip(sources, active, strict=True) if on
                                for k in (-1, 0, 1)))
        assert got == pytest.approx(expected)
    # robot 0 at y = 48 is 4 um from the source at y = 2 through the seam
    assert nearest_source_distance_um(robots[:1], sources, height)[0] == pytest.approx(4.0)
    assert nearest_source_distance_um(robots[:1], sources, height,
                                      np.array([False, True, True]))[0] == pytest.approx(8.0)
    assert np.isinf(nearest_source_distance_um(robots, sources, height,
                                               np.zeros(3, dtype=bool))).all()
    points = rng.uniform(0, 50, size=(4, 5, 2))
    assert nearest_source_distance_um(points, sources, height).shape == (4, 5)
    with pytest.raises(ValueError, match="one per source"):
        nearest_source_distance_um(robots, sources, height, np.array([True, False]))
