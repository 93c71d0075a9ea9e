"""Clean-up of a fluid mask for a y-periodic, x-walled lattice (docs/model.md#geometry).

x edges are walled, wall specks filled, the periodic seam checked, non-percolating fluid dropped.
``LoaderConfig`` holds the loading and clean-up settings; ``CleanReport`` says what changed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from taichi_capillary.config import require
from taichi_capillary.geometry.connectivity import label_with_winding
from taichi_capillary.geometry.value import Geometry, GeometryError, as_fluid


def check_image_reading(threshold: object, invert: object, um_per_px: object,
                        width_um: object) -> None:
    """Validate how an image is read (shared by ``LoaderConfig`` and ``SceneConfig``).

    Raises:
        ConfigError: a threshold outside (0, 1), an invert that is not true/false, a pixel
            size or width that is not a positive finite number of µm, or both of them.
    """
    require(isinstance(threshold, int | float) and not isinstance(threshold, bool)
            and 0.0 < threshold < 1.0,
            f"threshold is the grey level between wall and fluid as a fraction of full scale, "
            f"strictly between 0 and 1 (default 0.5), got {threshold!r}")
    require(isinstance(invert, bool), f"invert must be true or false, got {invert!r}")
    require(um_per_px is None or width_um is None,
            f"give either um_per_px (--um-per-px) or width_um (--width-um), not both (one "
            f"fixes the other); got um_per_px = {um_per_px} and width_um = {width_um}")
    for name, value in (("um_per_px", um_per_px), ("width_um", width_um)):
        require(value is None or (isinstance(value, int | float) and not isinstance(value, bool)
                                  and math.isfinite(value) and value > 0),
                f"{name} must be a positive number of µm, got {value!r}")


@dataclass(frozen=True)
class LoaderConfig:
    """How an image becomes a fluid mask and how it is cleaned (docs/model.md#geometry)."""

    threshold: float = 0.5
    """Grey level between wall and fluid as a fraction of full scale, in (0, 1): pixels lighter
    than this are fluid (darker ones with ``invert``)."""
    invert: bool = False
    """Swap fluid and wall (for images with dark vessels on a light background)."""
    um_per_px: float | None = None
    """Pixel size in µm (one pixel = one lattice cell); give this or ``width_um`` (neither: the
    default 200/504 µm)."""
    width_um: float | None = None
    """Domain width in µm; the pixel size becomes ``width_um / image width``."""
    mirror: bool = False
    """Stack the image on its mirror image (doubling the height) so the seam is exact."""
    speck_max_px: int = 4
    """Wall islands of at most this many pixels inside fluid are filled with fluid."""
    seam_tolerance: float = 0.05
    """Largest tolerated fraction of seam columns whose top and bottom rows differ."""
    min_side_px: int = 4
    """Smallest accepted image side in pixels."""
    max_side_px: int = 8192
    """Largest accepted image side in pixels."""

    def __post_init__(self) -> None:
        check_image_reading(self.threshold, self.invert, self.um_per_px, self.width_um)
        require(self.speck_max_px >= 0, f"speck_max_px must be >= 0, got {self.speck_max_px}")
        require(0.0 <= self.seam_tolerance <= 1.0,
                f"seam_tolerance is a fraction in [0, 1], got {self.seam_tolerance}")
        require(1 <= self.min_side_px <= self.max_side_px,
                "need 1 <= min_side_px <= max_side_px")


@dataclass(frozen=True)
class CleanReport:
    """What ``clean_mask`` changed; all counts are pixels unless named otherwise."""

    fluid_before: int
    """Fluid pixels in the input mask."""
    fluid_after: int
    """Fluid pixels in the cleaned mask."""
    edge_pixels_walled: int
    """Fluid pixels in the first or last column turned to wall (x is bounded by walls)."""
    specks_filled: int
    """Small wall islands inside fluid that were filled."""
    speck_pixels_filled: int
    """Pixels of those islands."""
    seam_mismatch_columns: int
    """Columns whose top and bottom rows differed (fluid on one side of the seam only)."""
    seam_pixels_walled: int
    """Pixels turned to wall so that the top and bottom rows match."""
    components_before: int
    """Fluid components with the y-seam joined, before dropping."""
    components_dropped: int
    """Components dropped because they do not percolate through the periodic seam."""
    pixels_dropped: int
    """Fluid pixels removed with those components."""

    @property
    def changed(self) -> bool:
        """Whether the cleaned mask differs from the input."""
        return bool(self.edge_pixels_walled or self.speck_pixels_filled
                    or self.seam_pixels_walled or self.pixels_dropped)

    def lines(self) -> list[str]:
        """A readable account of the clean-up, one item per line."""
        return [
            f"fluid pixels: {self.fluid_before} -> {self.fluid_after}",
            f"x-edge fluid pixels walled: {self.edge_pixels_walled}",
            f"wall specks filled: {self.specks_filled} ({self.speck_pixels_filled} px)",
            f"seam mismatch: {self.seam_mismatch_columns} columns "
            f"({self.seam_pixels_walled} px walled to match)",
            f"components dropped: {self.components_dropped} of {self.components_before} "
            f"({self.pixels_dropped} px)",
        ]


def _fill_wall_specks(fluid: np.ndarray, max_px: int) -> tuple[np.ndarray, int, int]:
    """Fill wall islands of at most ``max_px`` pixels that do not touch the x edges."""
    if max_px <= 0:
        return fluid, 0, 0
    # 8-connected wall: a wall that touches a neighbour only at a corner still closes a throat.
    labels, count = ndimage.label(~fluid, structure=np.ones((3, 3), bool))
    if count == 0:
        return fluid, 0, 0
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    # Join wall labels across the seam so an island straddling it is measured whole.
    link = (labels[0] > 0) & (labels[-1] > 0)
    parent = np.arange(count + 1)
    for a, b in zip(labels[0][link], labels[-1][link], strict=True):
        ra, rb = parent[a], parent[b]
        while parent[ra] != ra:
            ra = parent[ra]
        while parent[rb] != rb:
            rb = parent[rb]
        parent[max(ra, rb)] = min(ra, rb)
    for label in range(count + 1):
        top = label
        while parent[top] != top:
            top = parent[top]
        parent[label] = top
    merged = np.bincount(parent, weights=sizes, minlength=count + 1)
    edge = np.zeros(count + 1, dtype=bool)
    edge[parent[np.unique(np.concatenate([labels[:, 0], labels[:, -1]]))]] = True
    small = (merged[parent] <= max_px) & ~edge[parent]
    small[0] = False
    fill = small[labels]
    return fluid | fill, int(np.unique(parent[np.nonzero(small)[0]]).size), int(fill.sum())


def clean_mask(mask: np.ndarray | Geometry,
               config: LoaderConfig | None = None) -> tuple[np.ndarray, CleanReport]:
    """Clean a fluid mask for a y-periodic, x-walled lattice.

    Steps, in order: fluid in the first and last column becomes wall; wall specks of at most
    ``config.speck_max_px`` pixels are filled; where the top and bottom rows differ both are set
    to their overlap (error if more than ``config.seam_tolerance`` of the seam columns differ);
    fluid components that do not percolate through the periodic seam are dropped.

    Args:
        mask: [j, i] array (nonzero = fluid) or a ``Geometry``.
        config: clean-up settings (default ``LoaderConfig()``).

    Returns:
        The cleaned uint8 mask and a ``CleanReport``.

    Raises:
        GeometryError: no fluid, a seam mismatch beyond tolerance, or nothing percolates.
    """
    config = config or LoaderConfig()
    fluid = as_fluid(mask).copy()
    before = int(fluid.sum())
    if before == 0:
        raise GeometryError(
            "the image is all wall: no pixel is lighter than the threshold "
            f"({config.threshold:.2f} of full grey). Fluid must be light; pass invert "
            "(--invert) for dark vessels, or lower the threshold (--threshold)")
    edge = int(fluid[:, 0].sum() + fluid[:, -1].sum())
    fluid[:, [0, -1]] = False
    fluid, specks, speck_pixels = _fill_wall_specks(fluid, config.speck_max_px)
    differ = fluid[0] != fluid[-1]
    seam_columns = int((fluid[0] | fluid[-1]).sum())
    mismatch = int(differ.sum())
    if seam_columns and mismatch / seam_columns > config.seam_tolerance:
        raise GeometryError(
            f"seam mismatch: the top and bottom rows differ in {mismatch} of {seam_columns} "
            f"fluid columns ({100 * mismatch / seam_columns:.1f} % > tolerance "
            f"{100 * config.seam_tolerance:.1f} %); the domain is periodic in y, so vessels "
            "leaving at the bottom must re-enter at the top. Crop the image to one period, "
            "stack it on its mirror image (mirror / --mirror), or raise the seam tolerance")
    fluid[0] &= ~differ
    fluid[-1] &= ~differ
    labels, count, percolates = label_with_winding(fluid)
    keep = percolates[labels] & (labels > 0)
    if not keep.any():
        raise GeometryError(
            f"nothing percolates: none of the {count} fluid components connects the bottom edge "
            "to the top edge through the periodic seam, so no steady flow can pass. Check that "
            "fluid is light (else pass --invert), that vessels reach both the top and bottom "
            "rows at matching x, and that they are at least two pixels wide")
    report = CleanReport(
        fluid_before=before, fluid_after=int(keep.sum()), edge_pixels_walled=edge,
        specks_filled=specks, speck_pixels_filled=speck_pixels,
        seam_mismatch_columns=mismatch, seam_pixels_walled=int(mismatch),
        components_before=count, components_dropped=int(count - percolates[1:].sum()),
        pixels_dropped=int(fluid.sum() - keep.sum()))
    return keep.astype(np.uint8), report
