"""Discs rasterised onto a mask, and the flux through one cut split by column."""

from __future__ import annotations

import numpy as np
import pytest


def _reference_discs(shape, centres, radii) -> np.ndarray:
    """Independent brute force over every cell and every periodic image in y."""
    ny, nx = shape
    solid = np.zeros(shape, dtype=bool)
    for j in range(ny):
        for i in range(nx):
            for (x, y), r in zip(centres, radii, strict=True):
                for image in (-ny, 0, ny):
                    if (i + 0.5 - x) ** 2 + (j + 0.5 - (y + image)) ** 2 <= r**2:
                        solid[j, i] = True
                if int(np.floor(x)) == i and int(np.floor(y)) % ny == j:
                    solid[j, i] = True
    return solid


def test_solid_discs_match_a_brute_force_rasterisation_across_the_periodic_seam():
    from lbm import solid_discs

    rng = np.random.default_rng(3)
    shape = (17, 13)
    centres = np.column_stack([rng.uniform(-1, 14, 12), rng.uniform(-3, 20, 12)])
    centres[0] = (6.2, 16.7)  # straddles the seam
    centres[1] = (0.3, 4.0)  # straddles the left wall
    radii = rng.uniform(0.0, 3.5, 12)
    radii[2] = 0.1  # smaller than a cell: only its own cell
    expected = _reference_discs(shape, np.column_stack([centres[:, 0], centres[:, 1] % 17]),
                                radii)
    assert np.array_equal(solid_discs(shape, centres, radii), expected)
    assert solid_discs(shape, centres[2:3], radii[2:3]).sum() == 1


def test_add_discs_only_removes_fluid_and_rejects_bad_radii():
    from lbm import add_discs

    mask = np.ones((10, 10), dtype=np.uint8)
    mask[:, :2] = 0
    out = add_discs(mask, [[1.0, 5.0], [6.0, 5.0]], [2.0, 1.0])
    assert out.dtype == np.uint8 and np.all(out <= mask)
    assert out[5, 6] == 0 and out[5, 2] == 0 and out[5, 3] == 1 and out[0, 9] == 1
    with pytest.raises(ValueError, match="radii"):
        add_discs(mask, [[1.0, 1.0]], [-1.0])


def test_cut_flux_by_column_sums_to_the_row_flux_and_splits_symmetric_channels_evenly(
        taichi_cpu):
    import lbm

    mask = np.zeros((40, 21), dtype=np.uint8)
    mask[:, 2:8] = 1
    mask[:, 13:19] = 1  # the mirror image of the first channel about x = 10.5
    mask[18:23, 2:19] = 1  # a cross link
    config = lbm.SolverConfig(cut_row=30, tolerance=1e-9, max_steps=20_000)
    flow = lbm.solve_steady(mask, config)
    assert flow.converged
    columns = flow.cut_flux_per_column
    assert columns.shape == (21,)
    assert np.all(columns[mask[30] == 0] == 0)
    assert columns.sum() == pytest.approx(flow.flux_per_row[30], rel=1e-12)
    left, right = columns[:11].sum(), columns[11:].sum()
    assert left == pytest.approx(right, rel=1e-9)
    assert lbm.solve_steady(mask, config.replace(cut_row=None)).cut_flux_per_column is None
