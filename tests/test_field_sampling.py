"""Bilinear, y-periodic sampling: the Taichi funcs against their NumPy twin, and its properties.

(No ``from __future__ import annotations``: Taichi reads the kernel annotations at definition.)
"""


import numpy as np
import pytest
import taichi as ti
import torch

from taichi_capillary.sampling import (
    bilinear_periodic_y,
    bilinear_periodic_y_batch,
    bilinear_periodic_y_numpy,
    bilinear_periodic_y_vec2,
    bilinear_periodic_y_vec2_batch,
    sample_bilinear_periodic_y,
)

NY, NX, DX = 13, 9, 0.7
HEIGHT, WIDTH = NY * DX, NX * DX


@ti.kernel
def _sample_batch(grid: ti.types.ndarray(dtype=ti.f32, ndim=3),
                  x: ti.types.ndarray(dtype=ti.f32, ndim=1),
                  y: ti.types.ndarray(dtype=ti.f32, ndim=1),
                  dx_um: ti.f32, out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    for b, p in ti.ndrange(grid.shape[0], x.shape[0]):
        out[b, p] = bilinear_periodic_y_batch(grid, b, x[p], y[p], dx_um)


@ti.kernel
def _sample_vec2(grid: ti.types.ndarray(dtype=ti.f32, ndim=3),
                 x: ti.types.ndarray(dtype=ti.f32, ndim=1),
                 y: ti.types.ndarray(dtype=ti.f32, ndim=1),
                 dx_um: ti.f32, out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    for p in x:
        value = bilinear_periodic_y_vec2(grid, x[p], y[p], dx_um)
        out[p, 0] = value[0]
        out[p, 1] = value[1]


@ti.kernel
def _sample_vec2_batch(grid: ti.types.ndarray(dtype=ti.f32, ndim=4),
                       x: ti.types.ndarray(dtype=ti.f32, ndim=1),
                       y: ti.types.ndarray(dtype=ti.f32, ndim=1),
                       dx_um: ti.f32, out: ti.types.ndarray(dtype=ti.f32, ndim=3)):
    for b, p in ti.ndrange(grid.shape[0], x.shape[0]):
        value = bilinear_periodic_y_vec2_batch(grid, b, x[p], y[p], dx_um)
        out[b, p, 0] = value[0]
        out[b, p, 1] = value[1]


@ti.kernel
def _sample_field(grid: ti.template(), x: ti.types.ndarray(dtype=ti.f32, ndim=1),
                  y: ti.types.ndarray(dtype=ti.f32, ndim=1), dx_um: ti.f32,
                  out: ti.types.ndarray(dtype=ti.f32, ndim=1)):
    for p in x:
        out[p] = bilinear_periodic_y(grid, x[p], y[p], dx_um)


def _points(seed: int = 0, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Random points inside, across the y seam, beyond both y edges and near/outside the x edges."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([
        rng.uniform(0, WIDTH, n),
        rng.uniform(-0.5 * DX, 1.0 * DX, n // 4),            # left edge, incl. outside
        rng.uniform(WIDTH - DX, WIDTH + 0.5 * DX, n // 4),   # right edge, incl. outside
        rng.uniform(0, WIDTH, n // 2),
    ])
    y = np.concatenate([
        rng.uniform(0, HEIGHT, n),
        rng.uniform(0, HEIGHT, n // 4),
        rng.uniform(0, HEIGHT, n // 4),
        np.concatenate([rng.uniform(-DX, DX, n // 4),                    # across the seam
                        rng.uniform(-2.5 * HEIGHT, 3.5 * HEIGHT, n // 4)]),  # far images
    ])
    return x.astype(np.float32), y.astype(np.float32)


def _grid(*extra: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(*extra,)).astype(np.float32)


def test_taichi_scalar_sampling_matches_numpy_twin(taichi_cpu) -> None:
    grid = _grid(NY, NX)
    x, y = _points()
    out = torch.zeros(x.size, dtype=torch.float32)
    sample_bilinear_periodic_y(torch.from_numpy(grid), torch.from_numpy(x), torch.from_numpy(y),
                               DX, out)
    expected = bilinear_periodic_y_numpy(grid, x, y, DX)
    np.testing.assert_allclose(out.numpy(), expected, rtol=0, atol=2e-5)


def test_taichi_scalar_sampling_of_a_field_matches_numpy_twin(taichi_cpu) -> None:
    grid = _grid(NY, NX, seed=5)
    field = ti.field(ti.f32, shape=(NY, NX))
    field.from_numpy(grid)
    x, y = _points(seed=6)
    out = torch.zeros(x.size, dtype=torch.float32)
    _sample_field(field, torch.from_numpy(x), torch.from_numpy(y), DX, out)
    np.testing.assert_allclose(out.numpy(), bilinear_periodic_y_numpy(grid, x, y, DX),
                               rtol=0, atol=2e-5)


def test_taichi_batched_sampling_matches_numpy_twin_per_slice(taichi_cpu) -> None:
    grid = _grid(3, NY, NX, seed=2)
    x, y = _points(seed=3)
    out = torch.zeros((3, x.size), dtype=torch.float32)
    _sample_batch(torch.from_numpy(grid), torch.from_numpy(x), torch.from_numpy(y), DX, out)
    for b in range(3):
        np.testing.assert_allclose(out[b].numpy(), bilinear_periodic_y_numpy(grid[b], x, y, DX),
                                   rtol=0, atol=2e-5)


def test_taichi_vector_sampling_matches_numpy_twin(taichi_cpu) -> None:
    grid = _grid(NY, NX, 2, seed=4)
    x, y = _points(seed=5)
    out = torch.zeros((x.size, 2), dtype=torch.float32)
    _sample_vec2(torch.from_numpy(grid), torch.from_numpy(x), torch.from_numpy(y), DX, out)
    np.testing.assert_allclose(out.numpy(), bilinear_periodic_y_numpy(grid, x, y, DX),
                               rtol=0, atol=2e-5)
    batched = _grid(2, NY, NX, 2, seed=7)
    out_b = torch.zeros((2, x.size, 2), dtype=torch.float32)
    _sample_vec2_batch(torch.from_numpy(batched), torch.from_numpy(x), torch.from_numpy(y), DX,
                       out_b)
    for b in range(2):
        np.testing.assert_allclose(out_b[b].numpy(),
                                   bilinear_periodic_y_numpy(batched[b], x, y, DX),
                                   rtol=0, atol=2e-5)


def test_sampling_at_cell_centres_returns_grid_values() -> None:
    grid = _grid(NY, NX, seed=8).astype(np.float64)
    j, i = np.meshgrid(np.arange(NY), np.arange(NX), indexing="ij")
    values = bilinear_periodic_y_numpy(grid, (i + 0.5) * DX, (j + 0.5) * DX, DX)
    np.testing.assert_allclose(values, grid, atol=1e-12)


def test_sampling_reproduces_linear_function_between_centres() -> None:
    # g = 2 + 3x - 0.5y at the centres; bilinear interpolation is exact for it inside the hull.
    j, i = np.meshgrid(np.arange(NY), np.arange(NX), indexing="ij")
    grid = 2 + 3 * (i + 0.5) * DX - 0.5 * (j + 0.5) * DX
    rng = np.random.default_rng(9)
    x = rng.uniform(0.5 * DX, WIDTH - 0.5 * DX, 500)
    y = rng.uniform(0.5 * DX, HEIGHT - 0.5 * DX, 500)
    np.testing.assert_allclose(bilinear_periodic_y_numpy(grid, x, y, DX), 2 + 3 * x - 0.5 * y,
                               atol=1e-12)


def test_sampling_is_periodic_in_y_and_interpolates_across_the_seam() -> None:
    grid = _grid(NY, NX, seed=10).astype(np.float64)
    rng = np.random.default_rng(11)
    x = rng.uniform(0, WIDTH, 200)
    y = rng.uniform(0, HEIGHT, 200)
    base = bilinear_periodic_y_numpy(grid, x, y, DX)
    for shift in (-2, -1, 1, 3):
        np.testing.assert_allclose(bilinear_periodic_y_numpy(grid, x, y + shift * HEIGHT, DX),
                                   base, atol=1e-9)
    # On the seam (y = 0 = H) the value is the mean of the top and bottom rows' centres.
    xc = (np.arange(NX) + 0.5) * DX
    seam = bilinear_periodic_y_numpy(grid, xc, np.zeros(NX), DX)
    np.testing.assert_allclose(seam, 0.5 * (grid[0] + grid[-1]), atol=1e-12)


def test_sampling_clamps_x_to_edge_cells() -> None:
    grid = _grid(NY, NX, seed=12).astype(np.float64)
    y = (np.arange(NY) + 0.5) * DX
    np.testing.assert_allclose(bilinear_periodic_y_numpy(grid, np.full(NY, -3.0), y, DX),
                               grid[:, 0], atol=1e-12)
    np.testing.assert_allclose(bilinear_periodic_y_numpy(grid, np.full(NY, WIDTH + 5.0), y, DX),
                               grid[:, -1], atol=1e-12)


def test_sampling_rejects_bad_grids() -> None:
    with pytest.raises(ValueError, match="nx >= 2"):
        bilinear_periodic_y_numpy(np.zeros((4, 1)), 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="dx_um"):
        bilinear_periodic_y_numpy(np.zeros((4, 4)), 0.0, 0.0, 0.0)


def test_periodic_x_sampling_wraps_x_like_y() -> None:
    grid = _grid(NY, NX, seed=9).astype(np.float64)
    x, y = (values.astype(np.float64) for values in _points(seed=10))
    base = bilinear_periodic_y_numpy(grid, x, y, DX, periodic_x=True)
    for shift in (-2, 1, 3):
        np.testing.assert_allclose(
            bilinear_periodic_y_numpy(grid, x + shift * WIDTH, y, DX, periodic_x=True), base,
            rtol=0, atol=1e-9)
    i, j = np.meshgrid(np.arange(NX), np.arange(NY))
    np.testing.assert_allclose(
        bilinear_periodic_y_numpy(grid, (i + 0.5) * DX, (j + 0.5) * DX, DX, periodic_x=True),
        grid, rtol=0, atol=1e-12)
    # on the x seam: halfway between the last and the first column (clamped: the first column)
    rows = (np.arange(NY) + 0.5) * DX
    seam = bilinear_periodic_y_numpy(grid, np.zeros(NY), rows, DX, periodic_x=True)
    np.testing.assert_allclose(seam, 0.5 * (grid[:, 0] + grid[:, -1]), rtol=0, atol=1e-12)
    clamped = bilinear_periodic_y_numpy(grid, np.zeros(NY), rows, DX)
    np.testing.assert_allclose(clamped, grid[:, 0], rtol=0, atol=1e-12)
