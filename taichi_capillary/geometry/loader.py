"""Loading geometries: any binarised image, the built-in default bed, or a name
(docs/model.md#geometry).

The default bed is read from the PNG shipped in ``taichi_capillary/data`` (produced by
``taichi_capillary.bedgen``).
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from taichi_capillary.geometry.cleanup import CleanReport, LoaderConfig, clean_mask
from taichi_capillary.geometry.value import (
    DEFAULT_BED_RESOURCE,
    DEFAULT_DX_UM,
    DEFAULT_WIDTH_UM,
    Geometry,
    GeometryError,
)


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
    """Load a binarised image as a cleaned ``Geometry`` (docs/model.md#geometry).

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
                     um_per_px: float | None = None, invert: bool = False,
                     threshold: float = 0.5) -> Geometry:
    """The geometry named by ``spec``: None or "default" for the built-in bed, else an image.

    An image is loaded with ``LoaderConfig(width_um=..., um_per_px=..., invert=...,
    threshold=...)`` and cleaned. For the default bed a size, if given, must agree with its
    200 µm / (200/504) µm per px, and ``invert`` and ``threshold`` must keep their defaults
    (they say how an image file is read).

    Raises:
        ConfigError: bad image settings (see ``check_image_reading``).
        GeometryError: an image the loader rejects, or image settings for the default bed.
    """
    config = LoaderConfig(width_um=width_um, um_per_px=um_per_px, invert=invert,
                          threshold=threshold)
    if spec is None or str(spec) == "default":
        for given, expected, name in ((width_um, DEFAULT_WIDTH_UM, "width_um"),
                                      (um_per_px, DEFAULT_DX_UM, "um_per_px")):
            if given is not None and not np.isclose(given, expected, rtol=1e-9):
                raise GeometryError(
                    f"the default bed has a fixed size ({name} = {expected:.6g}); {name} = "
                    f"{given} only applies to an image geometry: drop it or give an image")
        if invert or not np.isclose(threshold, LoaderConfig.threshold, rtol=0.0, atol=1e-12):
            raise GeometryError(
                f"invert ({invert}) and threshold ({threshold}) say how an image file is read; "
                "they do not apply to the built-in bed: drop --invert/--threshold or give an "
                "image with --geometry")
        return default_geometry()
    return load_image_mask(spec, config)[0]
