"""``capillary peclet``: translational, rotational and chemical Péclet numbers as a table."""

from __future__ import annotations

import argparse
from pathlib import Path

from taichi_capillary.commands._common import formatter
from taichi_capillary.constants import BODY_TEMPERATURE_K, GLUCOSE_DIFFUSIVITY_M2_S


def _numbers(values: list[str], name: str) -> list[float]:
    """Floats from arguments that may also be comma-separated ('1.4 1.8' or '1.4,1.8')."""
    numbers = []
    for value in values:
        for part in value.split(","):
            if not part.strip():
                continue
            try:
                number = float(part)
            except ValueError:
                raise ValueError(f"{name} expects numbers, not {part!r}") from None
            if number <= 0:
                raise ValueError(f"{name} values must be positive, got {number}")
            numbers.append(number)
    if not numbers:
        raise ValueError(f"{name} needs at least one value")
    return numbers


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "peclet",
        help="print Péclet numbers for robot radii and speeds in water and plasma",
        description=(
            "Print Pe_t = v·2a/D_t and Pe_r = v/(2a·D_r) with v = n·2a, D_t = kT/(6π μ a), "
            "D_r = kT/(8π μ a³), kT = k_B·T, for water (0.89 mPa·s) and plasma (1.2 mPa·s), and "
            "the speeds (body lengths/s) at which each equals 1. With --flow, also the chemical "
            "Pe_c = u·w/D (D = 7.7e-10 m²/s) for the flow's mean and peak speed, taking the mean "
            "flow speed as --flow-fraction of the swim speed and w as the network's hydraulic "
            "width 2·area/wall length."
        ),
        formatter_class=formatter(),
    )
    parser.add_argument("--radius-um", nargs="+", required=True,
                        help="robot radii a in µm (several values or a comma list)")
    parser.add_argument("--speed-bl", nargs="+", required=True,
                        help="swim speeds n in body lengths (2a) per second")
    parser.add_argument("--temperature-k", type=float, default=BODY_TEMPERATURE_K,
                        help="temperature in K")
    parser.add_argument("--flow", type=Path, default=None,
                        help="flow.h5 for the chemical Péclet number of the flow")
    parser.add_argument("--flow-fraction", type=float, default=0.1,
                        help="mean flow speed as a fraction of the swim speed, as in the paper")
    parser.add_argument("--diffusivity-m2-s", type=float, default=GLUCOSE_DIFFUSIVITY_M2_S,
                        help="diffusivity of the chemical in m²/s")
    parser.set_defaults(func=run_peclet)


def run_peclet(args: argparse.Namespace) -> int:
    from taichi_capillary.peclet import (
        MEDIA_PA_S,
        PecletConfig,
        chemical_peclet,
        hydraulic_width_um,
        peclet_boundary_speeds,
        peclet_table,
    )

    radii = _numbers(args.radius_um, "--radius-um")
    speeds = _numbers(args.speed_bl, "--speed-bl")
    config = PecletConfig(temperature_k=args.temperature_k,
                          chemical_diffusivity_m2_s=args.diffusivity_m2_s,
                          flow_fraction_of_swim_speed=args.flow_fraction)
    width_um = peak_to_mean = None
    if args.flow is not None:
        from taichi_capillary.flow import load_flow

        flow = load_flow(args.flow)
        width_um = hydraulic_width_um(flow.mask, flow.dx_um)
        peak_to_mean = float(flow.peak_to_mean)
        print(f"flow {args.flow}: hydraulic width {width_um:.2f} µm, peak/mean speed "
              f"{peak_to_mean:.2f}; mean flow = {config.flow_fraction_of_swim_speed:g} × swim "
              "speed")
    header = (f"{'medium':<7} {'a_um':>5} {'n_bl/s':>7} {'v_um/s':>7} {'D_t_um2/s':>10} "
              f"{'D_r_1/s':>9} {'Pe_t':>9} {'Pe_r':>9}")
    if width_um is not None:
        header += f" {'Pe_c_mean':>10} {'Pe_c_peak':>10}"
    print(f"T = {config.temperature_k} K; Pe_t = v·2a/D_t, Pe_r = v/(2a·D_r), v = n·2a")
    print(header)
    for row in peclet_table(radii, speeds, MEDIA_PA_S, config.temperature_k):
        line = (f"{row.medium:<7} {row.radius_um:>5.2f} {row.speed_bl_per_s:>7.2f} "
                f"{row.speed_um_s:>7.2f} {row.translational_diffusion_um2_s:>10.4f} "
                f"{row.rotational_diffusion_per_s:>9.4f} {row.translational_peclet:>9.4g} "
                f"{row.rotational_peclet:>9.4g}")
        if width_um is not None:
            mean_um_s = config.flow_fraction_of_swim_speed * row.speed_um_s
            mean = chemical_peclet(mean_um_s, width_um, config.chemical_diffusivity_m2_s)
            line += f" {mean:>10.4g} {mean * peak_to_mean:>10.4g}"
        print(line)
    print("Pe = 1 speeds (body lengths/s):")
    print(f"{'medium':<7} {'a_um':>5} {'n(Pe_t=1)':>10} {'n(Pe_r=1)':>10}")
    for medium, viscosity in MEDIA_PA_S.items():
        n_t = peclet_boundary_speeds(radii, "translational", viscosity, config.temperature_k)
        n_r = peclet_boundary_speeds(radii, "rotational", viscosity, config.temperature_k)
        for radius, speed_t, speed_r in zip(radii, n_t, n_r, strict=True):
            print(f"{medium:<7} {radius:>5.2f} {speed_t:>10.4g} {speed_r:>10.4g}")
    return 0
