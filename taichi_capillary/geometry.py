"""Capillary geometry: a fluid mask on a square lattice (SPEC sections 1 and 2).

The mask is stored ``[j, i]`` with row ``j = 0`` at the BOTTOM of the domain (y up), ``1`` = fluid.
Image files have row 0 at the top; ``Geometry.from_image_rows`` / ``to_image_rows`` convert.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Geometry:
    """A y-periodic capillary domain bounded by walls in x."""

    mask: np.ndarray
    """uint8 [j, i], 1 = fluid, row j = 0 at the bottom (y = 0)."""
    dx_um: float
    """Lattice spacing (pixel size) in µm."""
    name: str = "default"
    """Where it came from: "default" or the image path."""

    def __post_init__(self) -> None:
        if self.mask.ndim != 2:
            raise ValueError(f"mask must be 2-D [j, i], got shape {self.mask.shape}")
        if self.dx_um <= 0:
            raise ValueError(f"dx_um must be positive, got {self.dx_um}")

    @property
    def nx(self) -> int:
        return int(self.mask.shape[1])

    @property
    def ny(self) -> int:
        return int(self.mask.shape[0])

    @property
    def width_um(self) -> float:
        return self.nx * self.dx_um

    @property
    def height_um(self) -> float:
        return self.ny * self.dx_um

    @property
    def fluid_fraction(self) -> float:
        return float(self.mask.mean())

    def cell_centre_um(self, i: np.ndarray | int, j: np.ndarray | int) -> tuple:
        """Centre of cell (i, j): ((i + 1/2) dx, (j + 1/2) dx)."""
        return ((np.asarray(i) + 0.5) * self.dx_um, (np.asarray(j) + 0.5) * self.dx_um)

    @staticmethod
    def from_image_rows(image_mask: np.ndarray, dx_um: float, name: str) -> Geometry:
        """Build from a mask in image order (row 0 at the top)."""
        return Geometry(np.ascontiguousarray(image_mask[::-1]).astype(np.uint8), dx_um, name)

    def to_image_rows(self) -> np.ndarray:
        """The mask in image order (row 0 at the top), for writing PNGs."""
        return np.ascontiguousarray(self.mask[::-1])
