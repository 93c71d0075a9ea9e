"""Leak-rate re-solves from the two warm starts of ``lbm.resolve_steady_batch``, alternating.

The leak rates of ``applications.leak.LeakSolver`` re-solve the default bed's flow with robots
as solid discs. This compares its two warm starts on the same configurations, in alternating
rounds of one run (the machine's load changes between rounds, not between the two starts of a
round): "populations" (the free populations transferred to the new mask) and "pressure" (plus
the Darcy-network pressure change and its corrections, ``lbm.pressure_start``; the default).
Configurations: ``--robots`` robots of ``--radius-um`` at random fluid positions at least a radius
from the walls (seeded), ``--configs`` of them, solved as one batch. Printed per round: steps,
wall time, and the largest difference of the total leak between the two starts; then the median
time ratio pressure / populations over the rounds.

    python benchmarks/leak_start.py [--configs 4] [--robots 6] [--radius-um 1.8] [--rounds 3]
                                    [--threads 2]

Measured 2026-12-16 (defaults, 2 threads, load 1.3): 1,700 against 3,700 steps; time pressure /
populations 0.50, 0.63, 0.61 (median 0.61); the leaks of the two starts agree to 1.2e-5 (the
flux tolerance is 1e-4).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def configurations(geometry, count: int, robots: int, radius_um: float, seed: int):
    from scipy import ndimage

    fluid = geometry.mask > 0
    ny = fluid.shape[0]
    tiled = np.concatenate([fluid, fluid, fluid])
    distance = ndimage.distance_transform_edt(tiled)[ny:2 * ny] * geometry.dx_um
    rows, columns = np.nonzero(distance > radius_um + geometry.dx_um)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        pick = rng.choice(len(rows), robots, replace=False)
        centres = np.column_stack([(columns[pick] + 0.5) * geometry.dx_um,
                                   (rows[pick] + 0.5) * geometry.dx_um])
        out.append((centres, np.full(robots, radius_um)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", type=int, default=4)
    parser.add_argument("--robots", type=int, default=6)
    parser.add_argument("--radius-um", type=float, default=1.8)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from taichi_capillary.applications.leak import LeakConfig, LeakSolver
    from taichi_capillary.flow import DEFAULT_DEPTH_UM, FlowConfig, um_to_lattice
    from taichi_capillary.geometry import resolve_geometry
    from taichi_capillary.runtime import init_taichi

    init_taichi("cpu", threads=args.threads)
    geometry = resolve_geometry(None)
    settings = FlowConfig()
    depth_lu = um_to_lattice(DEFAULT_DEPTH_UM, geometry.dx_um)
    solvers = {}
    for start in ("populations", "pressure"):
        config = dataclasses.replace(LeakConfig(), start=start, batch_size=args.configs)
        solvers[start] = LeakSolver(geometry.mask, geometry.dx_um, settings.viscosity_lu,
                                    settings.force_lu, depth_lu, "f64", config)
    cases = configurations(geometry, args.configs, args.robots, args.radius_um, args.seed)
    for solver in solvers.values():  # compile and warm caches
        solver.leak(cases[:1])
    ratios = []
    for round_ in range(args.rounds):
        timing, totals = {}, {}
        for start in (("populations", "pressure") if round_ % 2 == 0
                      else ("pressure", "populations")):
            tic = time.perf_counter()
            results = solvers[start].leak(cases)
            timing[start] = time.perf_counter() - tic
            totals[start] = np.array([r.total for r in results])
            steps = max(r.steps for r in results)
            print(f"round {round_} {start:12s} {steps:6d} steps {timing[start]:7.2f} s "
                  f"leak {np.round(totals[start], 4).tolist()}", flush=True)
        ratios.append(timing["pressure"] / timing["populations"])
        print(f"round {round_}: time pressure / populations {ratios[-1]:.2f}, largest leak "
              f"difference {np.abs(totals['pressure'] - totals['populations']).max():.1e} "
              f"(flux tolerance {LeakConfig().flux_tolerance:g})", flush=True)
    print(f"median time ratio pressure / populations over {args.rounds} rounds: "
          f"{np.median(ratios):.2f} (range {min(ratios):.2f}-{max(ratios):.2f}); load "
          f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
