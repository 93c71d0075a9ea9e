"""Which time step integrates the bonded plugs of the unblocking study correctly.

A plug of blockage particles (76.94 kT Lennard-Jones bonds) resting on a slit, pressed by
robots swimming into it (``taichi_capillary.applications.pressed_plug``), integrated at each dt:
the engine's displacement caps per particle-step (a capped step is not the model's
Euler-Maruyama step), the mean bond energy per particle and the mean bonded-neighbour distance
over the second half of the run, each printed beside the finest dt's value measured in the
same run (the reference: both must converge as dt -> 0), for a few seeds.

    python benchmarks/unblocking_timestep.py
    python benchmarks/unblocking_timestep.py --robots 1 --speed 0   # an unpressed plug
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    from taichi_capillary.applications.pressed_plug import PressedPlugConfig, pressed_plug
    from taichi_capillary.runtime import init_taichi

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dts-ms", default="2,1,0.5,0.25,0.125",
                        help="time steps in ms, comma-separated (the last one is the reference)")
    parser.add_argument("--robots", type=int, default=12, help="robots pressing the plug")
    parser.add_argument("--speed", type=float, default=2.5, help="their speed, bl/s")
    parser.add_argument("--seconds", type=float, default=4.0, help="simulated time")
    parser.add_argument("--seeds", type=int, default=2, help="seeds per dt")
    args = parser.parse_args(argv)
    init_taichi("cpu", threads=1)
    dts = [float(v) * 1e-3 for v in args.dts_ms.split(",")]
    rows = []
    for dt in dts:
        runs = [pressed_plug(PressedPlugConfig(
            dt_s=dt, duration_s=args.seconds, n_robots=args.robots,
            speed_bl_per_s=args.speed, height_um=max(47.6, 20.0 + 3.8 * args.robots),
            seed=seed, samples=80)) for seed in range(args.seeds)]
        rows.append({key: float(np.mean([run[key] for run in runs])) for key in
                     ("caps_per_particle_step", "bond_energy_kt_per_particle",
                      "bond_distance_um")})
    reference = rows[-1]
    print(f"plug pressed by {args.robots} robot(s) at {args.speed:g} bl/s, {args.seconds:g} s, "
          f"{args.seeds} seed(s); reference dt = {dts[-1] * 1e3:g} ms")
    print(f"{'dt (ms)':>8} {'caps/step':>10} {'bond E (kT)':>12} {'E/E_ref':>8} "
          f"{'r_bond (um)':>12} {'r/r_ref':>8}")
    for dt, row in zip(dts, rows, strict=True):
        energy, distance = row["bond_energy_kt_per_particle"], row["bond_distance_um"]
        print(f"{dt * 1e3:8.3g} {row['caps_per_particle_step']:10.4f} {energy:12.2f} "
              f"{energy / reference['bond_energy_kt_per_particle']:8.3f} {distance:12.4f} "
              f"{distance / reference['bond_distance_um']:8.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
