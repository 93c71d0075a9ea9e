"""Bilinear sampling of cell-centred grids that are periodic in y (SPEC sections 1, 4 and 5).

Convention, shared by the chemical field and the flow field:

* a grid is an array ``[j, i]`` (row ``j = 0`` at the bottom, y up), optionally with a leading batch
  axis ``[b, j, i]`` and/or a trailing component axis ``[j, i, c]``;
* the value ``grid[j, i]`` lives at the cell centre ``((i + 1/2) dx, (j + 1/2) dx)``;
* y is periodic with period ``H = ny * dx``: ``y`` is wrapped into ``[0, H)`` and row ``ny - 1``
  interpolates with row ``0`` across the seam;
* x is bounded by walls: ``x`` is clamped to the outermost cell centres, so a position left of the
  first centre gets the value of column 0 (no extrapolation).

For a wrapped position ``y_w`` the stencil is ``s_y = y_w/dx - 1/2``, ``j0 = floor(s_y) mod ny``,
``j1 = (j0 + 1) mod ny``, ``t_y = s_y - floor(s_y)``; in x ``s_x = clamp(x/dx - 1/2, 0, nx - 1)``,
``i0 = min(floor(s_x), nx - 2)``, ``i1 = i0 + 1``, ``t_x = s_x - i0``. The value is
``(1-t_x)(1-t_y) g[j0,i0] + t_x(1-t_y) g[j0,i1] + (1-t_x) t_y g[j1,i0] + t_x t_y g[j1,i1]``.
Grids need ``nx >= 2``.

The ``@ti.func`` versions take the grid as ``ti.template()``, so a caller's kernel can pass a Taichi
ndarray (a torch tensor given as ``ti.types.ndarray(dtype=ti.f32, ndim=2)``) or a field:

* ``bilinear_periodic_y(grid, x_um, y_um, dx_um)`` for ``[ny, nx]``;
* ``bilinear_periodic_y_batch(grid, b, x_um, y_um, dx_um)`` for ``[B, ny, nx]``;
* ``bilinear_periodic_y_vec2(grid, x_um, y_um, dx_um)`` for ``[ny, nx, 2]`` (returns a 2-vector);
* ``bilinear_periodic_y_vec2_batch(grid, b, x_um, y_um, dx_um)`` for ``[B, ny, nx, 2]``.

``bilinear_periodic_y_numpy`` is the vectorised NumPy twin; ``sample_bilinear_periodic_y`` is a thin
kernel that samples a scalar grid at many points (for Python callers and tests).

This module deliberately has no ``from __future__ import annotations``: Taichi evaluates the
annotations (``ti.template()``, ``ti.types.ndarray``) when it compiles a function.
"""


import numpy as np
import taichi as ti

# ----------------------------------------------------------------------------------------------
# Per-point physics-free helpers (@ti.func)
# ----------------------------------------------------------------------------------------------


@ti.func
def periodic_y_stencil(x_um, y_um, dx_um, nx, ny):
    """Indices and weights of the bilinear stencil at (x_um, y_um).

    Returns ``(i0, i1, j0, j1, t_x, t_y)`` as described in the module docstring.
    """
    s_x = ti.min(ti.max(x_um / dx_um - 0.5, 0.0), nx - 1.0)
    i0 = ti.min(ti.cast(ti.floor(s_x), ti.i32), nx - 2)
    t_x = s_x - i0
    height_um = ny * dx_um
    y_wrapped = y_um - height_um * ti.floor(y_um / height_um)
    s_y = y_wrapped / dx_um - 0.5
    j_floor = ti.floor(s_y)
    t_y = s_y - j_floor
    j0 = ((ti.cast(j_floor, ti.i32) % ny) + ny) % ny
    j1 = (j0 + 1) % ny
    return i0, i0 + 1, j0, j1, t_x, t_y


@ti.func
def bilinear_periodic_y(grid: ti.template(), x_um, y_um, dx_um):
    """Bilinear value of a scalar grid ``[ny, nx]`` at (x_um, y_um); periodic in y, clamped in x."""
    i0, i1, j0, j1, t_x, t_y = periodic_y_stencil(x_um, y_um, dx_um, grid.shape[1], grid.shape[0])
    bottom = (1.0 - t_x) * grid[j0, i0] + t_x * grid[j0, i1]
    top = (1.0 - t_x) * grid[j1, i0] + t_x * grid[j1, i1]
    return (1.0 - t_y) * bottom + t_y * top


@ti.func
def bilinear_periodic_y_batch(grid: ti.template(), b, x_um, y_um, dx_um):
    """Bilinear value of slice ``b`` of a batched scalar grid ``[B, ny, nx]`` at (x_um, y_um)."""
    i0, i1, j0, j1, t_x, t_y = periodic_y_stencil(x_um, y_um, dx_um, grid.shape[2], grid.shape[1])
    bottom = (1.0 - t_x) * grid[b, j0, i0] + t_x * grid[b, j0, i1]
    top = (1.0 - t_x) * grid[b, j1, i0] + t_x * grid[b, j1, i1]
    return (1.0 - t_y) * bottom + t_y * top


