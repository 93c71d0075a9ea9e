"""Bilinear sampling of cell-centred grids that are periodic in y (docs/model.md#units, #field,
#particles): the project's one sampler (the chemical field, the flow, the particle engine's wall
and flow lookups), one ``@ti.func`` stencil and one NumPy twin.

Convention, shared by the chemical field and the flow field:

* a grid is an array ``[j, i]`` (row ``j = 0`` at the bottom, y up), optionally with a leading batch
  axis ``[b, j, i]`` and/or a trailing component axis ``[j, i, c]``;
* the value ``grid[j, i]`` lives at the cell centre ``((i + 1/2) dx, (j + 1/2) dx)``;
* y is periodic with period ``H = ny * dx``: ``y`` is wrapped into ``[0, H)`` and row ``ny - 1``
  interpolates with row ``0`` across the seam;
* x is bounded by walls: ``x`` is clamped to the outermost cell centres, so a position left of the
  first centre gets the value of column 0 (no extrapolation); or, with ``periodic_x`` (the
  particle engine's open box), x is periodic like y.

For a wrapped position ``y_w`` the stencil is ``s_y = y_w/dx - 1/2``, ``j0 = floor(s_y) mod ny``,
``j1 = (j0 + 1) mod ny``, ``t_y = s_y - floor(s_y)``; in x ``s_x = clamp(x/dx - 1/2, 0, nx - 1)``,
``i0 = min(floor(s_x), nx - 2)``, ``i1 = i0 + 1``, ``t_x = s_x - i0``. The value is
``(1-t_x)(1-t_y) g[j0,i0] + t_x(1-t_y) g[j0,i1] + (1-t_x) t_y g[j1,i0] + t_x t_y g[j1,i1]``.
Grids need ``nx >= 2``. Periodic in x, ``i0 = floor(s_x) mod nx`` and ``i1 = (i0 + 1) mod nx``
with ``s_x = x_w/dx - 1/2`` like y.

``grid_stencil(x_um, y_um, inv_dx, nx, ny, periodic_x)`` is the one Taichi stencil (branch-free,
for positions already wrapped into the domain; the particle kernels call it directly). The
``@ti.func`` samplers below wrap y themselves and call it; they take the grid as
``ti.template()``, so a caller's kernel can pass a Taichi ndarray (a torch tensor given as
``ti.types.ndarray(dtype=ti.f32, ndim=2)``) or a field:

* ``bilinear_periodic_y(grid, x_um, y_um, dx_um)`` for ``[ny, nx]``;
* ``bilinear_periodic_y_batch(grid, b, x_um, y_um, dx_um)`` for ``[B, ny, nx]``;
* ``bilinear_periodic_y_vec2(grid, x_um, y_um, dx_um)`` for ``[ny, nx, 2]`` (returns a 2-vector);
* ``bilinear_periodic_y_vec2_batch(grid, b, x_um, y_um, dx_um)`` for ``[B, ny, nx, 2]``.

``bilinear_periodic_y_numpy(grid, x_um, y_um, dx_um, periodic_x=False)`` is the one vectorised
NumPy twin (float64); ``sample_bilinear_periodic_y`` is a thin kernel that samples a scalar grid at
many points (for Python callers and tests). The Taichi stencil multiplies by ``inv_dx`` where the
twin divides by ``dx_um``: they agree to float32 rounding.

This module deliberately has no ``from __future__ import annotations``: Taichi evaluates the
annotations (``ti.template()``, ``ti.types.ndarray``) when it compiles a function.
"""


import numpy as np
import taichi as ti

# ----------------------------------------------------------------------------------------------
# Per-point physics-free helpers (@ti.func)
# ----------------------------------------------------------------------------------------------


@ti.func
def _axis_stencil(coordinate, inv_dx, n, periodic):
    """Lower index, upper index and weight of the upper one along one axis (branch-free).

    On a periodic axis the coordinate must be wrapped into [0, n dx): then s = x/dx - 1/2 is
    >= -1/2, so floor(s) = int(s + 1) - 1, and the indices wrap by one compare each (no integer
    division). On a bounded axis the coordinate is clamped to the outer cell centres.
    """
    s = coordinate * inv_dx - 0.5
    s_clamped = ti.min(ti.max(s, 0.0), n - 1.0)
    low_periodic = ti.cast(s + 1.0, ti.i32) - 1
    low_clamped = ti.min(ti.cast(s_clamped, ti.i32), ti.max(n - 2, 0))
    is_periodic = periodic != 0
    low = ti.select(is_periodic, low_periodic, low_clamped)
    weight = ti.select(is_periodic, s, s_clamped) - low
    high = low + 1
    low = ti.select(low < 0, low + n, low)
    high = ti.select(high >= n, high - n, high)
    return low, high, weight


