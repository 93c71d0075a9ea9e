"""``capillary geometry``: write the default bed, inspect or clean a geometry image."""

from __future__ import annotations

import argparse
from pathlib import Path

from taichi_capillary.commands._common import (
    add_group,
    add_image_arguments,
    formatter,
    image_options,
    image_record,
)

_INFO_Y_UM = 90.0


def _add_loader_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image", help="'default' (the built-in bed) or a binarised image file; "
                                      "light pixels are fluid (dark ones with --invert), image "
                                      "row 0 is the top")
    add_image_arguments(parser)
    parser.add_argument("--mirror", action="store_true",
                        help="stack the image on its mirror image so the y-seam matches exactly")
    parser.add_argument("--seam-tolerance", type=float, default=0.05,
                        help="largest fraction of seam columns whose top and bottom rows may "
                             "differ (they are then walled to match)")
    parser.add_argument("--speck-max-px", type=int, default=4,
                        help="fill wall islands of at most this many pixels")


def register(subparsers) -> None:
    _, group = add_group(subparsers, "geometry",
                         "capillary-bed geometry: the built-in default, image loading and checks")
    default = group.add_parser(
        "default", formatter_class=formatter(),
        help="write the built-in default capillary bed as a 1-bit PNG",
        description=(
            "Generate the deterministic default bed (504 x 464 px, 200 µm wide, periodic in y; "
            "docs/model.md#geometry) and write it as a 1-bit PNG (white = fluid, row 0 = top). The "
            "generator settings, code version and seed go into the PNG's text chunks. With the "
            "default seed the result equals the bed shipped in taichi_capillary/data."),
    )
    default.add_argument("--out", type=Path, required=True, help="output PNG file")
    default.add_argument("--seed", type=int, default=None,
                         help="generator seed (default: the shipped bed's seed)")
    default.set_defaults(func=run_default)

    info = group.add_parser(
        "info", formatter_class=formatter(),
        help="print the statistics of a geometry (default bed or image)",
        description=(
            "Load and clean a geometry, then print its size, fluid fraction, the clean-up report, "
            "periodic components, vessel-width percentiles (2 x wall distance on the skeleton) "
            "and the vessels crossing a horizontal line. Writes nothing."),
    )
    _add_loader_arguments(info)
    info.add_argument("--y-um", type=float, default=_INFO_Y_UM,
                      help="height (y up, µm) of the line whose crossing vessels are counted")
    info.set_defaults(func=run_info)

    clean = group.add_parser(
        "clean", formatter_class=formatter(),
        help="load and clean an image, write the cleaned mask as a 1-bit PNG",
        description=(
            "Load an image like 'info' does, clean it (x edges walled, wall specks filled, seam "
            "matched, non-percolating fluid dropped) and write the result. On bad input nothing "
            "is written."),
    )
    _add_loader_arguments(clean)
    clean.add_argument("--out", type=Path, required=True, help="output PNG file")
    clean.set_defaults(func=run_clean)


def _loader_config(args: argparse.Namespace):
    from taichi_capillary.config import from_mapping
    from taichi_capillary.geometry import LoaderConfig

    return from_mapping(LoaderConfig, image_options(args), mirror=args.mirror,
                        seam_tolerance=args.seam_tolerance, speck_max_px=args.speck_max_px)


def _load(args: argparse.Namespace):
    """(geometry, clean report or None) for the command's image argument."""
    from taichi_capillary.geometry import default_geometry, load_image_mask, resolve_geometry

    if args.image == "default":
        if args.mirror:
            raise ValueError("--mirror applies to image files, not to 'default'")
        resolve_geometry(None, **image_options(args))  # the size, invert and threshold checks
        return default_geometry(), None
    return load_image_mask(args.image, _loader_config(args))


