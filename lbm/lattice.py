"""D2Q9 lattice constants, TRT relaxation rates and the sparse fluid-cell topology.

Directions (index q: velocity c_q):
0: (0, 0), 1: (+1, 0), 2: (0, +1), 3: (-1, 0), 4: (0, -1),
5: (+1, +1), 6: (-1, +1), 7: (-1, -1), 8: (+1, -1).

Weights are 4/9 (rest), 1/9 (axis) and 1/36 (diagonal); they are kept as integer numerators over
a common denominator 36 so kernels can build them exactly in either precision.

Masks are ``[j, i]`` (row j = y index), 1 = fluid. The lattice is periodic in y; outside the x
range is wall. Walls are half-way bounce-back: a population that would stream from or into a
wall cell is reflected on the link, so the wall sits on the pixel face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VELOCITY_X = (0, 1, 0, -1, 0, 1, -1, -1, 1)
"""x component of c_q."""
VELOCITY_Y = (0, 0, 1, 0, -1, 1, 1, -1, -1)
"""y component of c_q."""
OPPOSITE = (0, 3, 4, 1, 2, 7, 8, 5, 6)
"""Index of -c_q."""
WEIGHT_NUMERATOR = (16, 4, 4, 4, 4, 1, 1, 1, 1)
"""w_q * 36."""
WEIGHT_DENOMINATOR = 36
"""Common denominator of the weights."""
WEIGHTS = np.array(WEIGHT_NUMERATOR, dtype=np.float64) / WEIGHT_DENOMINATOR
"""w_q as float64."""
PAIRS = (1, 2, 5, 6)
"""One direction of each opposite pair (q, OPPOSITE[q])."""
MAGIC_LAMBDA = 3.0 / 16.0
"""TRT magic parameter that puts half-way walls exactly on the link midpoint for Poiseuille flow."""


def trt_rates(viscosity_lu: float, magic_lambda: float = MAGIC_LAMBDA) -> tuple[float, float]:
    """TRT relaxation rates (omega_plus, omega_minus) for a kinematic viscosity in lattice units.

    omega_plus = 1 / (3 nu + 1/2) sets the viscosity; omega_minus follows from
    Lambda = (1/omega_plus - 1/2)(1/omega_minus - 1/2).
    """
    if viscosity_lu <= 0:
        raise ValueError(f"viscosity_lu must be positive, got {viscosity_lu}")
    if magic_lambda <= 0:
        raise ValueError(f"magic_lambda must be positive, got {magic_lambda}")
    tau_plus = 3.0 * viscosity_lu + 0.5
    tau_minus = 0.5 + magic_lambda / (tau_plus - 0.5)
    return 1.0 / tau_plus, 1.0 / tau_minus


def depth_friction_lu(
    viscosity_lu: float, depth_lu: float | None, coefficient: float = 8.0
) -> float:
    """Linear friction rate k = coefficient * nu / h^2 (0 when ``depth_lu`` is None).

    coefficient 8 makes a 2-D field approximate the mid-plane of a slab of depth h;
    12 is the Hele-Shaw (depth-averaged) value.
    """
    if depth_lu is None:
        return 0.0
    if depth_lu <= 0:
        raise ValueError(f"depth_lu must be positive or None, got {depth_lu}")
    return coefficient * viscosity_lu / depth_lu**2


@dataclass(frozen=True)
class Topology:
    """Fluid cells of B same-size masks, listed together, with their streaming links.

    Cells are numbered batch by batch, row by row (j, then i), so neighbours stay close in memory.
    Populations are stored flat as ``f[q * n_cells + n]`` (structure of arrays).
    """

    masks: np.ndarray
    """uint8 [B, ny, nx], 1 = fluid."""
    batch: np.ndarray
    """int32 [n_cells]: which mask each fluid cell belongs to."""
    row: np.ndarray
    """int32 [n_cells]: j of each fluid cell."""
    column: np.ndarray
    """int32 [n_cells]: i of each fluid cell."""
    source: np.ndarray
    """int32 [9, n_cells]: flat index of the post-collision population that arrives at cell n in
    direction q (from the upstream fluid cell, or the reflected one at cell n for a wall link)."""
    index_map: np.ndarray
    """int64 [B, ny, nx]: cell number of each fluid pixel, -1 for walls."""

    @property
    def n_cells(self) -> int:
        return int(self.batch.shape[0])

    @property
    def batch_size(self) -> int:
        return int(self.masks.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) of each mask."""
        return int(self.masks.shape[1]), int(self.masks.shape[2])

    def is_open_link(self) -> np.ndarray:
        """bool [9, n_cells]: population q leaving cell n reaches a fluid cell (not a wall)."""
        n = self.n_cells
        open_link = np.zeros((9, n), dtype=bool)
        for q in range(1, 9):
            # Cell m receives q from n when source[q, m] == q * n + n_own.
            received = self.source[q] - q * n
            from_neighbour = (received >= 0) & (received < n)
            open_link[q, received[from_neighbour]] = True
        open_link[0] = True
        return open_link

    def flux_links(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Links that cross a horizontal cut: (flat population index, cut number, sign).

        Cut ``b * ny + j`` lies between rows j and j + 1 (mod ny) of mask b. A population with
        c_y = +1 leaving row j crosses cut j upward (sign +1); one with c_y = -1 leaving row j
        crosses cut j - 1 downward (sign -1). Only links into fluid carry mass.
        """
        ny = self.shape[0]
        open_link = self.is_open_link()
        indices, cuts, signs = [], [], []
        for q in range(1, 9):
            cy = VELOCITY_Y[q]
            if cy == 0:
                continue
            cells = np.nonzero(open_link[q])[0]
            cut_row = self.row[cells] if cy > 0 else (self.row[cells] - 1) % ny
            indices.append(q * self.n_cells + cells)
            cuts.append(self.batch[cells].astype(np.int64) * ny + cut_row)
            signs.append(np.full(cells.shape, float(cy)))
        return np.concatenate(indices), np.concatenate(cuts), np.concatenate(signs)


def build_topology(masks: np.ndarray) -> Topology:
    """List the fluid cells of ``masks`` ([ny, nx] or [B, ny, nx], nonzero = fluid) and their links.

    Raises:
        ValueError: if the masks are not 2-D/3-D, or a mask has no fluid cell.
    """
    masks = np.asarray(masks)
    if masks.ndim == 2:
        masks = masks[None]
    if masks.ndim != 3:
        raise ValueError(f"masks must be [ny, nx] or [B, ny, nx], got shape {masks.shape}")
    fluid = masks != 0
    empty = [b for b in range(fluid.shape[0]) if not fluid[b].any()]
    if empty:
        raise ValueError(f"mask(s) {empty} contain no fluid cell; pass masks with 1 = fluid")
    batch_size, ny, nx = fluid.shape
    batch, row, column = (a.astype(np.int32) for a in np.nonzero(fluid))
    n_cells = batch.shape[0]
    if 9 * n_cells >= 2**31:
        raise ValueError(f"{n_cells} fluid cells exceed the int32 index range; use smaller batches")
    index_map = np.full(fluid.shape, -1, dtype=np.int64)
    index_map[batch, row, column] = np.arange(n_cells)
    own = np.arange(n_cells, dtype=np.int64)
    source = np.empty((9, n_cells), dtype=np.int64)
    source[0] = own
    for q in range(1, 9):
        upstream_i = column - VELOCITY_X[q]
        upstream_j = (row - VELOCITY_Y[q]) % ny
        inside = (upstream_i >= 0) & (upstream_i < nx)
        upstream = np.full(n_cells, -1, dtype=np.int64)
        upstream[inside] = index_map[batch[inside], upstream_j[inside], upstream_i[inside]]
        source[q] = np.where(upstream >= 0, q * n_cells + upstream, OPPOSITE[q] * n_cells + own)
    return Topology(
        masks=fluid.astype(np.uint8), batch=batch, row=row, column=column,
        source=source.astype(np.int32), index_map=index_map,
    )
