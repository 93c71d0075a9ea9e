"""Geometry statistics on small masks with known answers: components, widths, crossings."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_capillary.geometry import (
    Geometry,
    fluid_fraction,
    percolating_fluid,
    periodic_components,
    vessel_runs,
    vessel_width_percentiles,
    vessels_crossing,
)


def _strip(ny: int, nx: int, left: int, width: int) -> np.ndarray:
    mask = np.zeros((ny, nx), dtype=np.uint8)
    mask[:, left:left + width] = 1
    return mask


def test_fluid_fraction_counts_fluid_cells() -> None:
    mask = _strip(10, 20, 3, 5)
    assert fluid_fraction(mask) == pytest.approx(50 / 200)
    assert fluid_fraction(Geometry(mask, 1.0)) == Geometry(mask, 1.0).fluid_fraction


def test_pieces_joined_only_through_the_seam_form_one_component() -> None:
    mask = np.zeros((12, 10), dtype=np.uint8)
    mask[:4, 2:5] = 1   # bottom piece touching row 0
    mask[8:, 2:5] = 1   # top piece touching row ny-1, same columns
    mask[5, 7] = 1      # an isolated cell
    labels = periodic_components(mask)
    assert labels.max() == 2
    assert labels[0, 3] == labels[-1, 3] != labels[5, 7]
    # A blob straddling the seam does not percolate: its copies in the strip never join.
    assert not percolating_fluid(mask).any()


def test_a_straight_and_a_wavy_channel_percolate_a_dead_end_does_not() -> None:
    ny, nx = 20, 30
    mask = _strip(ny, nx, 2, 3)                      # straight vertical channel
    for j in range(ny):                              # wavy channel, periodic in y
        offset = int(round(3 * np.sin(2 * np.pi * j / ny)))
        mask[j, 13 + offset:16 + offset] = 1
    mask[5:15, 24:27] = 1                            # a dead-end pocket touching neither edge
    percolating = percolating_fluid(mask)
    assert percolating[:, 2:5].all() and percolating[:, 9:20].sum() == 3 * ny
    assert not percolating[:, 24:27].any()
    assert periodic_components(mask).max() == 3


def test_a_u_turn_touching_the_seam_twice_does_not_percolate() -> None:
    mask = np.zeros((12, 12), dtype=np.uint8)
    mask[0:6, 2:4] = 1
    mask[0:6, 8:10] = 1
    mask[5:7, 2:10] = 1       # bottom of the U
    mask[-1, 2:4] = mask[-1, 8:10] = 0
    mask[-3:, 2:10] = 1       # a cap across the seam above: a closed loop, no winding
    assert periodic_components(mask).max() == 1
    assert not percolating_fluid(mask).any()


@pytest.mark.parametrize("width", [5, 6, 12, 13, 25])
def test_width_of_a_straight_vessel_is_its_cell_count(width: int) -> None:
    geometry = Geometry(_strip(40, 60, 10, width), dx_um=0.5)
    assert vessel_width_percentiles(geometry, (5, 50, 95)) == pytest.approx([0.5 * width] * 3)


@pytest.mark.parametrize("width", [8.0, 10.0, 13.0])
def test_width_of_a_45_degree_zigzag_vessel_is_within_one_and_a_half_cells(width: float) -> None:
    ny, nx = 160, 120
    j, i = np.mgrid[0:ny, 0:nx]
    centre_x = 40 + np.abs((j + 0.5) % ny - ny / 2)  # slopes of ±45°, periodic in y
    mask = (np.abs(i + 0.5 - centre_x) / np.sqrt(2) <= width / 2).astype(np.uint8)
    percentiles = vessel_width_percentiles(Geometry(mask, 1.0), (5, 50, 95))
    assert np.all(np.abs(percentiles - width) <= 1.5), percentiles


def test_widths_do_not_depend_on_where_the_seam_cuts() -> None:
    """A ring cut by the periodic seam measures the same as the whole ring (tiling)."""
    ny, nx = 80, 80
    j, i = np.mgrid[0:ny, 0:nx]
    radius = np.hypot(i + 0.5 - 40, j + 0.5 - 40)
    ring = ((radius >= 20) & (radius <= 28)).astype(np.uint8)
    shifted = np.roll(ring, 40, axis=0)   # the ring now straddles the seam
    whole = vessel_width_percentiles(Geometry(ring, 1.0), (5, 50, 95))
    cut = vessel_width_percentiles(Geometry(shifted, 1.0), (5, 50, 95))
    assert cut == pytest.approx(whole)
    assert 7.0 <= whole[1] <= 10.0


def test_vessels_crossing_counts_fluid_runs_and_wraps_in_y() -> None:
    mask = np.zeros((10, 30), dtype=np.uint8)
    mask[:, 2:5] = mask[:, 10:11] = mask[:, 20:28] = 1
    mask[4, 5:10] = 1  # a cross-link on row 4 merges the first two runs there
    geometry = Geometry(mask, dx_um=2.0)
    assert vessels_crossing(geometry, 1.0) == 3
    assert vessel_runs(geometry, 1.0) == [(4.0, 10.0), (20.0, 22.0), (40.0, 56.0)]
    assert vessels_crossing(geometry, 9.0) == 2        # row 4 (y in [8, 10))
    assert vessels_crossing(geometry, 9.0 + geometry.height_um) == 2
