"""Solid discs rasterised onto a mask (robots, blockages), periodic in y, walls outside x.

Rule: a disc of radius r centred at (x, y) (lattice units, origin at the bottom-left corner of
cell (0, 0), so cell (i, j) has its centre at (i + 1/2, j + 1/2)) turns solid every cell whose
centre lies at distance <= r from (x, y), measured with the minimum image in y, and always the
cell that contains (x, y) (so a disc smaller than a cell still blocks one cell). Cells outside
the x range are ignored; discs are never wrapped in x.

Hard discs (``hard_disc_centres``): a particle held by a soft wall contact can sit closer to
the wall than its radius, and its disc then covers the wedge of fluid between itself and the
wall. A hard disc of the same radius pressed onto the wall touches it: its centre is moved out
along the wall normal to one radius from the wall surface (the faces of the solid cells, where
half-way bounce-back puts the wall, and the x edges of the grid), keeping the radius. The disc
is then rasterised by the rule above (clipped to the fluid: walls stay walls).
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


def _nearest_wall_point(fluid: np.ndarray, x: float, y: float,
                        reach: float) -> tuple[float, float, float] | None:
    """(distance, qx, qy): the nearest point q of the wall surface to (x, y) within ``reach``
    (solid cells as unit squares, periodic in y, and the half-planes x < 0 and x > nx), with y
    unwrapped near ``y``; None when no wall lies within ``reach``."""
    ny, nx = fluid.shape
    i_lo, i_hi = max(0, int(np.floor(x - reach))), min(nx, int(np.ceil(x + reach)) + 1)
    j_lo, j_hi = int(np.floor(y - reach)), int(np.ceil(y + reach)) + 1
    rows, columns = np.arange(j_lo, j_hi), np.arange(i_lo, i_hi)
    jj, ii = np.nonzero(~fluid[np.ix_(rows % ny, columns)])
    left, bottom = columns[ii].astype(np.float64), rows[jj].astype(np.float64)
    qx = np.clip(x, left, left + 1.0)
    qy = np.clip(y, bottom, bottom + 1.0)
    qx = np.concatenate([qx, [0.0, float(nx)]])
    qy = np.concatenate([qy, [y, y]])
    distance = np.hypot(x - qx, y - qy)
    k = int(np.argmin(distance))
    if distance[k] > reach:
        return None
    return float(distance[k]), float(qx[k]), float(qy[k])


def hard_disc_centres(mask: np.ndarray, centres_lu: np.ndarray, radii_lu: np.ndarray | float,
                      iterations: int = 32) -> np.ndarray:
    """Centres [n, 2] of hard discs: each disc closer than its radius to the wall of ``mask``
    moved out along the wall normal until it touches the wall (see the module docstring).

    The wall normal at a centre is the direction from the nearest point of the wall surface.
    Where moving off one wall brings the disc closer than its radius to another (a corner, a
    vessel narrower than the disc), the move is repeated from there, at most ``iterations``
    times; a disc that fits nowhere near (a vessel narrower than its diameter) keeps the
    position of the largest wall distance found. Discs whose centre lies inside a wall cell,
    and discs clear of the walls, are left where they are. Other discs are not considered.

    Args:
        mask: [ny, nx], nonzero = fluid (the walls the particles were pressed onto).
        centres_lu: [n, 2] disc centres (x, y) in lattice units.
        radii_lu: [n] radii in lattice units (or one radius for all).
    """
    fluid = np.asarray(mask) != 0
    if fluid.ndim != 2:
        raise ValueError(f"mask must be 2-D [ny, nx], got shape {fluid.shape}")
    centres = np.array(centres_lu, dtype=np.float64).reshape(-1, 2)
    radii = np.broadcast_to(np.asarray(radii_lu, dtype=np.float64), (len(centres),))
    if not (np.all(np.isfinite(centres)) and np.all(np.isfinite(radii))):
        raise ValueError("disc centres and radii must be finite numbers (lattice units)")
    if np.any(radii < 0):
        raise ValueError(f"disc radii must be >= 0, got min {radii.min()}")
    for n, radius in enumerate(radii):
        point = centres[n].copy()
        best, best_distance = point.copy(), -1.0
        for _ in range(iterations + 1):
            nearest = _nearest_wall_point(fluid, point[0], point[1], radius)
            if nearest is None:  # clear of every wall
                best = point
                break
            distance, qx, qy = nearest
            if distance <= 0.0:  # inside a wall: no normal
                break
            if distance > best_distance:
                best, best_distance = point.copy(), distance
            if distance >= radius * (1.0 - 1e-12):
                break
            point = np.array([qx, qy]) + (point - [qx, qy]) * (radius / distance)
        centres[n] = best
    return centres
