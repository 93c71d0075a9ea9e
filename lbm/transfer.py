"""Carry a lattice state over to a changed mask: populations, densities, fluid regions.

``transfer_populations`` maps the shifted populations of a state on ``old_mask`` to
``new_mask``:

- cells fluid in both keep their populations;
- cells that became solid are dropped (their populations are gone; the fluid cells next to them
  now bounce back on the new wall from the next step on, as the pull table says);
- cells that became fluid get the rest equilibrium f_q - w_q = w_q drho, with drho the mean of
  their old fluid neighbours (``neighbour_mean_density``; 0 if none);
- finally, in every connected fluid region of the new mask (``periodic_components``:
  8-connected, periodic in y, as the D2Q9 links connect cells) a uniform density shift w_q eps
  is added so that the region holds the mass of a solve from rest (sum of drho = 0).

The last point is what makes a warm and a cold solve tend to the same steady state: the total
mass of a connected region is the only quantity a step conserves, and the steady state of a
region depends on it (a uniform density offset eps changes u by a relative eps). Without it the
warm answer would differ from the cold one by the mass the removed cells carried.

The warm re-solves (``lbm.resolve``) and the Darcy pressure start (``lbm.pressure_start``) both
start from here. Knows masks and arrays only.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from lbm.lattice import WEIGHTS

__all__ = ["neighbour_mean_density", "periodic_components", "transfer_populations"]


def periodic_components(mask: np.ndarray, connectivity: int = 8) -> tuple[np.ndarray, int]:
    """Label the connected fluid regions of ``mask`` [ny, nx], periodic in y (not in x).

    ``connectivity`` 8 (the D2Q9 links, default) or 4 (faces only, as a five-point stencil).

    Returns:
        (labels int64 [ny, nx] with 0 in walls and 1..count in fluid, count).
    """
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity!r}")
    fluid = np.asarray(mask) != 0
    structure = ndimage.generate_binary_structure(2, 2 if connectivity == 8 else 1)
    labels, count = ndimage.label(fluid, structure=structure)
    if count == 0 or fluid.shape[0] < 2:
        return labels.astype(np.int64), int(count)
    parent = np.arange(count + 1)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    top, bottom = labels[-1], labels[0]
    nx = fluid.shape[1]
    # top row cell i touches bottom row cells i - 1, i, i + 1 (8) or i only (4)
    for shift in (-1, 0, 1) if connectivity == 8 else (0,):
        lo, hi = max(0, -shift), min(nx, nx - shift)
        a = top[lo:hi]
        b = bottom[lo + shift:hi + shift]
        both = (a > 0) & (b > 0)
        for x, y in set(zip(a[both].tolist(), b[both].tolist(), strict=True)):
            root_x, root_y = find(x), find(y)
            if root_x != root_y:
                parent[max(root_x, root_y)] = min(root_x, root_y)
    roots = np.array([find(a) for a in range(count + 1)])
    unique, compact = np.unique(roots[1:], return_inverse=True)
    relabel = np.concatenate([[0], compact + 1])
    return relabel[labels].astype(np.int64), int(unique.size)


def neighbour_mean_density(delta_rho: np.ndarray, old_fluid: np.ndarray) -> np.ndarray:
    """Mean of ``delta_rho`` [ny, nx] over the old-fluid 8-neighbours of each cell (0 where
    none): neighbours periodic in y, none across the x edges, as the D2Q9 links connect
    cells. The start density of a cell that ``transfer_populations`` turns fluid."""
    total = np.zeros_like(delta_rho)
    count = np.zeros_like(delta_rho)
    weight = old_fluid.astype(np.float64)
    values = delta_rho * weight
    nx = delta_rho.shape[1]
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            if dj == 0 and di == 0:
                continue
            rolled_values = np.roll(values, dj, axis=0)
            rolled_weight = np.roll(weight, dj, axis=0)
            shifted_values = np.zeros_like(values)
            shifted_weight = np.zeros_like(weight)
            # neighbour at column i - di, with no wrap in x
            if di >= 0:
                shifted_values[:, di:] = rolled_values[:, :nx - di]
                shifted_weight[:, di:] = rolled_weight[:, :nx - di]
            else:
                shifted_values[:, :di] = rolled_values[:, -di:]
                shifted_weight[:, :di] = rolled_weight[:, -di:]
            total += shifted_values
            count += shifted_weight
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(count > 0, total / count, 0.0)


def transfer_populations(populations: np.ndarray, old_mask: np.ndarray,
                         new_mask: np.ndarray) -> np.ndarray:
    """Shifted populations [9, ny, nx] for ``new_mask`` from a state on ``old_mask``.

    See the module docstring for how removed, added and kept cells are treated; every connected
    fluid region of ``new_mask`` ends with the mass of a solve from rest.

    Raises:
        ValueError: on shape mismatches.
    """
    populations = np.asarray(populations, dtype=np.float64)
    old_fluid = np.asarray(old_mask) != 0
    new_fluid = np.asarray(new_mask) != 0
    if old_fluid.shape != new_fluid.shape or populations.shape != (9, *old_fluid.shape):
        raise ValueError(
            f"populations {populations.shape}, old mask {old_fluid.shape} and new mask "
            f"{new_fluid.shape} must be [9, ny, nx], [ny, nx], [ny, nx] of one grid"
        )
    out = np.where((old_fluid & new_fluid)[None], populations, 0.0)
    added = new_fluid & ~old_fluid
    if added.any():
        delta_rho = np.where(old_fluid, populations.sum(axis=0), 0.0)
        start = neighbour_mean_density(delta_rho, old_fluid)
        out += np.where(added[None], WEIGHTS[:, None, None] * start[None], 0.0)
    labels, count = periodic_components(new_fluid)
    if count:
        mass = np.bincount(labels.ravel(), weights=out.sum(axis=0).ravel(), minlength=count + 1)
        cells = np.bincount(labels.ravel(), minlength=count + 1)
        shift = np.zeros(count + 1)
        shift[1:] = -mass[1:] / cells[1:]
        out += WEIGHTS[:, None, None] * np.where(new_fluid, shift[labels], 0.0)[None]
    return out
