"""Throughput of the sparse Taichi D2Q9 solver against lbmpy on the default capillary bed.

Both solve the same problem in one run: the same mask (walls outside x, periodic in y), TRT with
Lambda = 3/16, Guo forcing g = 5e-6 along -y, nu = 0.2, pure 2-D (lbmpy has no depth friction),
the same precision and thread count. The two solvers take turns: each of ``--rounds`` rounds
times ``--steps`` steps of ours, then of lbmpy, so both see the same phases of a shared host.
Printed: each solver's fluid-cell updates per second (median and range over the rounds), the
ratio ours/lbmpy per round (median, quartiles and range), the same with depth friction for ours
(the study's default flow; lbmpy cannot run it, so its pure 2-D rate of the same round is the
reference), the time (and steps) to the steady state of each
(||u(t) - u(t-100)|| / ||u(t)|| < --tol, checked every 100 steps), the machine's copy bandwidth
(NumPy copy of a 256 MB array, read + write bytes) and the fraction of the memory-bound limit
each solver reaches.

lbmpy's OpenMP threads wait passively (``OMP_WAIT_POLICY=PASSIVE`` unless the environment sets
it; ``--omp-wait-policy``): with the default spinning policy, on a host shared with other jobs,
lbmpy's two threads lose whole time slices at every barrier (measured 5-12 M/s at load 4, against
27 M/s passive, which is its memory-bound rate). Taichi does not use OpenMP.

lbmpy (optional ``bench`` extra) generates C code for a dense grid: it updates every cell, wall
or fluid, so its fluid-cell rate is its cell rate times the fluid fraction. Its code generation
time is excluded. Its velocity getter reads the stored post-collision populations, which carry
the full force, so the comparison subtracts g once (checked by the field agreement printed).

Usage: python benchmarks/lbm_throughput.py [--precision f64] [--threads 2] [--steps 400]
       [--rounds 15] [--no-steady] [--omp-wait-policy PASSIVE]

Measured 2026-12-16 on the 2-vCPU development VM (shared with other jobs), default bed
504 x 464, 38280 fluid cells, f64, 15 rounds of 400 steps:

    2 threads, load 1.7: ours 83.9 M/s (range 57.8-91.5), lbmpy 38.6 M/s (31.4-43.3); ratio per
        round 2.08 (quartiles 1.71-2.28, range 1.50-2.91); with depth friction 2.20; steady
        state 3.3 s vs 7.7 s (4900 vs 5000 steps), fields agree to 1.7e-5.
    2 threads, load 3.6: ours 59.8, lbmpy 27.4 M/s; ratio 2.18 (quartiles 2.17-2.20).
    1 thread, load 3.5: ours 56.7, lbmpy 26.0 M/s; ratio 2.16 (quartiles 2.13-2.21).

Against the kernel before issue 18 (two steps per launch, per-direction TRT, ndarrays), measured
with the same alternation: 1.42x (1 thread) and 1.53x (2 threads) pure 2-D, 1.44x and 1.56x
with depth friction.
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


def taichi_solver(mask, precision, tolerance, max_steps, depth_lu=None):
    """(advance(steps) that synchronises, steady-state solve) for our solver."""
    import lbm

    config = lbm.SolverConfig(precision=precision, tolerance=tolerance, max_steps=max_steps,
                              depth_lu=depth_lu)
    lattice = lbm.BatchedLattice(mask, config)
    lattice.advance(16)  # compile
    lattice.measure()

    def advance(steps: int) -> None:
        lattice.advance(steps)
        lattice.measure()  # brings per-row sums to the host, so the timing includes all work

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


def alternating_rates(advancers: dict, steps: int, rounds: int, cells: dict) -> dict:
    """Fluid-cell updates per second of each solver in each round, the solvers taking turns."""
    rates = {name: [] for name in advancers}
    for _ in range(rounds):
        for name, advance in advancers.items():
            started = time.perf_counter()
            advance(steps)
            rates[name].append(cells[name] * steps / (time.perf_counter() - started))
    return {name: np.array(values) for name, values in rates.items()}


def spread(values: np.ndarray) -> str:
    """'median (quartiles q1-q3, range lo-hi)' of a sample."""
    q1, median, q3 = np.percentile(values, [25, 50, 75])
    return (f"{median:.2f} (quartiles {q1:.2f}-{q3:.2f}, range {values.min():.2f}-"
            f"{values.max():.2f}, n = {values.size})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--geometry", default="default", help="'default' or an image path")
    parser.add_argument("--precision", choices=["f32", "f64"], default="f64")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads for both solvers")
    parser.add_argument("--steps", type=int, default=400, help="steps per timing")
    parser.add_argument("--rounds", type=int, default=15,
                        help="timing rounds, the solvers taking turns; medians are reported")
    parser.add_argument("--tol", type=float, default=1e-6, help="steady-state tolerance")
    parser.add_argument("--max-steps", type=int, default=40_000, help="steady-state step cap")
    parser.add_argument("--no-steady", action="store_true", help="skip the steady-state solves")
    parser.add_argument("--omp-wait-policy", default=os.environ.get("OMP_WAIT_POLICY", "PASSIVE"),
                        choices=["PASSIVE", "ACTIVE"], help="OpenMP wait policy for lbmpy")
    args = parser.parse_args()
    os.environ["OMP_WAIT_POLICY"] = args.omp_wait_policy  # before lbmpy loads its OpenMP code

    from taichi_capillary.runtime import init_taichi

    init_taichi("cpu", threads=args.threads)
    mask, name = load_mask(args.geometry)
    fluid_cells = int(mask.sum())
    bandwidth = copy_bandwidth_gb_s()
    value_bytes = 8 if args.precision == "f64" else 4
    print(f"geometry {name}: {mask.shape[1]}x{mask.shape[0]}, {fluid_cells} fluid cells "
          f"({fluid_cells / mask.size:.3f}); {args.precision}, {args.threads} threads, "
          f"OMP_WAIT_POLICY={args.omp_wait_policy}")
    print(f"copy bandwidth: {bandwidth:.1f} GB/s (read + write)")

    advancers, steadies = {}, {}
    advancers["ours"], steadies["ours"] = taichi_solver(mask, args.precision, args.tol,
                                                        args.max_steps)
    advancers["ours, depth friction"], _ = taichi_solver(mask, args.precision, args.tol,
                                                         args.max_steps, depth_lu=20.0)
    setup_s = None
    try:
        advancers["lbmpy"], steadies["lbmpy"], setup_s = lbmpy_solver(
            mask, args.precision, args.threads, args.tol, args.max_steps)
    except ImportError as error:
        print(f"lbmpy not available ({error}); install the 'bench' extra to compare")
    cells = {name: fluid_cells for name in advancers}
    rates = alternating_rates(advancers, args.steps, args.rounds, cells)
    # bytes per fluid-cell update: ours reads and writes 9 populations and reads 8 int32
    # gather indices; lbmpy streams every cell of the dense grid (9 read + 9 written per cell)
    traffic = {"ours": 2 * 9 * value_bytes + 8 * 4,
               "ours, depth friction": 2 * 9 * value_bytes + 8 * 4,
               "lbmpy": 2 * 9 * value_bytes * mask.size / fluid_cells}
    print(f"fluid-cell updates per second, {args.rounds} alternating rounds of {args.steps} "
          "steps (M/s):")
    for name, values in rates.items():
        fraction = np.median(values) * traffic[name] / 1e9 / bandwidth
        print(f"  {name:<22} {spread(values / 1e6)}; {fraction:.1%} of the memory bound")
    if "lbmpy" in rates:
        print(f"ratio ours/lbmpy per round: {spread(rates['ours'] / rates['lbmpy'])}")
        print("ratio ours with depth friction / lbmpy pure 2-D per round: "
              f"{spread(rates['ours, depth friction'] / rates['lbmpy'])}")
    if not args.no_steady:
        results = {name: steady() for name, steady in steadies.items()}
        for name, result in results.items():
            flag = "" if result["converged"] else " (cap)"
            print(f"steady state, {name}: {result['steady_s']:.1f} s, "
                  f"{result['steady_steps']} steps{flag}")
        if "lbmpy" in results:
            ours, theirs = results["ours"], results["lbmpy"]
            print(f"{theirs['steady_s'] / ours['steady_s']:.2f}x faster to the steady state "
                  f"(lbmpy code generation {setup_s:.1f} s, excluded)")
            fluid = mask != 0
            scale = np.abs(ours["velocity"][fluid]).max()
            agreement = np.abs(ours["velocity"][fluid] - theirs["velocity"][fluid]).max() / scale
            print(f"steady fields agree to {agreement:.1e} (max |u_ours - u_lbmpy| / max |u|)")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
