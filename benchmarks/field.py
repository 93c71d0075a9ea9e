"""Chemical-field benchmark: time of the default-bed field at upscale 4, accuracy against 16×.

Computes f = 1/d_s for the default bed and source (119, 175) µm at ``--upscale`` (default 4)
several times (best time reported, target < 2 s), then once at ``--reference-upscale`` (default
16) as the accuracy reference, and prints both side by side: wall time, the time ratio, and the
relative difference of d_s and the angle between the two fields' gradients, sampled (bilinearly)
at the centres of coarse fluid cells whose 3×3 neighbourhood is fluid and that are > 3 µm from
the source (angles also only where both gradients have |∇d| ≈ 1, i.e. off the kinks of d).

    python benchmarks/field.py [--upscale 4] [--reference-upscale 16] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def default_geometry():
    """The default bed: ``resolve_geometry`` when available, else the generator directly."""
    from taichi_capillary.geometry import Geometry

    try:
        from taichi_capillary.geometry import resolve_geometry
    except ImportError:
        resolve_geometry = None
    if resolve_geometry is not None:
        return resolve_geometry(None)
    from taichi_capillary.bedgen import generate_default_bed

    return Geometry(generate_default_bed(), 200.0 / 504.0, "default (bedgen)")


def _sampled(field, x_um: np.ndarray, y_um: np.ndarray, step_um: float):
    """Distance and its central-difference gradient (step ``step_um``) at the points."""
    from taichi_capillary.sampling import bilinear_periodic_y_numpy as sample

    distance = np.where(np.isfinite(field.distance_um), field.distance_um, np.nan)
    value = sample(distance, x_um, y_um, field.dx_um)
    grad_x = (sample(distance, x_um + step_um, y_um, field.dx_um)
              - sample(distance, x_um - step_um, y_um, field.dx_um)) / (2 * step_um)
    grad_y = (sample(distance, x_um, y_um + step_um, field.dx_um)
              - sample(distance, x_um, y_um - step_um, field.dx_um)) / (2 * step_um)
    return value, grad_x, grad_y


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--upscale", type=int, default=4)
    parser.add_argument("--reference-upscale", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from scipy import ndimage

    from taichi_capillary.field import FieldConfig, compute_field

    geometry = default_geometry()
    print(f"geometry {geometry.name}: {geometry.nx}x{geometry.ny} px, dx {geometry.dx_um:.4f} µm,"
          f" fluid fraction {geometry.fluid_fraction:.3f}")
    times = []
    for _ in range(args.repeats):
        started = time.perf_counter()
        field = compute_field(geometry, FieldConfig(upscale=args.upscale))
        times.append(time.perf_counter() - started)
    started = time.perf_counter()
    reference = compute_field(geometry, FieldConfig(upscale=args.reference_upscale))
    reference_time = time.perf_counter() - started

    interior = ndimage.binary_erosion(geometry.mask > 0, structure=np.ones((3, 3)),
                                      border_value=0)
    rows, cols = np.nonzero(interior)
    x_um, y_um = (cols + 0.5) * geometry.dx_um, (rows + 0.5) * geometry.dx_um
    source = np.asarray(field.sources_um[0])
    delta_y = y_um - source[1]
    delta_y -= geometry.height_um * np.round(delta_y / geometry.height_um)
    far = np.hypot(x_um - source[0], delta_y) > 3.0
    step_um = 0.5 * geometry.dx_um
    value, grad_x, grad_y = _sampled(field, x_um[far], y_um[far], step_um)
    ref_value, ref_x, ref_y = _sampled(reference, x_um[far], y_um[far], step_um)
    ok = np.isfinite(value) & np.isfinite(ref_value) & np.isfinite(grad_x + grad_y + ref_x + ref_y)
    relative = np.abs(value[ok] - ref_value[ok]) / ref_value[ok]
    norm, ref_norm = np.hypot(grad_x, grad_y), np.hypot(ref_x, ref_y)
    cosine = (grad_x * ref_x + grad_y * ref_y) / (norm * ref_norm)
    angle = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
    # |∇d| = 1 wherever d is smooth; a central difference across a kink (the cut locus where two
    # routes meet) is shorter. Those points have no gradient direction to compare.
    smooth = ok & (np.abs(norm - 1.0) < 0.05) & (np.abs(ref_norm - 1.0) < 0.05)

    best = min(times)
    print(f"{'':28s} {'upscale ' + str(args.upscale):>14s} "
          f"{'upscale ' + str(args.reference_upscale):>14s}")
    print(f"{'fine grid':28s} {f'{field.nx}x{field.ny}':>14s} "
          f"{f'{reference.nx}x{reference.ny}':>14s}")
    print(f"{'wall time (s)':28s} {best:>14.3f} {reference_time:>14.3f}")
    print(f"time ratio (upscale {args.upscale} / {args.reference_upscale}): "
          f"{best / reference_time:.3f}; target < 2 s: {'met' if best < 2.0 else 'NOT met'} "
          f"({best / 2.0:.2f} of the target)")
    print(f"largest distance (µm): {np.nanmax(value):.2f} vs {np.nanmax(ref_value):.2f}")
    print(f"d_s vs reference at {ok.sum()} coarse interior cells > 3 µm from the source: "
          f"relative difference mean {relative.mean():.2e}, p99 {np.quantile(relative, 0.99):.2e},"
          f" max {relative.max():.2e}")
    print(f"gradient direction vs reference at {smooth.sum()} of them where |∇d| = 1 ± 5 % "
          f"(off kinks): mean {angle[smooth].mean():.3f}°, "
          f"p99 {np.quantile(angle[smooth], 0.99):.3f}°, max {angle[smooth].max():.3f}°; "
          f"all {ok.sum()}: max {angle[ok].max():.1f}°")


if __name__ == "__main__":
    main()
