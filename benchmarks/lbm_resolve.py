"""Warm re-solves of the default bed after robots (solid discs) enter its vessels, against cold.

The study's default flow (depth friction, slab depth 7.94 µm = 20 lattice units, f64) is solved
once from rest and kept (``keep_populations=True``). For each of ``--configs`` robot
configurations (``--radii`` in µm, centres drawn with a fixed seed among the fluid cells at least
a radius from every wall, so each disc lies in a vessel) the changed mask is solved

- cold: from rest, the default stopping rule (tolerance 1e-6 on ||du|| / ||u|| and on the mean
  flux change per 100 steps), plain time stepping (what the solver did before issue 18);
- warm: from the free flow (``lbm.resolve_steady``), the same rule;
- cold + RRE and warm + RRE: the same, with ``extrapolation_depth = --depth``;
- warm + RRE + cut-flux rule: stopped when the mean cut flux has settled to ``--flux-tol``;
- pressure (plain, + RRE, + RRE + cut flux): ``lbm.resolve_steady(..., start="pressure")``,
  the warm start plus the Darcy pressure change and 4 corrections of the running lattice
  (``lbm.pressure_start``; network solves included in the time), at the same rules;
- two-grid (plain, + RRE, + RRE + cut flux; ``--skip-two-grid`` leaves them out): the changed
  mask and the free one also on a 2x coarser lattice (``lbm.twogrid``: nu / 4, depth / 2, same
  force), the coarse change of u and rho prolongated onto the fine free state as the start
  (coarse re-solve included in the time);

and a tight reference (warm + RRE, tolerance 1e-10). Second scenario, the small change of an
unblocking study: from that converged flow with robots, every robot moves by ``--move`` lattice
units in a random direction and the same variants re-solve the moved mask (warm from the
robots' flow). Third scenario (``--plugs``): one vessel crossing the middle row closed
completely by a disc wider than the vessel (its flux drops to ~0, as a blockage does), re-solved
from the free flow. The variants of a configuration run one after the other, so they share the phase
of a busy host; ratios are per configuration, and their median and range over the
configurations are printed. Errors are relative to the tight reference of the mask solved: the
flux (mean over the cuts, the leak rate's numerator) and max |du| / max |u|.

The flux-rule table then compares, at several tolerances t, the cut-flux rule (``stop_rule =
"cut_flux"``, ``flux_tolerance`` = t) with the default rule at ``tolerance`` = t, on the warm
re-solves of the first scenario with RRE and with plain stepping: steps and the flux error over
the configurations, in units of t.

Usage: python benchmarks/lbm_resolve.py [--configs 4] [--radii 1.5 2.25 3.0] [--move 1 2.5]
       [--depth 16] [--threads 2] [--plugs 1] [--skip-rules] [--skip-two-grid] [--quick]
Timings are wall times of whole solves (compile excluded by a warm-up solve), nothing is a test.

Measured 2026-12-16 (2 threads, load 2.2), time against the plain cold solve, median (range) over
4 configurations (leak rates 0.60-0.82):

    robots enter the free flow: warm 0.89 (0.87-1.02); warm + RRE 0.36 (0.25-0.38), steps 0.28;
        cold + RRE 0.35; warm + RRE + cut flux 1e-4 0.22 (0.19-0.33), flux error <= 7.1e-5.
    robots moved by 1 lu: warm 0.72; warm + RRE 0.24; + cut flux 0.21 (0.15-0.30).
    robots moved by 2.5 lu: warm 0.84; warm + RRE 0.29; + cut flux 0.16 (0.14-0.22), flux
        error <= 1.4e-4.
    stopping rules, flux error / t (max over configurations): plain stepping, cut flux 1.07
        (t = 1e-3) and 0.93 (1e-4) against 5.3 and 5.4 for the default rule at the same t;
        with RRE 1.5, 0.71, 1.86 (t = 1e-3, 1e-4, 1e-5) against 1.6, 0.83, 3.5.

Two-grid starts, measured 2026-12-16 (``--configs 2 --move --skip-rules``, 2 threads at load
13.6, so the times are rough; steps are exact), against the plain cold solve (median of 2):
coarse free flow 2500 steps against 9400 fine (3.8x fewer; with nu kept and the force scaled
instead it took 9700: the global pressure mode diffuses with D = c_s^2 / k per step, which
that scaling leaves unchanged over the same network in steps). Fine steps: two-grid 0.66
(warm 0.94), two-grid + RRE 0.22 (warm + RRE 0.27), two-grid + RRE + cut flux 0.15 (warm + RRE
+ cut flux 0.21, flux error <= 1.1e-4 against <= 7.1e-5). Against the warm start at the same
rule, the coarse correction saves 18-29 % of the fine steps but not time (1.12-1.25x): the
coarse re-solve itself needs 2000-3000 coarse steps, because the slow mode after robots enter
is the pressure equilibration across the high-resistance plugs, which the coarse lattice has
too, and the coarse leak differs from the fine one by up to 3 % (0.851 against 0.821), which
the fine finish must still relax.

Pressure starts, measured 2026-12-16 (``--threads 1 --skip-rules --skip-two-grid --plugs 2``, 1
thread, load 3.5-6.6 on 2 cores, so times are rough and steps exact), median (range) over 4
configurations, 2 plugs: at the default rule (1e-6) the pressure start takes 2000-2100 steps
where the plain warm start takes 9200-17800 and cold 11400-18200:

    robots enter the free flow: pressure vs cold time 0.215 (0.12-0.35), steps 0.136
        (0.115-0.175); vs warm time 0.24 (0.17-0.27), steps 0.146. With RRE (pressure + RRE:
        RRE never extrapolates, the rule is met before 16 windows) vs cold + RRE: time 0.44
        (0.39-0.68), steps 0.47. With RRE + cut flux vs warm + RRE + cut flux: time 0.59
        (0.42-0.84), steps 0.47 (1500-1700 against 2200-3800), flux error <= 4.8e-6
        against <= 7.1e-5.
    robots moved by 1 lu: pressure vs warm time 0.25, steps 0.14 (1300-1800 steps); + RRE +
        cut flux vs warm + RRE + cut flux: time 1.1 (0.55-1.35), steps 0.73: no faster.
    robots moved by 2.5 lu: pressure vs warm time 0.19, steps 0.16; + RRE + cut flux: time 1.11
        (0.91-1.3), steps 0.77: no faster.
    one vessel closed by a plug (its flux 0, leak 0.90): pressure vs warm time 0.20, steps
        0.13 (1700 against 11600-15300); + RRE + cut flux vs warm + RRE + cut flux: time 0.82,
        steps 0.63, flux error <= 3.1e-7 against <= 2.3e-5.

The pressure start spends 1200 steps in its corrections and ~0.5 s in two network builds
(Brinkman conductance and LU of the pressure Laplacian, 38k cells each, at this load), so where
RRE + the cut-flux rule already stop after ~2000 steps (small moves) it saves steps but no time;
its answers at the same rule are more accurate (flux errors 10-200x smaller).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def robot_masks(mask: np.ndarray, radii_um, dx_um: float, configs: int, seed: int):
    """``configs`` masks, each with one solid disc per radius, centred at least a radius from
    every wall (periodic in y): [(mask, [(j, i, radius_lu), ...]), ...]."""
    from scipy import ndimage

    ny, nx = mask.shape
    tiled = np.concatenate([mask, mask, mask])  # distances across the periodic seam
    distance = ndimage.distance_transform_edt(tiled)[ny:2 * ny]
    rows, columns = np.mgrid[0:ny, 0:nx]
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(configs):
        new = mask.copy()
        discs = []
        for radius_um in radii_um:
            radius = radius_um / dx_um
            candidates = np.argwhere((distance >= radius) & (new != 0))
            if len(candidates) == 0:
                raise SystemExit(f"no vessel is wide enough for a disc of {radius_um} µm")
            j, i = candidates[rng.integers(len(candidates))]
            dy = (rows - j + ny / 2) % ny - ny / 2
            new[(columns - i) ** 2 + dy**2 <= radius**2] = 0
            discs.append((int(j), int(i), round(radius, 2)))
        out.append((new, discs))
    return out


def moved_mask(mask: np.ndarray, discs, shift_lu: float, rng) -> np.ndarray:
    """``mask`` with each disc (j, i, radius) moved by ``shift_lu`` in a random direction."""
    ny, nx = mask.shape
    rows, columns = np.mgrid[0:ny, 0:nx]
    out = mask.copy()
    for j, i, radius in discs:
        angle = rng.uniform(0.0, 2 * np.pi)
        dy = (rows - (j + shift_lu * np.sin(angle)) + ny / 2) % ny - ny / 2
        out[(columns - (i + shift_lu * np.cos(angle))) ** 2 + dy**2 <= radius**2] = 0
    return out


def plug_masks(mask: np.ndarray, count: int, seed: int):
    """``count`` masks, each with one vessel crossing the middle row closed by a solid disc of
    radius half its chord + 2 lu (wider than the vessel): [(mask, columns, row), ...]."""
    ny, nx = mask.shape
    row = ny // 2
    fluid = mask[row] != 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], fluid.astype(int), [0]])))
    runs = [np.arange(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    rng = np.random.default_rng(seed + 2)
    rows, columns = np.mgrid[0:ny, 0:nx]
    out = []
    for k in rng.permutation(len(runs))[:count]:
        run = runs[k]
        centre, radius = (run[0] + run[-1]) / 2, len(run) / 2 + 2
        new = mask.copy()
        new[(columns - centre) ** 2 + (rows - row) ** 2 <= radius**2] = 0
        out.append((new, run, row))
    return out


def run_variants(lbm, variants: dict, previous, new_mask, tight, rows: dict,
                 coarse_previous=None) -> None:
    """Solve ``new_mask`` with each variant (warm ones from ``previous``; "two-grid" ones from
    ``previous`` corrected by a coarse re-solve from ``coarse_previous``), print, collect."""
    from lbm.twogrid import coarse_settings, resolve_steady_batch_two_grid

    scale = np.abs(tight.velocity).max()
    for name, (warm, config) in variants.items():
        if warm == "two-grid":
            (result,), seconds = timed(
                lambda c=config: resolve_steady_batch_two_grid(
                    previous, coarse_previous, new_mask[None], c,
                    coarse_config=coarse_settings(c))[0])
        elif warm == "pressure":
            result, seconds = timed(lambda c=config: lbm.resolve_steady(
                previous, new_mask, c, start="pressure"))
        elif warm:
            result, seconds = timed(lambda c=config: lbm.resolve_steady(
                previous, new_mask, c, start="populations"))
        else:
            result, seconds = timed(lbm.solve_steady, new_mask, config)
        flux_error = abs(result.mean_flux / tight.mean_flux - 1)
        u_error = np.abs(result.velocity - tight.velocity).max() / scale
        rows.setdefault(name, []).append((seconds, result.steps, flux_error, u_error))
        print(f"  {name:<22} {result.steps:6d} steps {seconds:6.2f} s  flux error "
              f"{flux_error:.1e}  u error {u_error:.1e}  converged {result.converged}")


def summarise(rows: dict, title: str) -> None:
    """Medians and ranges over the configurations, ratios to the plain cold solve."""
    print(f"\n{title} (median, range over the configurations):")
    reference = "cold" if "cold" in rows else "cold + RRE"
    for name, values in rows.items():
        values = np.array(values)
        ratio_time = values[:, 0] / np.array(rows[reference])[:, 0]
        ratio_steps = values[:, 1] / np.array(rows[reference])[:, 1]
        print(f"  {name:<22} steps {spread(values[:, 1])}, time {spread(values[:, 0])} s; vs "
              f"{reference}: time {spread(ratio_time)}, steps {spread(ratio_steps)}; flux error "
              f"{spread(values[:, 2])}")
    if "cold + RRE" in rows and reference != "cold + RRE":
        ratio = np.array(rows["warm + RRE"])[:, 0] / np.array(rows["cold + RRE"])[:, 0]
        print(f"  warm + RRE vs cold + RRE (the warm start alone): time {spread(ratio)}")
    for two_grid, warm in (("two-grid", "warm"), ("two-grid + RRE", "warm + RRE"),
                           ("two-grid + RRE + cut flux", "warm + RRE + cut flux")):
        if two_grid in rows and warm in rows:
            a, b = np.array(rows[two_grid]), np.array(rows[warm])
            print(f"  {two_grid} vs {warm} (the coarse correction alone): time "
                  f"{spread(a[:, 0] / b[:, 0])}, fine steps {spread(a[:, 1] / b[:, 1])}")
    for pressure, other in (("pressure", "warm"), ("pressure", "cold"),
                            ("pressure + RRE", "warm + RRE"), ("pressure + RRE", "cold + RRE"),
                            ("pressure + RRE + cut flux", "warm + RRE + cut flux")):
        if pressure in rows and other in rows:
            a, b = np.array(rows[pressure]), np.array(rows[other])
            print(f"  {pressure} vs {other} (same rule): time {spread(a[:, 0] / b[:, 0])}, "
                  f"steps {spread(a[:, 1] / b[:, 1])}")


def timed(solve, *args):
    started = time.perf_counter()
    result = solve(*args)
    return result, time.perf_counter() - started


def spread(values) -> str:
    values = np.asarray(values, dtype=np.float64)
    return f"{np.median(values):.3g} (range {values.min():.3g}-{values.max():.3g})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--configs", type=int, default=4, help="robot configurations")
    parser.add_argument("--radii", type=float, nargs="+", default=[1.5, 2.25, 3.0],
                        help="disc radii in µm, one disc each per configuration")
    parser.add_argument("--move", type=float, nargs="*", default=[1.0, 2.5],
                        help="robot moves (lattice units) of the second scenario")
    parser.add_argument("--depth", type=int, default=16, help="RRE extrapolation depth")
    parser.add_argument("--flux-tol", type=float, default=1e-4, help="cut-flux tolerance")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=18)
    parser.add_argument("--skip-rules", action="store_true",
                        help="leave out the table of stopping rules at several tolerances")
    parser.add_argument("--skip-two-grid", action="store_true",
                        help="leave out the two-grid variants")
    parser.add_argument("--plugs", type=int, default=1,
                        help="configurations of the third scenario: one vessel closed by a plug")
    parser.add_argument("--quick", action="store_true",
                        help="two configurations, no plain cold/warm solves")
    args = parser.parse_args()

    from taichi_capillary.runtime import init_taichi

    init_taichi("cpu", threads=args.threads)
    import lbm
    from taichi_capillary import geometry
    from taichi_capillary.flow import DEFAULT_DEPTH_UM, um_to_lattice

    bed = geometry.resolve_geometry(None)
    mask, dx_um = bed.mask, bed.dx_um
    depth_lu = um_to_lattice(DEFAULT_DEPTH_UM, dx_um)
    base = lbm.SolverConfig(depth_lu=depth_lu, max_steps=60_000)
    rre = base.replace(extrapolation_depth=args.depth)
    flux_rule = rre.replace(stop_rule="cut_flux", flux_tolerance=args.flux_tol)
    configs = 2 if args.quick else args.configs
    print(f"default bed {mask.shape[1]}x{mask.shape[0]}, {int(mask.sum())} fluid cells, depth "
          f"friction h = {depth_lu:.1f} lu, f64, {args.threads} threads; robots of radius "
          f"{args.radii} µm = {[round(r / dx_um, 2) for r in args.radii]} lu")
    lbm.solve_steady(mask, base.replace(max_steps=200))  # compile outside the timings
    free, free_s = timed(lambda: lbm.solve_steady(mask, base, keep_populations=True))
    print(f"free flow from rest: {free.steps} steps, {free_s:.1f} s, mean flux "
          f"{free.mean_flux:.6e}")

    from lbm.twogrid import coarse_settings, coarsen_mask

    coarse_free, coarse_s = timed(lambda: lbm.solve_steady(
        coarsen_mask(mask), coarse_settings(base), keep_populations=True))
    print(f"coarse (2x) free flow from rest: {coarse_free.steps} steps, {coarse_s:.1f} s "
          "(once per bed, like the fine free flow)")
    variants = {"warm + RRE": (True, rre), "cold + RRE": (False, rre),
                "warm + RRE + cut flux": (True, flux_rule),
                "pressure + RRE": ("pressure", rre),
                "pressure + RRE + cut flux": ("pressure", flux_rule)}
    if not args.quick:
        variants = {"cold": (False, base), "warm": (True, base), "pressure": ("pressure", base),
                    **variants}
    moved_variants = dict(variants)
    if not args.skip_two_grid:
        variants.update({"two-grid": ("two-grid", base), "two-grid + RRE": ("two-grid", rre),
                         "two-grid + RRE + cut flux": ("two-grid", flux_rule)})
    entered, moved = {}, {}
    rule_cases = [(stepping, rule, t) for stepping, tolerances in
                  (("RRE", (1e-3, 1e-4, 1e-5)), ("plain", (1e-3, 1e-4)))
                  for t in tolerances for rule in ("cut_flux", "velocity_and_flux")
                  if not args.skip_rules]
    rule_rows = {case: [] for case in rule_cases}
    rng = np.random.default_rng(args.seed + 1)
    for k, (new_mask, discs) in enumerate(robot_masks(mask, args.radii, dx_um, configs,
                                                      args.seed)):
        tight = lbm.resolve_steady(free, new_mask, rre.replace(tolerance=1e-10),
                                   keep_populations=True, start="populations")
        print(f"configuration {k}: discs (j, i, r_lu) {discs}; {int(mask.sum() - new_mask.sum())}"
              f" cells blocked; leak rate Q/Q_free = {tight.mean_flux / free.mean_flux:.4f} "
              f"(tight: {tight.steps} steps)")
        run_variants(lbm, variants, free, new_mask, tight, entered, coarse_free)
        for (stepping, rule, t), found in rule_rows.items():
            config = (rre if stepping == "RRE" else base).replace(stop_rule=rule,
                                                                  flux_tolerance=t, tolerance=t)
            result = lbm.resolve_steady(free, new_mask, config, start="populations")
            found.append((result.steps, abs(result.mean_flux / tight.mean_flux - 1) / t))
        for shift in args.move:
            shifted = moved_mask(mask, discs, shift, rng)
            moved_tight = lbm.resolve_steady(tight, shifted, rre.replace(tolerance=1e-10),
                                             start="populations")
            print(f"  robots moved by {shift} lu ({int((shifted != new_mask).sum())} cells "
                  f"changed): leak rate changes by "
                  f"{moved_tight.mean_flux / tight.mean_flux - 1:+.2e}")
            run_variants(lbm, moved_variants, tight, shifted, moved_tight,
                         moved.setdefault(shift, {}))

    plugged = {}
    for k, (plug_mask, columns, row) in enumerate(plug_masks(mask, args.plugs, args.seed)):
        tight = lbm.resolve_steady(free, plug_mask, rre.replace(tolerance=1e-10),
                                   start="populations")
        vessel = tight.velocity[row, columns, 1].sum() / free.velocity[row, columns, 1].sum()
        print(f"plug {k}: vessel at row {row}, columns {columns[0]}-{columns[-1]} closed "
              f"({int(mask.sum() - plug_mask.sum())} cells); its flux / free {vessel:.1e}, "
              f"leak rate {tight.mean_flux / free.mean_flux:.4f}")
        run_variants(lbm, moved_variants, free, plug_mask, tight, plugged)

    summarise(entered, f"robots entering the free flow, {configs} configurations")
    for shift, rows in moved.items():
        summarise(rows, f"robots moved by {shift} lu from their converged flow")
    if plugged:
        summarise(plugged, f"one vessel closed by a plug, {args.plugs} configurations")
    if rule_rows:
        print("\nstopping rules on the warm re-solves of the first scenario: steps and flux "
              "error / tolerance, median (range)")
    for (stepping, rule, t), found in rule_rows.items():
        values = np.array(found, dtype=np.float64)
        print(f"  {stepping:<5} t = {t:.0e} {rule:<18} steps {spread(values[:, 0])}, error/t "
              f"{spread(values[:, 1])}")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
