"""The grid value: sizes, cell centres, validation, and the minimum image (NumPy vs Taichi)."""

import numpy as np
import pytest
import taichi as ti

from taichi_capillary.geometry import default_geometry
from taichi_capillary.grid import (
    Grid,
    GridError,
    minimum_image,
    minimum_image_along,
    minimum_image_within,
)

F64_1 = ti.types.ndarray(dtype=ti.f64, ndim=1)


def test_grid_shape_matches_how_geometry_masks_are_indexed() -> None:
    geometry = default_geometry()
    grid = Grid.of_shape(geometry.mask.shape, geometry.dx_um)
    assert grid.shape == geometry.mask.shape == (grid.ny, grid.nx)
    assert (grid.nx, grid.ny) == (504, 464)
    assert grid.width_um == pytest.approx(200.0)
    assert grid.height_um == pytest.approx(464 * 200.0 / 504)


def test_cell_centres_are_half_a_cell_inside_each_cell() -> None:
    grid = Grid(nx=3, ny=2, dx_um=0.5)
    x, y = grid.cell_centres_um()
    assert x.shape == y.shape == grid.shape
    np.testing.assert_allclose(x, [[0.25, 0.75, 1.25]] * 2)
    np.testing.assert_allclose(y, [[0.25] * 3, [0.75] * 3])
    assert grid.cell_centre_um(2, 1) == (pytest.approx(1.25), pytest.approx(0.75))
    i, j = grid.cell_of_um(x, y)
    np.testing.assert_array_equal(i, np.indices(grid.shape)[1])
    np.testing.assert_array_equal(j, np.indices(grid.shape)[0])


def test_minimum_image_folds_only_periodic_axes_into_half_a_period() -> None:
    grid = Grid(nx=10, ny=8, dx_um=1.0, periodic_x=False, periodic_y=True)
    delta = np.array([[7.0, 7.0], [-7.0, -7.0], [3.0, 3.0], [1.0, 17.0]])
    folded = grid.minimum_image_um(delta)
    np.testing.assert_allclose(folded[:, 0], delta[:, 0])  # x bounded: unchanged
    np.testing.assert_allclose(folded[:, 1], [-1.0, 1.0, 3.0, 1.0])
    both = Grid(nx=10, ny=8, dx_um=1.0, periodic_x=True).minimum_image_um(delta)
    np.testing.assert_allclose(both[:, 0], [-3.0, 3.0, 3.0, 1.0])
    rng = np.random.default_rng(3)
    random = rng.uniform(-40, 40, size=(500, 2))
    result = Grid(nx=10, ny=8, dx_um=1.0, periodic_x=True).minimum_image_um(random)
    assert np.all(np.abs(result) <= np.array([5.0, 4.0]) + 1e-12)
    # the folded displacement differs from the input by whole periods
    periods = (random - result) / np.array([10.0, 8.0])
    np.testing.assert_allclose(periods, np.round(periods), atol=1e-9)


@ti.kernel
def _fold(delta: F64_1, period: ti.f64, out: F64_1):
    for k in delta:
        out[k] = minimum_image(delta[k], period)


def test_taichi_minimum_image_matches_numpy(taichi_cpu) -> None:
    rng = np.random.default_rng(7)
    delta = rng.uniform(-50.0, 50.0, size=257)
    delta = delta[np.abs(np.abs(np.mod(delta, 9.5)) - 4.75) > 1e-6]  # no exact half-period ties
    out = np.zeros_like(delta)
    _fold(delta, 9.5, out)
    np.testing.assert_allclose(out, minimum_image_along(delta, 9.5), atol=1e-12)


@pytest.mark.parametrize(("keywords", "message"), [
    ({"nx": 0, "ny": 4, "dx_um": 1.0}, "nx must be a positive"),
    ({"nx": 4, "ny": 2.5, "dx_um": 1.0}, "ny must be a positive"),
    ({"nx": 4, "ny": 4, "dx_um": -1.0}, "dx_um must be a positive"),
    ({"nx": 4, "ny": 4, "dx_um": float("nan")}, "dx_um must be a positive"),
    ({"nx": 4, "ny": 4, "dx_um": 1.0, "periodic_y": "yes"}, "periodic_y must be True or False"),
])
def test_grid_rejects_unusable_descriptions_with_a_clear_message(keywords, message) -> None:
    with pytest.raises(GridError, match=message):
        Grid(**keywords)


@ti.kernel
def _fold_within(delta: F64_1, period: ti.f64, periodic: ti.i32, out: F64_1):
    for k in delta:
        out[k] = minimum_image_within(delta[k], period, periodic)


def test_in_domain_minimum_image_of_the_kernels_matches_numpy(taichi_cpu) -> None:
    # separations of two wrapped positions: |d| < period
    rng = np.random.default_rng(11)
    positions = rng.uniform(0.0, 9.5, size=(2, 301))
    delta = positions[0] - positions[1]
    delta = delta[np.abs(np.abs(delta) - 4.75) > 1e-6]
    out = np.zeros_like(delta)
    _fold_within(delta, 9.5, 1, out)
    np.testing.assert_array_equal(out, minimum_image_along(delta, 9.5))
    assert np.abs(out).max() <= 4.75
    _fold_within(delta, 9.5, 0, out)  # a bounded axis is left alone
    np.testing.assert_array_equal(out, delta)
