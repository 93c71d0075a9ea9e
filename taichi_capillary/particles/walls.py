"""Walls from a fluid mask: signed distance, smoothed normal, and the grid lookups the kernels use.

The signed distance ``d`` (µm) is positive in the fluid and measured to the wall *surface*, which
lies half a pixel outside the centres of the boundary fluid cells:
``d = (EDT(fluid) - 1/2) dx`` in the fluid and ``-(EDT(wall) - 1/2) dx`` in the wall, where EDT is
the Euclidean distance transform. The mask is wrap-padded in y (periodic seam) and padded with
wall in x (the domain edges are walls). The normal is the normalised gradient of a Gaussian-smoothed
copy of ``d`` (smoothing of 1-1.5 px cuts the staircase error of the raw gradient several-fold).

Grids are cell-centred ``[j, i]`` like ``taichi_capillary.sampling``: periodic in y, and either
clamped in x (walled domains) or periodic in x (the open box). ``grid_stencil`` reproduces the
stencil of ``sampling.periodic_y_stencil`` for the clamped case (tested against its NumPy twin).

The kernels read one packed grid ``[ny, nx, 4]`` = (signed distance µm, flow u_x, flow u_y, 0), so
one stencil serves the wall test and the flow, and a separate ``[ny, nx, 2]`` normal grid that is
only touched near walls; the interpolated normal is rescaled to unit length
(``sample_normal_numpy`` is its NumPy twin).
"""


import numpy as np
import taichi as ti
from scipy import ndimage

FAR_FROM_WALL_UM = 1.0e6
"""Signed distance used where there are no walls (open box)."""

NORMAL_MIN_LENGTH_SQ = 1.0e-12
"""An interpolated normal shorter than sqrt of this stays as it is (zero where the grid's
normals vanish, e.g. the open box); longer ones are rescaled to unit length."""


def signed_distance_um(mask: np.ndarray, dx_um: float, pad_px: int = 64) -> np.ndarray:
    """Signed distance to the wall surface, float64 ``[ny, nx]`` in µm (positive in the fluid).

    Args:
        mask: ``[j, i]`` fluid mask (nonzero = fluid), periodic in y.
        dx_um: pixel size in µm.
        pad_px: rows wrapped onto each end in y before the distance transform (>= the largest
            distance that matters).
    """
    fluid = np.asarray(mask) != 0
    if fluid.ndim != 2:
        raise ValueError(f"mask must be 2-D [j, i], got shape {fluid.shape}")
    if not fluid.any():
        raise ValueError("the mask has no fluid cells; particles need somewhere to be")
    pad = int(min(pad_px, fluid.shape[0]))
    padded = np.pad(fluid, ((pad, pad), (0, 0)), mode="wrap")
    padded = np.pad(padded, ((0, 0), (1, 1)), mode="constant", constant_values=False)
    inside = ndimage.distance_transform_edt(padded)
    outside = ndimage.distance_transform_edt(~padded)
    sdf = np.where(padded, inside - 0.5, -(outside - 0.5)) * dx_um
    return sdf[pad:pad + fluid.shape[0], 1:-1]


def wall_normal(sdf_um: np.ndarray, dx_um: float, smoothing_px: float = 1.0) -> np.ndarray:
    """Unit normal ``[ny, nx, 2]`` (x, y components) pointing into the fluid.

    The gradient of the Gaussian-smoothed signed distance (periodic in y, edge-extended in x),
    normalised; where the gradient vanishes the normal is zero.
    """
    sdf = np.asarray(sdf_um, dtype=np.float64)
    pad = 8 + int(4 * smoothing_px)
    padded = np.pad(sdf, ((pad, pad), (0, 0)), mode="wrap")
    padded = np.pad(padded, ((0, 0), (pad, pad)), mode="edge")
    if smoothing_px > 0:
        padded = ndimage.gaussian_filter(padded, smoothing_px, mode="nearest")
    grad_y, grad_x = np.gradient(padded, dx_um)
    grad = np.stack([grad_x, grad_y], axis=-1)[pad:-pad, pad:-pad]
    norm = np.linalg.norm(grad, axis=-1, keepdims=True)
    return np.where(norm > 1e-12, grad / np.maximum(norm, 1e-12), 0.0)