@ti.func
def grid_stencil(x_um, y_um, inv_dx, nx, ny, periodic_x):
    """Bilinear stencil ``(i0, i1, j0, j1, t_x, t_y)`` of a cell-centred grid at (x_um, y_um).

    y is periodic; x is clamped to the outer cell centres unless ``periodic_x`` is nonzero.
    Positions must be wrapped (y in [0, H), and x in [0, W) when periodic).
    """
    i0, i1, t_x = _axis_stencil(x_um, inv_dx, nx, periodic_x)
    j0, j1, t_y = _axis_stencil(y_um, inv_dx, ny, 1)
    return i0, i1, j0, j1, t_x, t_y


@ti.func
def bilinear_weights(t_x, t_y):
    """The four bilinear weights (w00, w10, w01, w11) of a stencil's fractions."""
    return (1.0 - t_x) * (1.0 - t_y), t_x * (1.0 - t_y), (1.0 - t_x) * t_y, t_x * t_y


@ti.func
def weighted_component(grid: ti.template(), j0, j1, i0, i1, c: ti.template(), w00, w10, w01,
                       w11):
    """Component ``c`` of a ``[ny, nx, C]`` grid combined with the bilinear weights."""
    return (w00 * grid[j0, i0, c] + w10 * grid[j0, i1, c]
            + w01 * grid[j1, i0, c] + w11 * grid[j1, i1, c])


@ti.func
def periodic_y_stencil(x_um, y_um, dx_um, nx, ny):
    """:func:`grid_stencil` (x clamped) at any y: y is wrapped into [0, H) first.

    Returns ``(i0, i1, j0, j1, t_x, t_y)`` as described in the module docstring.
    """
    height_um = ny * dx_um
    y_wrapped = y_um - height_um * ti.floor(y_um / height_um)
    return grid_stencil(x_um, y_wrapped, 1.0 / dx_um, nx, ny, 0)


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
    w00, w10, w01, w11 = bilinear_weights(t_x, t_y)
    first = weighted_component(grid, j0, j1, i0, i1, 0, w00, w10, w01, w11)
    second = weighted_component(grid, j0, j1, i0, i1, 1, w00, w10, w01, w11)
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
    grid: np.ndarray, x_um: np.ndarray | float, y_um: np.ndarray | float, dx_um: float,
    periodic_x: bool = False,
) -> np.ndarray:
    """Vectorised NumPy twin of :func:`bilinear_periodic_y`, the vec2 variant and every lookup
    built on :func:`grid_stencil` (the particle engine's).

    Args:
        grid: ``[ny, nx]`` or ``[ny, nx, C]`` cell-centred values, row 0 at the bottom.
        x_um: x positions in µm (any shape; clamped to the outermost cell centres, or wrapped
            when ``periodic_x``).
        y_um: y positions in µm (same shape as ``x_um`` or broadcastable; wrapped into [0, H)).
        dx_um: cell size in µm.
        periodic_x: x periodic with period ``nx * dx_um`` instead of clamped.

    Returns:
        Values of shape ``broadcast(x_um, y_um).shape`` (plus ``(C,)`` for a component grid),
        computed in float64.
    """
    values = np.asarray(grid, dtype=np.float64)
    if values.ndim not in (2, 3):
        raise ValueError(f"grid must be [ny, nx] or [ny, nx, C], got shape {values.shape}")
    ny, nx = values.shape[:2]
    if (nx < 2 and not periodic_x) or ny < 1:
        raise ValueError(
            f"grid needs nx >= 2 and ny >= 1 for bilinear sampling, got {values.shape}"
        )
    if dx_um <= 0:
        raise ValueError(f"dx_um must be positive, got {dx_um}")
    x, y = np.broadcast_arrays(np.asarray(x_um, dtype=np.float64),
                               np.asarray(y_um, dtype=np.float64))
    if periodic_x:
        width_um = nx * dx_um
        s_x = (x - width_um * np.floor(x / width_um)) / dx_um - 0.5
        i_floor = np.floor(s_x)
        t_x = s_x - i_floor
        i0 = np.mod(i_floor.astype(np.int64), nx)
        i1 = np.mod(i0 + 1, nx)
    else:
        s_x = np.clip(x / dx_um - 0.5, 0.0, nx - 1.0)
        i0 = np.minimum(np.floor(s_x).astype(np.int64), nx - 2)
        i1 = i0 + 1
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
    bottom = (1.0 - t_x) * values[j0, i0] + t_x * values[j0, i1]
    top = (1.0 - t_x) * values[j1, i0] + t_x * values[j1, i1]
    return (1.0 - t_y) * bottom + t_y * top