@ti.func
def bilinear_periodic_y_vec2(grid: ti.template(), x_um, y_um, dx_um):
    """Bilinear 2-vector of a two-component grid ``[ny, nx, 2]`` (e.g. the flow u_x, u_y)."""
    i0, i1, j0, j1, t_x, t_y = periodic_y_stencil(x_um, y_um, dx_um, grid.shape[1], grid.shape[0])
    w00 = (1.0 - t_x) * (1.0 - t_y)
    w10 = t_x * (1.0 - t_y)
    w01 = (1.0 - t_x) * t_y
    w11 = t_x * t_y
    first = (w00 * grid[j0, i0, 0] + w10 * grid[j0, i1, 0]
             + w01 * grid[j1, i0, 0] + w11 * grid[j1, i1, 0])
    second = (w00 * grid[j0, i0, 1] + w10 * grid[j0, i1, 1]
              + w01 * grid[j1, i0, 1] + w11 * grid[j1, i1, 1])
    return ti.Vector([first, second])


@ti.func
def bilinear_periodic_y_vec2_batch(grid: ti.template(), b, x_um, y_um, dx_um):
    """Bilinear 2-vector of slice ``b`` of a batched two-component grid ``[B, ny, nx, 2]``."""
    i0, i1, j0, j1, t_x, t_y = periodic_y_stencil(x_um, y_um, dx_um, grid.shape[2], grid.shape[1])
    w00 = (1.0 - t_x) * (1.0 - t_y)
    w10 = t_x * (1.0 - t_y)
    w01 = (1.0 - t_x) * t_y
    w11 = t_x * t_y
    first = (w00 * grid[b, j0, i0, 0] + w10 * grid[b, j0, i1, 0]
             + w01 * grid[b, j1, i0, 0] + w11 * grid[b, j1, i1, 0])
    second = (w00 * grid[b, j0, i0, 1] + w10 * grid[b, j0, i1, 1]
              + w01 * grid[b, j1, i0, 1] + w11 * grid[b, j1, i1, 1])
    return ti.Vector([first, second])


# ----------------------------------------------------------------------------------------------
# Thin kernel
# ----------------------------------------------------------------------------------------------


@ti.kernel
def sample_bilinear_periodic_y(
    grid: ti.types.ndarray(ndim=2),
    x_um: ti.types.ndarray(ndim=1),
    y_um: ti.types.ndarray(ndim=1),
    dx_um: ti.f32,
    out: ti.types.ndarray(ndim=1),
):
    """Sample the scalar grid ``[ny, nx]`` at the points ``(x_um[p], y_um[p])`` into ``out[p]``."""
    for p in x_um:
        out[p] = bilinear_periodic_y(grid, x_um[p], y_um[p], dx_um)


# ----------------------------------------------------------------------------------------------
# NumPy twin
# ----------------------------------------------------------------------------------------------


def bilinear_periodic_y_numpy(
    grid: np.ndarray, x_um: np.ndarray | float, y_um: np.ndarray | float, dx_um: float
) -> np.ndarray:
    """Vectorised NumPy twin of :func:`bilinear_periodic_y` (and the vec2 variant).

    Args:
        grid: ``[ny, nx]`` or ``[ny, nx, C]`` cell-centred values, row 0 at the bottom.
        x_um: x positions in µm (any shape; clamped to the outermost cell centres).
        y_um: y positions in µm (same shape as ``x_um`` or broadcastable; wrapped into [0, H)).
        dx_um: cell size in µm.

    Returns:
        Values of shape ``broadcast(x_um, y_um).shape`` (plus ``(C,)`` for a component grid),
        computed in float64.
    """
    values = np.asarray(grid, dtype=np.float64)
    if values.ndim not in (2, 3):
        raise ValueError(f"grid must be [ny, nx] or [ny, nx, C], got shape {values.shape}")
    ny, nx = values.shape[:2]
    if nx < 2 or ny < 1:
        raise ValueError(
            f"grid needs nx >= 2 and ny >= 1 for bilinear sampling, got {values.shape}"
        )
    if dx_um <= 0:
        raise ValueError(f"dx_um must be positive, got {dx_um}")
    x, y = np.broadcast_arrays(np.asarray(x_um, dtype=np.float64),
                               np.asarray(y_um, dtype=np.float64))
    s_x = np.clip(x / dx_um - 0.5, 0.0, nx - 1.0)
    i0 = np.minimum(np.floor(s_x).astype(np.int64), nx - 2)
    t_x = s_x - i0
    height_um = ny * dx_um
    y_wrapped = y - height_um * np.floor(y / height_um)
    s_y = y_wrapped / dx_um - 0.5
    j_floor = np.floor(s_y)
    t_y = s_y - j_floor
    j0 = np.mod(j_floor.astype(np.int64), ny)
    j1 = np.mod(j0 + 1, ny)
    if values.ndim == 3:
        t_x = t_x[..., None]
        t_y = t_y[..., None]
    bottom = (1.0 - t_x) * values[j0, i0] + t_x * values[j0, i0 + 1]
    top = (1.0 - t_x) * values[j1, i0] + t_x * values[j1, i0 + 1]
    return (1.0 - t_y) * bottom + t_y * top