def packed_grids(
    sdf_um: np.ndarray | None, flow_velocity: np.ndarray | None, shape: tuple[int, int],
) -> np.ndarray:
    """The packed float32 grid ``[ny, nx, 4]`` = (signed distance, u_x, u_y, 0).

    ``sdf_um`` None means no walls (a large positive distance everywhere); ``flow_velocity``
    ``[ny, nx, 2]`` None means no flow.
    """
    ny, nx = shape
    grid = np.zeros((ny, nx, 4), dtype=np.float32)
    grid[..., 0] = FAR_FROM_WALL_UM if sdf_um is None else sdf_um
    if flow_velocity is not None:
        velocity = np.asarray(flow_velocity)
        if velocity.shape != (ny, nx, 2):
            raise ValueError(f"flow velocity must be [ny, nx, 2] = {(ny, nx, 2)}, "
                             f"got {velocity.shape}")
        grid[..., 1:3] = velocity
    return grid


# ----------------------------------------------------------------------------------------------
# Lookups (@ti.func) and their NumPy twins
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
    Positions must be wrapped (y in [0, H), and x in [0, W) when periodic); the stencil is
    that of ``taichi_capillary.sampling`` for wrapped positions.
    """
    i0, i1, t_x = _axis_stencil(x_um, inv_dx, nx, periodic_x)
    j0, j1, t_y = _axis_stencil(y_um, inv_dx, ny, 1)
    return i0, i1, j0, j1, t_x, t_y


@ti.func
def unit_normal(nx, ny):
    """(nx, ny) rescaled to unit length; unchanged when shorter than the threshold
    ``NORMAL_MIN_LENGTH_SQ`` (no direction to keep)."""
    length_sq = nx * nx + ny * ny
    scale = 1.0
    if length_sq > NORMAL_MIN_LENGTH_SQ:
        scale = 1.0 / ti.sqrt(length_sq)
    return nx * scale, ny * scale


@ti.func
def sample_wall_and_flow_within(grid: ti.template(), normal: ti.template(), x_um, y_um, inv_dx,
                                periodic_x, reach):
    """Signed distance, wall normal and flow at (x_um, y_um) from one stencil:
    ``(d, n_x, n_y, u_x, u_y)``. Both grids must have the same ``[ny, nx]``.

    The normal is read only where d < ``reach`` and is (0, 0) elsewhere: the kernels need it
    only for the wall force (d < radius) and the push-back (d < a fraction of the radius),
    and most particles are farther from a wall. The interpolated normal is renormalised to
    unit length: between grid normals of different directions (concave corners, the apex of
    a bifurcation) bilinear interpolation shortens it, which would weaken the wall force and
    the push-back there."""
    i0, i1, j0, j1, t_x, t_y = grid_stencil(x_um, y_um, inv_dx, grid.shape[1], grid.shape[0],
                                            periodic_x)
    w00 = (1.0 - t_x) * (1.0 - t_y)
    w10 = t_x * (1.0 - t_y)
    w01 = (1.0 - t_x) * t_y
    w11 = t_x * t_y
    d = (w00 * grid[j0, i0, 0] + w10 * grid[j0, i1, 0]
         + w01 * grid[j1, i0, 0] + w11 * grid[j1, i1, 0])
    ux = (w00 * grid[j0, i0, 1] + w10 * grid[j0, i1, 1]
          + w01 * grid[j1, i0, 1] + w11 * grid[j1, i1, 1])
    uy = (w00 * grid[j0, i0, 2] + w10 * grid[j0, i1, 2]
          + w01 * grid[j1, i0, 2] + w11 * grid[j1, i1, 2])
    nx = 0.0
    ny = 0.0
    if d < reach:
        nx = (w00 * normal[j0, i0, 0] + w10 * normal[j0, i1, 0]
              + w01 * normal[j1, i0, 0] + w11 * normal[j1, i1, 0])
        ny = (w00 * normal[j0, i0, 1] + w10 * normal[j0, i1, 1]
              + w01 * normal[j1, i0, 1] + w11 * normal[j1, i1, 1])
        nx, ny = unit_normal(nx, ny)
    return d, nx, ny, ux, uy


@ti.func
def sample_packed(grid: ti.template(), x_um, y_um, inv_dx, periodic_x):
    """(signed distance, u_x, u_y) bilinearly interpolated from the packed grid ``[ny, nx, 4]``."""
    i0, i1, j0, j1, t_x, t_y = grid_stencil(x_um, y_um, inv_dx, grid.shape[1], grid.shape[0],
                                            periodic_x)
    w00 = (1.0 - t_x) * (1.0 - t_y)
    w10 = t_x * (1.0 - t_y)
    w01 = (1.0 - t_x) * t_y
    w11 = t_x * t_y
    d = (w00 * grid[j0, i0, 0] + w10 * grid[j0, i1, 0]
         + w01 * grid[j1, i0, 0] + w11 * grid[j1, i1, 0])
    ux = (w00 * grid[j0, i0, 1] + w10 * grid[j0, i1, 1]
          + w01 * grid[j1, i0, 1] + w11 * grid[j1, i1, 1])
    uy = (w00 * grid[j0, i0, 2] + w10 * grid[j0, i1, 2]
          + w01 * grid[j1, i0, 2] + w11 * grid[j1, i1, 2])
    return d, ux, uy


@ti.func
def sample_scalar(grid: ti.template(), x_um, y_um, inv_dx, periodic_x):
    """A scalar grid ``[ny, nx]`` (the chemical field) interpolated at (x_um, y_um)."""
    i0, i1, j0, j1, t_x, t_y = grid_stencil(x_um, y_um, inv_dx, grid.shape[1], grid.shape[0],
                                            periodic_x)
    bottom = (1.0 - t_x) * grid[j0, i0] + t_x * grid[j0, i1]
    top = (1.0 - t_x) * grid[j1, i0] + t_x * grid[j1, i1]
    return (1.0 - t_y) * bottom + t_y * top


def sample_grid_numpy(grid: np.ndarray, x_um, y_um, dx_um: float, periodic_x: bool):
    """NumPy twin of the lookups: ``grid`` ``[ny, nx]`` or ``[ny, nx, C]``, float64 result."""
    values = np.asarray(grid, dtype=np.float64)
    ny, nx = values.shape[:2]
    x, y = np.broadcast_arrays(np.asarray(x_um, np.float64), np.asarray(y_um, np.float64))
    height = ny * dx_um
    y = y - height * np.floor(y / height)
    s_y = y / dx_um - 0.5
    j_floor = np.floor(s_y)
    t_y = s_y - j_floor
    j0 = np.mod(j_floor.astype(np.int64), ny)
    j1 = np.mod(j0 + 1, ny)
    if periodic_x:
        width = nx * dx_um
        x = x - width * np.floor(x / width)
        s_x = x / dx_um - 0.5
        i_floor = np.floor(s_x)
        t_x = s_x - i_floor
        i0 = np.mod(i_floor.astype(np.int64), nx)
        i1 = np.mod(i0 + 1, nx)
    else:
        s_x = np.clip(x / dx_um - 0.5, 0.0, nx - 1.0)
        i0 = np.minimum(np.floor(s_x).astype(np.int64), max(nx - 2, 0))
        i1 = np.minimum(i0 + 1, nx - 1)
        t_x = s_x - i0
    if values.ndim == 3:
        t_x, t_y = t_x[..., None], t_y[..., None]
    bottom = (1.0 - t_x) * values[j0, i0] + t_x * values[j0, i1]
    top = (1.0 - t_x) * values[j1, i0] + t_x * values[j1, i1]
    return (1.0 - t_y) * bottom + t_y * top


def sample_normal_numpy(normal: np.ndarray, x_um, y_um, dx_um: float, periodic_x: bool):
    """NumPy twin of the kernels' normal lookup: the normal grid ``[ny, nx, 2]`` interpolated
    bilinearly at (x_um, y_um), then rescaled to unit length (see :func:`unit_normal`)."""
    sampled = sample_grid_numpy(normal, x_um, y_um, dx_um, periodic_x)
    length_sq = (sampled ** 2).sum(-1, keepdims=True)
    long_enough = length_sq > NORMAL_MIN_LENGTH_SQ
    return np.where(long_enough, sampled / np.sqrt(np.where(long_enough, length_sq, 1.0)),
                    sampled)
