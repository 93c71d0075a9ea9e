"""The geometry value: a fluid mask on the lattice, row j = 0 at the bottom (docs/model.md#units).

The mask is stored ``[j, i]`` with row ``j = 0`` at the BOTTOM of the domain (y up), ``1`` = fluid.
Image files have row 0 at the top; ``Geometry.from_image_rows`` / ``to_image_rows`` convert.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taichi_capillary.grid import OnGrid

DEFAULT_WIDTH_UM = 200.0
"""Width of the built-in default bed in µm (504 px, so dx = 200/504 µm)."""
DEFAULT_DX_UM = DEFAULT_WIDTH_UM / 504
"""Cell size of the built-in default bed in µm."""
DEFAULT_BED_RESOURCE = "default_bed.png"
"""File name of the shipped default bed inside ``taichi_capillary/data``."""
DEFAULT_SOURCE_UM: tuple[float, float] = (119.0, 175.0)
"""The paper's training source (x, y) in µm, in a vessel of the default bed
(docs/model.md#field)."""


class GeometryError(ValueError):
    """A geometry input is unusable; the message says what is wrong and how to fix it."""


@dataclass(frozen=True)
class Geometry(OnGrid):
    """A y-periodic capillary domain bounded by walls in x (sizes from ``grid``)."""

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
    def fluid_fraction(self) -> float:
        """Fraction of cells that are fluid."""
        return float(self.mask.mean())

    @staticmethod
    def from_image_rows(image_mask: np.ndarray, dx_um: float, name: str) -> Geometry:
        """Build from a mask in image order (row 0 at the top)."""
        return Geometry(np.ascontiguousarray(image_mask[::-1]).astype(np.uint8), dx_um, name)

    def to_image_rows(self) -> np.ndarray:
        """The mask in image order (row 0 at the top), for writing PNGs."""
        return np.ascontiguousarray(self.mask[::-1])


def as_fluid(mask: np.ndarray | Geometry) -> np.ndarray:
    """The fluid cells of a mask or a ``Geometry`` as a bool ``[j, i]`` array."""
    array = mask.mask if isinstance(mask, Geometry) else np.asarray(mask)
    if array.ndim != 2:
        raise GeometryError(f"a mask must be 2-D [j, i], got shape {array.shape}")
    return array > 0


def mask_digest(mask: np.ndarray | Geometry) -> str:
    """Content hash of a mask as uint8: stored in checkpoints, compared before deployment."""
    from taichi_capillary.io import array_digest

    array = mask.mask if isinstance(mask, Geometry) else mask
    return array_digest(np.asarray(array).astype(np.uint8))


