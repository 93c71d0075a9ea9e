"""Measurements of a geometry: fluid fraction, vessel widths and the vessels crossing a line."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from taichi_capillary.geometry.value import Geometry, GeometryError, as_fluid


def fluid_fraction(mask: np.ndarray | Geometry) -> float:
    """Fraction of cells that are fluid."""
    return float(as_fluid(mask).mean())


_NEIGHBOUR_OFFSETS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))
_SKELETON_SLOPE = 0.7
"""A cell is off the skeleton if a neighbour's wall distance exceeds its own by this times their
spacing. The exact medial-axis test uses 1 (the neighbour's inscribed disc contains this one);
the distance to wall-cell centres along a rasterised oblique wall rises by less than one per
step, and 0.7 still rejects those wall-side cells while keeping every centreline cell."""


def _skeleton_widths_px(fluid: np.ndarray) -> np.ndarray:
    """Local lumen width (cells) on the medial skeleton of ``fluid``; ``inf`` elsewhere.

    ``d`` is the Euclidean distance from a fluid cell centre to the nearest wall cell centre
    (x walled beyond the edges; the caller tiles in y). A skeleton cell is the centre of a
    maximal inscribed disc: no neighbour q has ``d(q) >= d(p) + slope * |q - p|``. Across a
    vessel ``d`` is a tent whose apex (the centreline) lies within half a cell of the skeleton
    cell; the apex height is ``d + |d(+) - d(-)| / 2`` along the crossing axis (capped at half a
    cell), and the wall surface lies half a cell nearer than the wall centres, so the width is
    ``2 * apex - 1`` cells (exact for straight lattice-aligned vessels of either parity).
    """
    d = ndimage.distance_transform_edt(np.pad(fluid, ((0, 0), (1, 1))))[:, 1:-1]
    skeleton = fluid.copy()
    for dj, di in _NEIGHBOUR_OFFSETS:
        neighbour = np.roll(d, (-dj, -di), axis=(0, 1))
        skeleton &= neighbour < d + _SKELETON_SLOPE * np.hypot(dj, di)
    shift = np.zeros_like(d)
    for axis in (0, 1):
        step = 0.5 * np.abs(np.roll(d, -1, axis=axis) - np.roll(d, 1, axis=axis))
        shift = np.maximum(shift, step)
    return np.where(skeleton, 2 * (d + np.minimum(shift, 0.5)) - 1, np.inf)


def vessel_width_percentiles(geometry: Geometry,
                             q: tuple[float, ...] = (5, 50, 95)) -> np.ndarray:
    """Percentiles ``q`` of the vessel width in µm, sampled on the medial ridge (skeleton).

    The mask is tiled three times in y and the middle copy is sampled, so vessels crossing the
    periodic seam are measured whole. Junctions inflate the largest values.
    """
    fluid = as_fluid(geometry)
    tiled = np.concatenate([fluid, fluid, fluid], axis=0)
    widths = _skeleton_widths_px(tiled)[fluid.shape[0]:2 * fluid.shape[0]]
    samples = widths[np.isfinite(widths)]
    if samples.size == 0:
        raise GeometryError(f"geometry {geometry.name!r} has no fluid to measure widths on")
    return np.percentile(samples, q) * geometry.dx_um


def fluid_runs(row: np.ndarray) -> list[tuple[int, int]]:
    """Column ranges [(i_start, i_end)) of the fluid runs (non-zero cells) of one mask row."""
    padded = np.concatenate([[0], (np.asarray(row) != 0).astype(np.int8), [0]])
    edges = np.diff(padded)
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


def vessel_runs(geometry: Geometry, y_um: float) -> list[tuple[float, float]]:
    """The fluid runs (x_left_um, x_right_um) on the row of cells that contains height ``y_um``.

    ``y_um`` is taken modulo the domain height (periodic in y).
    """
    j = int(geometry.grid.cell_of_um(0.0, y_um)[1])
    return [(start * geometry.dx_um, end * geometry.dx_um)
            for start, end in fluid_runs(as_fluid(geometry)[j])]


def vessels_crossing(geometry: Geometry, y_um: float) -> int:
    """Number of vessels (separate fluid runs) crossing the horizontal line at ``y_um``."""
    return len(vessel_runs(geometry, y_um))
