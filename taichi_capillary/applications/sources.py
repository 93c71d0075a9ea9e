"""Chemical sources for multi-source tasks (docs/model.md#applications).

Sources are points ``(x_um, y_um)`` in the simulation frame (x across the bed, y along the periodic
direction, origin at the bottom-left corner). ``vessel_centre_sources`` finds them from the
geometry: one source at the centre of each vessel cross-section (each fluid run) on the row of
cells that contains a given height. ``nearest_source_distance_um`` measures robot-source
distances to the nearest source that is still switched on (unblocking switches cleared ones off).
"""

from __future__ import annotations

import numpy as np

from taichi_capillary.deployment import metrics
from taichi_capillary.geometry import Geometry, GeometryError, vessel_runs

Source = tuple[float, float]
"""A chemical source position ``(x_um, y_um)``."""


def vessel_centre_sources(geometry: Geometry, y_um: float,
                          min_width_um: float = 0.0) -> tuple[Source, ...]:
    """One source at the middle of every vessel cross-section at height ``y_um``.

    The cross-sections are the fluid runs of ``taichi_capillary.geometry.vessel_runs`` on the row of
    cells containing ``y_um`` (taken modulo the domain height); each source sits at the run's
    midpoint ``(x_left + x_right) / 2`` and at the centre of that row of cells, ordered left to
    right. Runs narrower than ``min_width_um`` are skipped.

    Raises:
        GeometryError: if no run at least ``min_width_um`` wide crosses that row.
    """
    if min_width_um < 0:
        raise ValueError(f"min_width_um must be >= 0, got {min_width_um}")
    row = int((y_um % geometry.height_um) // geometry.dx_um) % geometry.ny
    y_centre_um = (row + 0.5) * geometry.dx_um
    runs = [(x0, x1) for x0, x1 in vessel_runs(geometry, y_um) if x1 - x0 >= min_width_um]
    if not runs:
        raise GeometryError(
            f"no vessel at least {min_width_um} um wide crosses y = {y_um} um "
            f"(row {row} of {geometry.ny}); pick another height or give the sources by hand")
    return tuple((0.5 * (x0 + x1), y_centre_um) for x0, x1 in runs)


def nearest_source_distance_um(positions_um: np.ndarray, sources_um: np.ndarray,
                               height_um: float,
                               active: np.ndarray | None = None) -> np.ndarray:
    """Euclidean distance from each position to the nearest ACTIVE source (minimum image in y).

    Args:
        positions_um: [..., 2] points (x, y) in µm.
        sources_um: [K, 2] source positions in µm.
        height_um: the y period of the domain.
        active: [K] flags; None: every source is active. Switched-off sources are ignored.

    Returns:
        float64 [...]: the distances; ``inf`` where no source is active.
    """
    points = np.asarray(positions_um, dtype=np.float64)
    sources = np.asarray(sources_um, dtype=np.float64).reshape(-1, 2)
    flags = (np.ones(len(sources), dtype=bool) if active is None
             else np.asarray(active, dtype=bool))
    if flags.shape != (len(sources),):
        raise ValueError(f"active needs {len(sources)} flags (one per source), got shape "
                         f"{flags.shape}")
    if points.shape[-1:] != (2,):
        raise ValueError(f"positions_um must be [..., 2] (x, y), got shape {points.shape}")
    if not flags.any():
        return np.full(points.shape[:-1], np.inf)
    return metrics.nearest_source_distance_um(points, sources[flags], height_um)
