"""Batched masks: B perturbed masks of the default bed in one lattice against B separate ones.

Each of the B masks is the default bed with ``--robots`` solid discs (radius ``--radius`` µm,
centres drawn with a fixed seed among fluid cells at least a radius from the walls). For
B = ``--batches`` the throughput of one ``BatchedLattice`` holding all B masks (one launch per
8 steps for the whole batch) is compared with B separate lattices advanced one after the other
(a launch per lattice), both over ``--steps`` steps, with the default flow's depth friction,
f64. The two ways take turns for ``--rounds`` rounds; printed are the fluid-cell updates per
second (median, range) and the per-round ratio batched / separate. Memory: the Taichi fields
(two population buffers + the int32 pull table, at the pooled capacity) plus the per-cell
buffers, for the batch and for one separate lattice, and the host memory RRE would add per
extrapolation depth (one float64 copy of the populations per kept state).

``--steady B`` also re-solves B masks warm from the free flow to the steady state in one batch
(``lbm.resolve_steady_batch``) and one by one (``lbm.resolve_steady``), RRE depth 8, cut-flux
rule 1e-4, and prints both times.

Usage: python benchmarks/lbm_batch.py [--batches 1 8 32] [--steps 200] [--rounds 5]
       [--threads 2] [--steady 8]

Measured 2026-12-16 (2 threads, load 1-2): ratio batched / separate 1.01 (B = 1), 1.28 (B = 8,
range 0.81-2.16), 1.29 (B = 32, range 1.09-2.31); batched 69.7, 79.3, 88.0 M/s; device memory
8.6, 69.0, 276.0 MiB. Steady re-solves of 8 masks: batched 18.2 s (all run 4000 steps, the
slowest mask's count) against 16.2 s one by one (26100 steps in all): on the CPU a batch
gains the launch overhead and loses the steps of its slowest member.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--robots", type=int, default=3)
    parser.add_argument("--radius", type=float, default=2.25, help="disc radius in µm")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steady", type=int, default=0,
                        help="also re-solve this many masks to the steady state, batched and "
                             "one by one (0: skip)")
    args = parser.parse_args()

    from taichi_capillary.runtime import init_taichi

    init_taichi("cpu", threads=args.threads)
    from lbm_resolve import robot_masks

    import lbm
    from taichi_capillary import geometry
    from taichi_capillary.flow import DEFAULT_DEPTH_UM, um_to_lattice

    bed = geometry.resolve_geometry(None)
    config = lbm.SolverConfig(depth_lu=um_to_lattice(DEFAULT_DEPTH_UM, bed.dx_um))
    largest = max(args.batches + [args.steady])
    masks = np.stack([m for m, _ in robot_masks(bed.mask, [args.radius] * args.robots,
                                                bed.dx_um, largest, seed=32)])
    print(f"default bed {bed.mask.shape[1]}x{bed.mask.shape[0]}, masks with {args.robots} "
          f"discs of {args.radius} µm; f64, depth friction, {args.threads} threads; "
          f"{args.rounds} alternating rounds of {args.steps} steps")
    for batch_size in args.batches:
        chosen = masks[:batch_size]
        cells = int(chosen.sum())
        together = lbm.BatchedLattice(chosen, config)
        separate = [lbm.BatchedLattice(m, config) for m in chosen]
        together.advance(16)
        for lattice in separate:
            lattice.advance(16)
        rates = {"batched": [], "separate": []}
        for _ in range(args.rounds):
            started = time.perf_counter()
            together.advance(args.steps)
            together.measure()
            rates["batched"].append(cells * args.steps / (time.perf_counter() - started))
            started = time.perf_counter()
            for lattice in separate:
                lattice.advance(args.steps)
                lattice.measure()
            rates["separate"].append(cells * args.steps / (time.perf_counter() - started))
        batched, apart = np.array(rates["batched"]), np.array(rates["separate"])
        ratio = batched / apart
        state_bytes = 9 * cells * 8
        print(f"B = {batch_size:3d}: {cells} fluid cells; batched {np.median(batched) / 1e6:.1f}"
              f" M/s ({batched.min() / 1e6:.1f}-{batched.max() / 1e6:.1f}), separate "
              f"{np.median(apart) / 1e6:.1f} M/s ({apart.min() / 1e6:.1f}-"
              f"{apart.max() / 1e6:.1f}); ratio {np.median(ratio):.2f} ({ratio.min():.2f}-"
              f"{ratio.max():.2f})")
        print(f"         device memory: batch {together.nbytes / 2**20:.1f} MiB, one separate "
              f"lattice {separate[0].nbytes / 2**20:.1f} MiB (all {batch_size}: "
              f"{sum(s.nbytes for s in separate) / 2**20:.1f} MiB); RRE adds "
              f"{state_bytes / 2**20:.1f} MiB of host memory per kept state")
        together.close()
        for lattice in separate:
            lattice.close()

    if args.steady:
        chosen = masks[:args.steady]
        resolve = config.replace(extrapolation_depth=8, stop_rule="cut_flux", flux_tolerance=1e-4)
        free = lbm.solve_steady(bed.mask, config, keep_populations=True)
        started = time.perf_counter()
        batched = lbm.resolve_steady_batch(free, chosen, resolve)
        batched_s = time.perf_counter() - started
        started = time.perf_counter()
        alone = [lbm.resolve_steady(free, m, resolve) for m in chosen]
        alone_s = time.perf_counter() - started
        print(f"steady re-solves of {args.steady} masks: batched {batched_s:.1f} s "
              f"({batched[0].steps} steps for all), one by one {alone_s:.1f} s "
              f"(steps {[r.steps for r in alone]}); leak rates "
              f"{[round(r.mean_flux / free.mean_flux, 4) for r in batched]}")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
