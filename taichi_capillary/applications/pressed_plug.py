"""A plug pressed by robots: the scene that fixes the unblocking time step.

A straight vessel (``width_um`` wide, periodic in y, no flow) narrows to a slit
(``slit_um``, narrower than a blockage particle) near its bottom; a plug of bonded blockage
particles (``blockages.plug_positions``, the unblocking packing) rests on the slit and
``n_robots`` robots stacked above it swim straight down (action 0, orientation -pi/2) for
``duration_s``. The robots' swim forces (gamma_t v each, ~64 kT/um for a = 1.8 um at 2.5 bl/s)
reach the plug through their contacts and press it onto the slit: the stiffest load the plugs
of an unblocking run meet.

``pressed_plug`` returns what the integration did: the engine's displacement caps per
particle-step (a capped step is not the Euler-Maruyama step of the model), the mean
Lennard-Jones bond energy per blockage particle and the mean bonded-neighbour distance over
the second half of the run (both converge as dt -> 0 when the integration is right), and the
wall clock of the engine. The NumPy bond energy (``forces.lj_potential_numpy``) is independent
of the engine's kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from taichi_capillary.applications.blockages import BlockageConfig, plug_positions
from taichi_capillary.config import require


@dataclass(frozen=True)
class PressedPlugConfig:
    """The pressed-plug scene (see the module docstring)."""

    dt_s: float = 0.002
    """Euler-Maruyama time step."""
    duration_s: float = 1.0
    """Simulated time the robots press."""
    n_robots: int = 6
    """Robots stacked above the plug (each pushes with gamma_t v)."""
    robot_radius_um: float = 1.8
    """Robot radius (the unblocking policy's: 1.8 µm)."""
    speed_bl_per_s: float = 2.5
    """Robot swim speed in body lengths per second."""
    width_um: float = 6.75
    """Vessel width (17 cells; the default bed's capillaries are 6.3 - 6.7 µm)."""
    slit_um: float = 1.19
    """Width of the slit under the plug (3 cells: narrower than a blockage particle)."""
    height_um: float = 47.6
    """Domain height (periodic; 120 cells)."""
    samples: int = 20
    """Samples of the bond energy over the second half of the run."""
    seed: int = 0
    """Seed of the thermal noise."""
    blockage: BlockageConfig = BlockageConfig()
    """Blockage particles and their packing (the unblocking defaults)."""

    def __post_init__(self) -> None:
        require(self.dt_s > 0 and self.duration_s > 0, "dt_s and duration_s must be positive")
        require(self.n_robots >= 1, "n_robots must be >= 1")
        require(self.slit_um < 2 * self.blockage.radius_um < self.width_um,
                "the slit must be narrower, the vessel wider, than a blockage particle")
        require(self.samples >= 1, "samples must be >= 1")


SLIT_ROWS = (10, 16)
"""Rows of cells [first, end) of the narrowed slit the plug rests on."""


def _geometry(config: PressedPlugConfig) -> Any:
    from taichi_capillary.geometry import DEFAULT_DX_UM, Geometry

    dx = DEFAULT_DX_UM
    ny = int(round(config.height_um / dx))
    cells = int(round(config.width_um / dx))
    slit = max(1, int(round(config.slit_um / dx)))
    nx = cells + 20
    left = (nx - cells) // 2
    mask = np.zeros((ny, nx), dtype=np.uint8)
    mask[:, left:left + cells] = 1
    middle = left + cells // 2
    first, end = SLIT_ROWS
    mask[first:end, left:left + cells] = 0
    mask[first:end, middle - slit // 2:middle - slit // 2 + slit] = 1
    return Geometry(mask, dx, "pressed-plug")


def pressed_plug(config: PressedPlugConfig, device: str = "cpu") -> dict[str, Any]:
    """Run the scene; returns ``caps_per_particle_step``, ``caps``, ``steps``,
    ``bond_energy_kt_per_particle`` (mean over the samples), ``bond_distance_um`` (mean
    distance of bonded pairs, r < 1.1 x 2a), ``plug_particles``, ``n_robots`` and ``dt_s``."""
    import torch

    from taichi_capillary.particles import ParticleEngine, SystemConfig
    from taichi_capillary.particles.forces import lj_potential_numpy
    from taichi_capillary.particles.walls import signed_distance_um

    geometry = _geometry(config)
    dx = geometry.dx_um
    ny, nx = geometry.mask.shape
    a = config.blockage.radius_um
    x_centre = 0.5 * nx * dx
    slit_top = SLIT_ROWS[1] * dx
    rows = config.blockage.rows
    y_site = slit_top + a + 0.1 + 0.5 * (rows - 1) * math.sqrt(3.0) * a
    plug = plug_positions(geometry, signed_distance_um(geometry.mask, dx), (x_centre, y_site),
                          config.blockage)
    top = float(plug[:, 1].max()) + a
    b = config.robot_radius_um
    robots = np.array([[x_centre + (0.25 * b if k % 2 else -0.25 * b),
                        top + b + 0.05 + k * (2 * b + 0.05)] for k in range(config.n_robots)])
    require(float(robots[:, 1].max()) + b < config.height_um + slit_top - 0.5,
            "the robots do not fit above the plug: raise height_um or lower n_robots")
    system = SystemConfig(n_robots=config.n_robots, rbc_count=0, n_blockages=len(plug),
                          blockage_radius_um=a, bond_epsilon_kt=config.blockage.bond_epsilon_kt,
                          bond_cutoff_sigma=config.blockage.bond_cutoff_sigma, dt_s=config.dt_s,
                          robot_start_y_min_fraction=0.0)  # moved onto the stack below
    engine = ParticleEngine(system, geometry, None, None, n_envs=1, device=device)
    engine.set_env_parameters(radius_um=b, speed_bl_per_s=config.speed_bl_per_s,
                              flow_scale=0.0, seed=config.seed)
    engine.set_blockage_start(plug)
    engine.reset()
    engine.set_particle_positions([0], list(range(config.n_robots)), robots[None])
    engine.orientation_rad[0, : config.n_robots] = -0.5 * math.pi
    engine.positions_changed()
    actions = torch.zeros((1, config.n_robots), dtype=torch.int32)
    steps = int(round(config.duration_s / config.dt_s))
    first_half = steps // 2
    chunk = max(1, (steps - first_half) // config.samples)
    blockage = engine.species_slices()["blockage"]
    energies, distances = [], []
    engine.advance(actions, first_half)
    done = first_half
    while done < steps:
        n = min(chunk, steps - done)
        engine.advance(actions, n)
        done += n
        points = engine.position_um[0, blockage].cpu().numpy().astype(np.float64)
        separation = np.hypot(points[:, None, 0] - points[None, :, 0],
                              points[:, None, 1] - points[None, :, 1])
        upper = np.triu_indices(len(points), 1)
        r = separation[upper]
        energies.append(float(lj_potential_numpy(
            r, 2 * a, config.blockage.bond_cutoff_sigma,
            config.blockage.bond_epsilon_kt).sum()) / len(points))
        distances.append(float(r[r < 1.1 * 2 * a].mean()))
    caps = int(engine.counters["displacement_caps"].sum())
    return {"dt_s": config.dt_s, "steps": steps, "caps": caps,
            "caps_per_particle_step": caps / (steps * engine.n_particles),
            "bond_energy_kt_per_particle": float(np.mean(energies)),
            "bond_distance_um": float(np.mean(distances)), "plug_particles": len(plug),
            "n_robots": config.n_robots}


__all__ = ["PressedPlugConfig", "pressed_plug"]
