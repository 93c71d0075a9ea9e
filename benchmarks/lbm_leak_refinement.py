"""Leak rates on the lattice of a flow and on the same bed refined 2x (accuracy, not speed).

The robots of one deployment (``capillary deploy ... --out DIR``, its last frame) are rasterised
on the flow's lattice and on a lattice with half the cell size (mask upscaled 2x, the same
discs in µm, depth in µm kept, so depth_lu doubles), and the leak (``applications.leak``) is
compared: the first ``--counts`` robots of the first stored system, and all robots of every
stored system.

Measured 2026-12-16 on the default bed (0.397 -> 0.198 µm per cell, a = 1.8 µm robots of a
20-robot run-and-rotate deployment with four sources at y = 90 µm, cut at 90 µm; cut-flux rule
1e-4): total leak 0.8878 / 0.8877 (5 robots), 0.6456 / 0.6456 (10), 0.0219 / 0.0111 (20),
0.1839 / 0.1790 (20, second system); per vessel the largest changes were 0.006, 0.015, 0.048
(0.098 -> 0.050, a vessel nearly closed) and 0.018. Leaks of a few per cent are set by gaps one
or two cells wide and halve on refinement; larger leaks change by <= 0.02.

Usage: python benchmarks/lbm_leak_refinement.py --flow flow.h5 --deploy DIR [--counts 5 10]
       [--threads 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flow", required=True, help="flow.h5 of the bed")
    parser.add_argument("--deploy", required=True, help="a 'capillary deploy' output folder")
    parser.add_argument("--counts", type=int, nargs="*", default=[5, 10],
                        help="robot subsets of the first system")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    from taichi_capillary.runtime import init_taichi

    init_taichi("cpu", threads=args.threads)
    from taichi_capillary.applications.leak import (
        LeakConfig,
        LeakSolver,
        configurations_from_deployment,
    )
    from taichi_capillary.flow import load_flow

    flow = load_flow(args.flow)
    configurations, labels, _ = configurations_from_deployment(args.deploy)
    centres, radii = configurations[0]
    chosen = [(centres[:n], radii[:n]) for n in args.counts] + configurations
    names = [f"first {n} robots of {labels[0]}" for n in args.counts] + labels
    leaks = {}
    for factor in (1, 2):
        dx = flow.dx_um / factor
        started = time.perf_counter()
        solver = LeakSolver(np.kron(flow.mask, np.ones((factor, factor), np.uint8)), dx,
                            flow.viscosity_lu, flow.force_lu,
                            None if flow.depth_lu is None else flow.depth_lu * factor,
                            "f64", LeakConfig())
        leaks[factor] = solver.leak(chosen)
        print(f"dx = {dx:.4f} um: {time.perf_counter() - started:.0f} s")
    for name, coarse, fine in zip(names, leaks[1], leaks[2], strict=True):
        change = max(abs(a - b) for a, b in zip(coarse.branches, fine.branches, strict=True))
        print(f"{name}: total {coarse.total:.4f} -> {fine.total:.4f}; largest vessel change "
              f"{change:.3f} ({[round(v, 3) for v in coarse.branches]} -> "
              f"{[round(v, 3) for v in fine.branches]})")


if __name__ == "__main__":
    main()
