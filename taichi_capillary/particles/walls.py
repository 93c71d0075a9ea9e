"""Walls from a fluid mask: signed distance, smoothed normal, and the grid lookups the kernels use.

The signed distance ``d`` (µm) is positive in the fluid and measured to the wall *surface*, which
lies half a pixel outside the centres of the boundary fluid cells:
``d = (EDT(fluid) - 1/2) dx`` in the fluid and ``-(EDT(wall) - 1/2) dx`` in the wall, where EDT is
the Euclidean distance transform. The mask is wrap-padded in y (periodic seam) and padded with
wall in x (the domain edges are walls). The normal is the normalised gradient of a Gaussian-smoothed
copy of ``d`` (smoothing of 1-1.5 px cuts the staircase error of the raw gradient several-fold).

Grids are cell-centred ``[j, i]`` and sampled by the project's one sampler,
``taichi_capillary.sampling`` (its ``grid_stencil`` and its NumPy twin
``bilinear_periodic_y_numpy``, here also as ``sample_grid_numpy``): periodic in y, and either
clamped in x (walled domains) or periodic in x (the open box).

The kernels read one packed grid ``[ny, nx, 4]`` = (signed distance µm, flow u_x, flow u_y, 0), so
one stencil serves the wall test and the flow, and a separate ``[ny, nx, 2]`` normal grid that is
only touched near walls; the interpolated normal is rescaled to unit length
(``sample_normal_numpy`` is its NumPy twin).
"""


import numpy as np
import taichi as ti
from scipy import ndimage

from taichi_capillary.sampling import (
    bilinear_periodic_y_numpy,
    bilinear_weights,
    grid_stencil,
    weighted_component,
)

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
    w00, w10, w01, w11 = bilinear_weights(t_x, t_y)
    d = weighted_component(grid, j0, j1, i0, i1, 0, w00, w10, w01, w11)
    ux = weighted_component(grid, j0, j1, i0, i1, 1, w00, w10, w01, w11)
    uy = weighted_component(grid, j0, j1, i0, i1, 2, w00, w10, w01, w11)
    nx = 0.0
    ny = 0.0
    if d < reach:
        nx = weighted_component(normal, j0, j1, i0, i1, 0, w00, w10, w01, w11)
        ny = weighted_component(normal, j0, j1, i0, i1, 1, w00, w10, w01, w11)
        nx, ny = unit_normal(nx, ny)
    return d, nx, ny, ux, uy


@ti.func
def sample_packed(grid: ti.template(), x_um, y_um, inv_dx, periodic_x):
    """(signed distance, u_x, u_y) bilinearly interpolated from the packed grid ``[ny, nx, 4]``."""
    i0, i1, j0, j1, t_x, t_y = grid_stencil(x_um, y_um, inv_dx, grid.shape[1], grid.shape[0],
                                            periodic_x)
    w00, w10, w01, w11 = bilinear_weights(t_x, t_y)
    d = weighted_component(grid, j0, j1, i0, i1, 0, w00, w10, w01, w11)
    ux = weighted_component(grid, j0, j1, i0, i1, 1, w00, w10, w01, w11)
    uy = weighted_component(grid, j0, j1, i0, i1, 2, w00, w10, w01, w11)
    return d, ux, uy


@ti.func
def sample_scalar(grid: ti.template(), x_um, y_um, inv_dx, periodic_x):
    """A scalar grid ``[ny, nx]`` (the chemical field) interpolated at (x_um, y_um)."""
    i0, i1, j0, j1, t_x, t_y = grid_stencil(x_um, y_um, inv_dx, grid.shape[1], grid.shape[0],
                                            periodic_x)
    bottom = (1.0 - t_x) * grid[j0, i0] + t_x * grid[j0, i1]
    top = (1.0 - t_x) * grid[j1, i0] + t_x * grid[j1, i1]
    return (1.0 - t_y) * bottom + t_y * top


sample_grid_numpy = bilinear_periodic_y_numpy
"""The lookups' NumPy twin: ``sample_grid_numpy(grid, x_um, y_um, dx_um, periodic_x)`` is the
shared ``sampling.bilinear_periodic_y_numpy`` (float64 result)."""


def sample_normal_numpy(normal: np.ndarray, x_um, y_um, dx_um: float, periodic_x: bool):
    """NumPy twin of the kernels' normal lookup: the normal grid ``[ny, nx, 2]`` interpolated
    bilinearly at (x_um, y_um), then rescaled to unit length (see :func:`unit_normal`)."""
    sampled = sample_grid_numpy(normal, x_um, y_um, dx_um, periodic_x)
    length_sq = (sampled ** 2).sum(-1, keepdims=True)
    long_enough = length_sq > NORMAL_MIN_LENGTH_SQ
    return np.where(long_enough, sampled / np.sqrt(np.where(long_enough, length_sq, 1.0)),
                    sampled)
