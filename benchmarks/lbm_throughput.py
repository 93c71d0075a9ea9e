"""Throughput of the sparse Taichi D2Q9 solver against lbmpy on the default capillary bed.

Both solve the same problem in one run: the same mask (walls outside x, periodic in y), TRT with
Lambda = 3/16, Guo forcing g = 5e-6 along -y, nu = 0.2, pure 2-D (lbmpy has no depth friction),
the same precision and thread count. Printed for each: fluid-cell updates per second over
``--steps`` steps after warm-up, the time (and steps) to the steady state
(||u(t) - u(t-100)|| / ||u(t)|| < --tol, checked every 100 steps), and the ratio. Also printed:
the machine's copy bandwidth (NumPy copy of a 256 MB array, read + write bytes) and the fraction
of the memory-bound limit each solver reaches.

lbmpy (optional ``bench`` extra) generates C code for a dense grid: it updates every cell, wall
or fluid, so its fluid-cell rate is its cell rate times the fluid fraction. Its code generation
time is excluded. Its velocity getter reads the stored post-collision populations, which carry
the full force, so the comparison subtracts g once (checked by the field agreement printed).

Usage: python benchmarks/lbm_throughput.py [--precision f64] [--threads 2] [--steps 1000]

Measured 2026-12-14 on the 2-vCPU development VM (Xeon @ 2.6 GHz, shared with other jobs:
load average 2.5-4.2, so single timings are noisy), default bed 504 x 464, 38280 fluid cells:

    f64: ours 31.1 M fluid-cell updates/s, lbmpy 7.9 M/s: 3.95x; steady state (4900 vs 5000
         steps) 5.5 s vs 39.2 s: 7.2x; copy bandwidth 21.4 GB/s, memory-bound fraction
         25.5 % (ours) and 32.3 % (lbmpy); steady fields agree to 2.5e-5.
    f32: ours 29.8 M/s, lbmpy 10.5 M/s: 2.84x; steady state 4.2 s vs 15.8 s: 3.8x; copy
         bandwidth 26.2 GB/s, memory-bound fraction 11.8 % and 17.6 %.
    f64, after the kernel's per-cell terms were shared (load 2.8): ours 31.6 M/s, lbmpy
         5.1 M/s: 6.2x; steady state 6.2 s vs 41.8 s: 6.8x; 25.1 GB/s; 22.2 % and 17.8 %.

lbmpy's rate varied between runs (5.1-10.5 M/s) with the other jobs on the machine; ours was
steadier (29.8-31.6 M/s). Our kernel is compute-bound (a gather-only pass runs at ~90 M/s on
one thread), which is why its memory-bound fraction is low.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def copy_bandwidth_gb_s(megabytes: int = 256, repeats: int = 5) -> float:
    """Best NumPy copy bandwidth in GB/s, counting bytes read plus bytes written."""
    source = np.ones(megabytes * 2**20 // 8)
    target = np.empty_like(source)
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        np.copyto(target, source)
        best = min(best, time.perf_counter() - started)
    return 2 * source.nbytes / best / 1e9


def load_mask(spec: str) -> tuple[np.ndarray, str]:
    from taichi_capillary import geometry

    if hasattr(geometry, "resolve_geometry"):
        resolved = geometry.resolve_geometry(None if spec == "default" else spec)
        return resolved.mask, resolved.name
    if spec == "default":
        raise SystemExit("the built-in bed (geometry.resolve_geometry) is missing; pass an image")
    from PIL import Image

    image = np.array(Image.open(spec).convert("L")) > 127
    return np.ascontiguousarray(image[::-1]).astype(np.uint8), spec


def taichi_solver(mask, precision, tolerance, max_steps):
    """(advance(steps) that synchronises, steady-state solve) for our solver."""
    import lbm

    config = lbm.SolverConfig(precision=precision, tolerance=tolerance, max_steps=max_steps)
    lattice = lbm.BatchedLattice(mask, config)
    lattice.advance(4)  # compile
    lattice.cell_fields()

    def advance(steps: int) -> None:
        lattice.advance(steps)
        lattice.cell_fields()  # copies to the host, so the timing includes all work

    def steady() -> dict:
        started = time.perf_counter()
        result = lbm.solve_steady(mask, config)
        return {"steady_s": time.perf_counter() - started, "steady_steps": result.steps,
                "converged": result.converged, "velocity": result.velocity}

    return advance, steady


def build_lbmpy(mask, precision, threads):
    from lbmpy import ForceModel, LBMConfig, LBStencil, Method, Stencil
    from lbmpy.boundaries import NoSlip
    from lbmpy.lbstep import LatticeBoltzmannStep
    from pystencils import CreateKernelConfig, Target

    ny, nx = mask.shape
    omega = 1.0 / (3 * 0.2 + 0.5)
    lbm_config = LBMConfig(stencil=LBStencil(Stencil.D2Q9), method=Method.TRT,
                           relaxation_rate=omega,  # second rate from the magic number 3/16
                           force_model=ForceModel.GUO, force=(0.0, -5e-6), compressible=True,
                           zero_centered=True)
    kernel_config = CreateKernelConfig(target=Target.CPU,
                                       default_dtype="float64" if precision == "f64" else "float32")
    kernel_config.cpu.openmp.enable = True
    kernel_config.cpu.openmp.num_threads = threads
    padded = nx + 2  # one wall column on each side: walls outside x, as in our solver
    step = LatticeBoltzmannStep(domain_size=(padded, ny), periodicity=(False, True),
                                lbm_config=lbm_config, config=kernel_config)
    solid = np.ones((padded, ny), dtype=bool)
    solid[1:-1] = mask.T == 0

    def is_wall(x, y):
        return solid[np.clip(x.astype(int), 0, padded - 1), np.clip(y.astype(int), 0, ny - 1)]

    step.boundary_handling.set_boundary(NoSlip(), mask_callback=is_wall)
    return step


def lbmpy_velocity(step) -> np.ndarray:
    """[ny, nx, 2] velocity of the streamed state (the getter's post-collision value minus g)."""
    velocity = np.array(step.velocity[1:-1, :, :]).transpose(1, 0, 2).astype(np.float64)
    velocity[..., 1] += 5e-6
    return velocity


def lbmpy_solver(mask, precision, threads, tolerance, max_steps):
    """(advance(steps), steady-state solve, code-generation seconds) for lbmpy."""
    started = time.perf_counter()
    step = build_lbmpy(mask, precision, threads)
    loop = step.get_time_loop()  # built once; each run ends with the velocity getter
    loop.run(2)
    setup_s = time.perf_counter() - started

    def steady() -> dict:
        fresh = build_lbmpy(mask, precision, threads)
        fresh_loop = fresh.get_time_loop()
        fluid = mask != 0
        started = time.perf_counter()
        old = lbmpy_velocity(fresh)[fluid]
        taken, converged = 0, False
        while taken < max_steps:
            fresh_loop.run(100)
            taken += 100
            new = lbmpy_velocity(fresh)[fluid]
            residual = np.linalg.norm(new - old) / np.linalg.norm(new)
            old = new
            if residual < tolerance:
                converged = True
                break
        return {"steady_s": time.perf_counter() - started, "steady_steps": taken,
                "converged": converged, "velocity": lbmpy_velocity(fresh)}

    return loop.run, steady, setup_s


def best_times(advancers: dict, steps: int, rounds: int) -> dict:
    """Best wall time of ``steps`` steps per solver, the solvers taking turns each round."""
    best = {name: float("inf") for name in advancers}
    for _ in range(rounds):
        for name, advance in advancers.items():
            started = time.perf_counter()
            advance(steps)
            best[name] = min(best[name], time.perf_counter() - started)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--geometry", default="default", help="'default' or an image path")
    parser.add_argument("--precision", choices=["f32", "f64"], default="f64")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads for both solvers")
    parser.add_argument("--steps", type=int, default=1000, help="steps per throughput timing")
    parser.add_argument("--rounds", type=int, default=5,
                        help="timing rounds, the solvers taking turns; the best counts")
    parser.add_argument("--tol", type=float, default=1e-6, help="steady-state tolerance")
    parser.add_argument("--max-steps", type=int, default=40_000, help="steady-state step cap")
    args = parser.parse_args()

    from taichi_capillary.runtime import init_taichi

    init_taichi("cpu", threads=args.threads)
    mask, name = load_mask(args.geometry)
    fluid_cells = int(mask.sum())
    bandwidth = copy_bandwidth_gb_s()
    value_bytes = 8 if args.precision == "f64" else 4
    print(f"geometry {name}: {mask.shape[1]}x{mask.shape[0]}, {fluid_cells} fluid cells "
          f"({fluid_cells / mask.size:.3f}); {args.precision}, {args.threads} threads")
    print(f"copy bandwidth: {bandwidth:.1f} GB/s (read + write)")

    advancers, steadies = {}, {}
    advancers["ours"], steadies["ours"] = taichi_solver(mask, args.precision, args.tol,
                                                        args.max_steps)
    setup_s = None
    try:
        advancers["lbmpy"], steadies["lbmpy"], setup_s = lbmpy_solver(
            mask, args.precision, args.threads, args.tol, args.max_steps)
    except ImportError as error:
        print(f"lbmpy not available ({error}); install the 'bench' extra to compare")
    best = best_times(advancers, args.steps, args.rounds)
    results = {name: {"rate": fluid_cells * args.steps / best[name], **steady()}
               for name, steady in steadies.items()}
    # bytes per fluid-cell update: ours reads and writes 9 populations and reads 8 int32
    # gather indices; lbmpy streams every cell of the dense grid (9 read + 9 written per cell)
    traffic = {"ours": 2 * 9 * value_bytes + 8 * 4,
               "lbmpy": 2 * 9 * value_bytes * mask.size / fluid_cells}
    labels = {"ours": "taichi-capillary lbm (sparse)", "lbmpy": "lbmpy 2.0 (dense, generated C)"}
    print(f"{'solver':<31}{'fluid-cell updates/s':>21}{'steady (s)':>11}{'steps':>7}"
          f"{'at best rate (s)':>17}{'of memory bound':>16}")
    for name, result in results.items():
        flag = "" if result["converged"] else " (cap)"
        compute_s = result["steady_steps"] * fluid_cells / result["rate"]
        fraction = result["rate"] * traffic[name] / 1e9 / bandwidth
        print(f"{labels[name]:<31}{result['rate'] / 1e6:>17.2f} M/s{result['steady_s']:>11.1f}"
              f"{result['steady_steps']:>7}{flag}{compute_s:>17.1f}{fraction:>16.1%}")
    if "lbmpy" in results:
        ours, theirs = results["ours"], results["lbmpy"]
        print(f"ratio ours/lbmpy: {ours['rate'] / theirs['rate']:.2f}x fluid-cell updates/s, "
              f"{theirs['steady_s'] / ours['steady_s']:.2f}x faster to the steady state "
              f"(lbmpy code generation {setup_s:.1f} s, excluded)")
        fluid = mask != 0
        scale = np.abs(ours["velocity"][fluid]).max()
        agreement = np.abs(ours["velocity"][fluid] - theirs["velocity"][fluid]).max() / scale
        print(f"steady fields agree to {agreement:.1e} (max |u_ours - u_lbmpy| / max |u|)")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
