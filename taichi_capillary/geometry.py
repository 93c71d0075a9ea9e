"""Capillary geometry: a fluid mask on a square lattice (SPEC sections 1 and 2).

The mask is stored ``[j, i]`` with row ``j = 0`` at the BOTTOM of the domain (y up), ``1`` = fluid.
Image files have row 0 at the top; ``Geometry.from_image_rows`` / ``to_image_rows`` convert.

This module also loads any binarised image (``load_image_mask``), cleans it (``clean_mask``: x
edges walled, wall specks filled, periodic seam checked, non-percolating fluid dropped), gives the
built-in default bed (``default_geometry``, read from the PNG shipped in ``taichi_capillary/data``
and produced by ``taichi_capillary.bedgen``), and measures it (``fluid_fraction``,
``periodic_components``, ``vessel_width_percentiles``, ``vessels_crossing``).

Connectivity is 4-neighbour throughout: two fluid cells that touch only at a corner form a
sub-pixel throat that the lattice does not resolve, so they count as separate.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np
from scipy import ndimage

from taichi_capillary.config import require

DEFAULT_WIDTH_UM = 200.0
"""Width of the built-in default bed in µm (504 px, so dx = 200/504 µm)."""
DEFAULT_DX_UM = DEFAULT_WIDTH_UM / 504
"""Cell size of the built-in default bed in µm."""
DEFAULT_BED_RESOURCE = "default_bed.png"
"""File name of the shipped default bed inside ``taichi_capillary/data``."""
_FOUR_NEIGHBOURS = ndimage.generate_binary_structure(2, 1)


class GeometryError(ValueError):
    """A geometry input is unusable; the message says what is wrong and how to fix it."""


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


@dataclass(frozen=True)
class LoaderConfig:
    """How an image becomes a fluid mask and how it is cleaned (SPEC section 2)."""

    threshold: float = 0.5
    """Pixels lighter than this fraction of full grey are fluid (before ``invert``)."""
    invert: bool = False
    """Swap fluid and wall (for images with dark vessels on a light background)."""
    um_per_px: float | None = None
    """Pixel size in µm; give this or ``width_um`` (neither: the default 200/504 µm)."""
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
        require(0.0 <= self.threshold < 1.0,
                f"threshold is a fraction of full grey in [0, 1), got {self.threshold}")
        require(self.um_per_px is None or self.width_um is None,
                "give either um_per_px or width_um, not both (one fixes the other)")
        for name in ("um_per_px", "width_um"):
            value = getattr(self, name)
            require(value is None or value > 0, f"{name} must be positive, got {value}")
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


def _as_mask(mask: np.ndarray | Geometry) -> np.ndarray:
    array = mask.mask if isinstance(mask, Geometry) else np.asarray(mask)
    if array.ndim != 2:
        raise GeometryError(f"a mask must be 2-D [j, i], got shape {array.shape}")
    return array > 0


def _label_with_winding(fluid: np.ndarray) -> tuple[np.ndarray, int, np.ndarray]:
    """Periodic-in-y components of ``fluid`` and whether each percolates.

    The non-periodic labels are joined across the seam (row 0 with row ny-1), each seam link
    carrying a shift of one period. A periodic component percolates (its copies in the infinite
    strip join into one unbounded cluster) exactly when some cycle of links has a nonzero total
    shift, found by giving every label a period offset while walking the link graph.

    Returns:
        labels (0 = wall, 1..n), n, and a bool array ``percolates[1..n]`` (index 0 unused).
    """
    raw, count = ndimage.label(fluid, structure=_FOUR_NEIGHBOURS)
    links = np.nonzero(fluid[0] & fluid[-1])[0]
    pairs = np.unique(np.stack([raw[-1, links], raw[0, links]], axis=1), axis=0)
    neighbours: dict[int, list[tuple[int, int]]] = {}
    for top, bottom in pairs:  # going up from the top row re-enters at the bottom: shift +1
        neighbours.setdefault(int(top), []).append((int(bottom), 1))
        neighbours.setdefault(int(bottom), []).append((int(top), -1))
    root = np.arange(count + 1)
    offset = np.zeros(count + 1, dtype=np.int64)
    seen = np.zeros(count + 1, dtype=bool)
    winds: dict[int, bool] = {}
    for start in neighbours:
        if seen[start]:
            continue
        seen[start] = True
        stack, winding = [start], False
        while stack:
            label = stack.pop()
            root[label] = start
            for other, shift in neighbours.get(label, []):
                if not seen[other]:
                    seen[other] = True
                    offset[other] = offset[label] + shift
                    stack.append(other)
                elif offset[other] != offset[label] + shift:
                    winding = True
        winds[start] = winding
    roots = np.unique(root[1:])
    relabel = np.zeros(count + 1, dtype=np.int32)
    relabel[roots] = np.arange(1, roots.size + 1)
    labels = relabel[root][raw]
    percolates = np.zeros(roots.size + 1, dtype=bool)
    for start, winding in winds.items():
        percolates[relabel[start]] = winding
    return labels.astype(np.int32), int(roots.size), percolates


def periodic_components(mask: np.ndarray | Geometry) -> np.ndarray:
    """Labels of the fluid components with the y-seam joined (0 = wall, 1..n = ``labels.max()``)."""
    return _label_with_winding(_as_mask(mask))[0]


def percolating_fluid(mask: np.ndarray | Geometry) -> np.ndarray:
    """Bool mask of the fluid whose component percolates through the periodic y-seam."""
    labels, _, percolates = _label_with_winding(_as_mask(mask))
    return percolates[labels] & (labels > 0)


def fluid_fraction(mask: np.ndarray | Geometry) -> float:
    """Fraction of cells that are fluid."""
    return float(_as_mask(mask).mean())


def mask_digest(mask: np.ndarray | Geometry) -> str:
    """Content hash of a mask as uint8: stored in checkpoints, compared before deployment."""
    from taichi_capillary.io import array_digest

    array = mask.mask if isinstance(mask, Geometry) else mask
    return array_digest(np.asarray(array).astype(np.uint8))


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
    fluid = _as_mask(mask).copy()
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
    labels, count, percolates = _label_with_winding(fluid)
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


def _grey_fraction(image) -> np.ndarray:
    """Image intensity as a fraction of full grey, in image order."""
    if image.mode in ("I;16", "I;16B", "I;16L", "I;16N"):
        return np.asarray(image, dtype=np.float64) / 65535.0
    if image.mode in ("I", "F"):
        values = np.asarray(image, dtype=np.float64)
        top = values.max()
        return values / top if top > 1 else values
    if image.mode == "1":
        return np.asarray(image, dtype=np.float64)
    if image.mode in ("LA", "RGBA", "PA"):
        image = image.convert("RGBA").convert("RGB")
    return np.asarray(image.convert("L"), dtype=np.float64) / 255.0


def load_image_mask(path: str | Path,
                    config: LoaderConfig | None = None) -> tuple[Geometry, CleanReport]:
    """Load a binarised image as a cleaned ``Geometry`` (SPEC section 2).

    Light pixels (grey fraction above ``config.threshold``) are fluid unless ``config.invert``.
    Image row 0 is the top of the domain. The pixel size is ``config.um_per_px``, or
    ``config.width_um / width``, or the default 200/504 µm.

    Raises:
        GeometryError: missing file, not an image, size out of range, or what ``clean_mask``
            rejects. Nothing is written in any case.
    """
    from PIL import Image, UnidentifiedImageError

    config = config or LoaderConfig()
    path = Path(path)
    if not path.is_file():
        what = "is a directory" if path.is_dir() else "does not exist"
        raise GeometryError(f"geometry image {str(path)!r} {what}; give the path of an image "
                            "file (PNG, TIFF, ...) or 'default' for the built-in bed")
    try:
        with Image.open(path) as image:
            width, height = image.size
            lo, hi = config.min_side_px, config.max_side_px
            if not (lo <= width <= hi and lo <= height <= hi):
                raise GeometryError(
                    f"image {str(path)!r} is {width} x {height} px; each side must be between "
                    f"{lo} and {hi} px. Crop or rescale it (one lattice cell per pixel)")
            image.load()
            grey = _grey_fraction(image)
    except (UnidentifiedImageError, OSError, SyntaxError) as error:
        raise GeometryError(f"{str(path)!r} is not a readable image ({error}); give a PNG, TIFF, "
                            "BMP or JPEG with light vessels on a dark background") from error
    if grey.ndim != 2:
        raise GeometryError(f"image {str(path)!r} has shape {grey.shape}; expected one 2-D frame")
    fluid = grey > config.threshold
    if config.invert:
        fluid = ~fluid
    if config.mirror:
        fluid = np.concatenate([fluid, fluid[::-1]], axis=0)
    if config.um_per_px is not None:
        dx_um = config.um_per_px
    elif config.width_um is not None:
        dx_um = config.width_um / width
    else:
        dx_um = DEFAULT_DX_UM
    mask, report = clean_mask(fluid[::-1], config)  # to [j, i], j = 0 at the bottom
    return Geometry(mask, float(dx_um), str(path)), report


@lru_cache(maxsize=1)
def _default_mask() -> np.ndarray:
    from PIL import Image

    resource = resources.files("taichi_capillary") / "data" / DEFAULT_BED_RESOURCE
    try:
        with resources.as_file(resource) as file, Image.open(file) as image:
            image_mask = np.asarray(image.convert("L")) > 127
    except FileNotFoundError as error:
        raise GeometryError(
            f"the built-in bed taichi_capillary/data/{DEFAULT_BED_RESOURCE} is missing; "
            "reinstall the package or regenerate it with 'capillary geometry default --out "
            f"taichi_capillary/data/{DEFAULT_BED_RESOURCE}'") from error
    mask = np.ascontiguousarray(image_mask[::-1]).astype(np.uint8)
    mask.flags.writeable = False
    return mask


def default_geometry() -> Geometry:
    """The built-in default bed (504 x 464 px, 200 µm wide), read from the shipped PNG."""
    return Geometry(_default_mask().copy(), DEFAULT_DX_UM, "default")


def resolve_geometry(spec: str | None = None, width_um: float | None = None,
                     um_per_px: float | None = None) -> Geometry:
    """The geometry named by ``spec``: None or "default" for the built-in bed, else an image.

    An image is loaded with ``LoaderConfig(width_um=..., um_per_px=...)`` and cleaned. For the
    default bed a size, if given, must agree with its 200 µm / (200/504) µm per px.
    """
    if spec is None or str(spec) == "default":
        for given, expected, name in ((width_um, DEFAULT_WIDTH_UM, "width_um"),
                                      (um_per_px, DEFAULT_DX_UM, "um_per_px")):
            if given is not None and not np.isclose(given, expected, rtol=1e-9):
                raise GeometryError(
                    f"the default bed has a fixed size ({name} = {expected:.6g}); {name} = "
                    f"{given} only applies to an image geometry: drop it or give an image")
        return default_geometry()
    config = LoaderConfig(width_um=width_um, um_per_px=um_per_px)
    return load_image_mask(spec, config)[0]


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
    fluid = _as_mask(geometry)
    tiled = np.concatenate([fluid, fluid, fluid], axis=0)
    widths = _skeleton_widths_px(tiled)[fluid.shape[0]:2 * fluid.shape[0]]
    samples = widths[np.isfinite(widths)]
    if samples.size == 0:
        raise GeometryError(f"geometry {geometry.name!r} has no fluid to measure widths on")
    return np.percentile(samples, q) * geometry.dx_um


def vessel_runs(geometry: Geometry, y_um: float) -> list[tuple[float, float]]:
    """The fluid runs (x_left_um, x_right_um) on the row of cells that contains height ``y_um``.

    ``y_um`` is taken modulo the domain height (periodic in y).
    """
    j = int(np.floor((y_um % geometry.height_um) / geometry.dx_um)) % geometry.ny
    row = np.concatenate([[False], _as_mask(geometry)[j], [False]]).astype(np.int8)
    edges = np.diff(row)
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    return [(float(s * geometry.dx_um), float(e * geometry.dx_um))
            for s, e in zip(starts, ends, strict=True)]


def vessels_crossing(geometry: Geometry, y_um: float) -> int:
    """Number of vessels (separate fluid runs) crossing the horizontal line at ``y_um``."""
    return len(vessel_runs(geometry, y_um))