def write_mask_png(path: Path, geometry, metadata: dict) -> None:
    """Write ``geometry`` as a 1-bit PNG (white = fluid, row 0 = top), atomically."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    from taichi_capillary.io import atomic_path, code_version, to_json

    info = PngInfo()
    info.add_text("config", to_json(metadata))
    info.add_text("code_version", code_version())
    info.add_text("dx_um", repr(float(geometry.dx_um)))
    info.add_text("array_layout", "image rows: row 0 = top (y = height); white = fluid")
    image = Image.fromarray(geometry.to_image_rows().astype(bool))
    with atomic_path(path) as tmp:
        image.save(tmp, format="PNG", pnginfo=info, optimize=True)


def _hint(geometry, report) -> str | None:
    """A likely-inverted image: most of the x-edge pixels were fluid."""
    if report is not None and report.edge_pixels_walled > geometry.ny:
        return ("note: more than half of the x-edge pixels were fluid and were walled; if the "
                "vessels are dark in this image, pass --invert")
    return None


def _reading(record: dict) -> str:
    """How an image was read, in words: pixel size, fluid colour, threshold."""
    if record["um_per_px"] is not None:
        size = f"{record['um_per_px']:g} µm per px (--um-per-px)"
    elif record["width_um"] is not None:
        size = f"{record['width_um']:g} µm wide (--width-um)"
    else:
        size = "200/504 µm per px (the default; give --um-per-px or --width-um)"
    colour = "dark" if record["invert"] else "light"
    return f"{size}; {colour} pixels are fluid, threshold {record['threshold']:g} of full grey"


def _table(rows: list[tuple[str, str]]) -> str:
    width = max(len(key) for key, _ in rows)
    return "\n".join(f"  {key:<{width}}  {value}" for key, value in rows)


def run_default(args: argparse.Namespace) -> int:
    from taichi_capillary.bedgen import BedConfig, generate_default_bed
    from taichi_capillary.config import from_mapping, to_dict
    from taichi_capillary.geometry import Geometry, fluid_fraction, vessels_crossing

    config = from_mapping(BedConfig, seed=args.seed)
    geometry = Geometry(generate_default_bed(config), config.dx_um, "default")
    write_mask_png(args.out, geometry, {"bed": to_dict(config), "seed": config.seed})
    print(f"wrote {args.out}: {geometry.nx} x {geometry.ny} px, dx {geometry.dx_um:.6f} µm, "
          f"seed {config.seed}, fluid fraction {fluid_fraction(geometry):.4f}, "
          f"{vessels_crossing(geometry, _INFO_Y_UM)} vessels crossing y = {_INFO_Y_UM:g} µm")
    return 0


def run_info(args: argparse.Namespace) -> int:
    import numpy as np

    from taichi_capillary.geometry import (
        fluid_fraction,
        percolating_fluid,
        periodic_components,
        vessel_runs,
        vessel_width_percentiles,
    )

    geometry, report = _load(args)
    labels = periodic_components(geometry)
    percolating = np.unique(labels[percolating_fluid(geometry)]).size
    p5, p50, p95 = vessel_width_percentiles(geometry, (5, 50, 95))
    runs = vessel_runs(geometry, args.y_um)
    seam = int((geometry.mask[0] != geometry.mask[-1]).sum())
    rows = [
        ("geometry", geometry.name),
        *([("read as", _reading(image_record(image_options(args))))]
          if report is not None else []),
        ("size", f"{geometry.nx} x {geometry.ny} px = {geometry.width_um:.2f} x "
                 f"{geometry.height_um:.2f} µm (dx {geometry.dx_um:.6f} µm)"),
        ("fluid fraction", f"{fluid_fraction(geometry):.4f} "
                           f"({int(geometry.mask.sum())} px, "
                           f"{geometry.mask.sum() * geometry.dx_um ** 2:.0f} µm²)"),
        ("periodic components", f"{int(labels.max())} ({percolating} percolating through the "
                                f"y-seam)"),
        ("seam mismatch", f"{seam} columns"),
        ("vessel width p5/p50/p95", f"{p5:.2f} / {p50:.2f} / {p95:.2f} µm"),
        (f"vessels crossing y = {args.y_um:g} µm"
         + ("" if 0 <= args.y_um < geometry.height_um else
            f" (= {args.y_um % geometry.height_um:g} µm, periodic)"),
         f"{len(runs)}: " + ", ".join(f"x {a:.1f}-{b:.1f}" for a, b in runs)),
    ]
    print(_table(rows))
    if report is not None:
        print("clean-up" + ("" if report.changed else " (nothing changed)") + ":")
        print(_table([(line.split(": ")[0], line.split(": ", 1)[1]) for line in report.lines()]))
    if _hint(geometry, report):
        print(_hint(geometry, report))
    return 0


def run_clean(args: argparse.Namespace) -> int:
    from taichi_capillary.config import to_dict

    geometry, report = _load(args)
    metadata = {"source": str(args.image), "loader": to_dict(_loader_config(args))}
    write_mask_png(args.out, geometry, metadata)
    print(f"wrote {args.out} ({geometry.nx} x {geometry.ny} px, dx {geometry.dx_um:.6f} µm)")
    if report is not None:
        print("\n".join(f"  {line}" for line in report.lines()))
    if _hint(geometry, report):
        print(_hint(geometry, report))
    return 0
