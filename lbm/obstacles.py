"""Solid discs rasterised onto a mask (robots, blockages), periodic in y, walls outside x.

Rule: a disc of radius r centred at (x, y) (lattice units, origin at the bottom-left corner of
cell (0, 0), so cell (i, j) has its centre at (i + 1/2, j + 1/2)) turns solid every cell whose
centre lies at distance <= r from (x, y), measured with the minimum image in y, and always the
cell that contains (x, y) (so a disc smaller than a cell still blocks one cell). Cells outside
the x range are ignored; discs are never wrapped in x.
"""

from __future__ import annotations

import numpy as np


def solid_discs(shape: tuple[int, int], centres_lu: np.ndarray,
                radii_lu: np.ndarray | float) -> np.ndarray:
    """bool [ny, nx]: True on the cells covered by the discs (see the module rule).

    Args:
        shape: (ny, nx) of the grid.
        centres_lu: [n, 2] disc centres (x, y) in lattice units; y is taken modulo ny.
        radii_lu: [n] radii in lattice units (or one radius for all).

    Raises:
        ValueError: on a negative or non-finite radius or centre, or mismatched lengths.
    """
    ny, nx = (int(s) for s in shape)
    centres = np.asarray(centres_lu, dtype=np.float64).reshape(-1, 2)
    radii = np.broadcast_to(np.asarray(radii_lu, dtype=np.float64), (len(centres),))
    if not (np.all(np.isfinite(centres)) and np.all(np.isfinite(radii))):
        raise ValueError("disc centres and radii must be finite numbers (lattice units)")
    if np.any(radii < 0):
        raise ValueError(f"disc radii must be >= 0, got min {radii.min()}")
    solid = np.zeros((ny, nx), dtype=bool)
    for (x, y), radius in zip(centres, radii, strict=True):
        y = y % ny
        i_lo, i_hi = max(0, int(np.floor(x - radius))), min(nx, int(np.ceil(x + radius)) + 1)
        j_lo, j_hi = int(np.floor(y - radius)), int(np.ceil(y + radius)) + 1
        rows = np.arange(j_lo, j_hi)
        columns = np.arange(i_lo, i_hi)
        if columns.size:
            dy = rows[:, None] + 0.5 - y
            dx = columns[None, :] + 0.5 - x
            inside = dx**2 + dy**2 <= radius**2
            solid[np.ix_(rows % ny, columns)] |= inside
        i, j = int(np.floor(x)), int(np.floor(y)) % ny
        if 0 <= i < nx:
            solid[j, i] = True
    return solid


def add_discs(mask: np.ndarray, centres_lu: np.ndarray,
              radii_lu: np.ndarray | float) -> np.ndarray:
    """A copy of ``mask`` [ny, nx] (nonzero = fluid) with the discs' cells made solid (uint8)."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D [ny, nx], got shape {mask.shape}")
    solid = solid_discs(mask.shape, centres_lu, radii_lu)
    return np.where(solid, 0, mask != 0).astype(np.uint8)
