"""A D2Q9 lattice-Boltzmann library on Taichi.

Knows masks and fields only: nothing here imports ``taichi_capillary`` or ``rl``.
TRT collision (magic parameter 3/16), Guo forcing, half-way bounce-back walls, periodic in y,
optional linear depth friction, float32 or float64, Taichi CPU or CUDA. Only fluid cells are
stored, several steps run per kernel launch, and several same-size masks can be advanced in one
launch (``BatchedLattice``). Warm re-solves after a change of the mask: ``lbm.resolve``, from
a state carried over to the new mask by ``lbm.transfer``;
solid discs (robots, blockages) rasterised into a mask: ``lbm.obstacles``; the force of the flow
on each solid by momentum exchange on its links: ``lbm.momentum``; warm starts
corrected by a re-solve on a 2x coarser lattice: ``lbm.twogrid``; warm starts that carry the
network's pressure change (a Darcy model, ``resolve_steady(..., start="pressure")``):
``lbm.pressure_start``.
Taichi must be initialised by the caller before a lattice is built.
"""

from lbm.batch import BatchedLattice, Measures
from lbm.config import SolverConfig
from lbm.lattice import Topology, build_topology, depth_friction_lu, trt_rates
from lbm.momentum import BoundaryForces, boundary_forces, label_discs
from lbm.obstacles import add_discs, solid_discs
from lbm.pressure_start import PressureStartConfig
from lbm.resolve import resolve_steady, resolve_steady_batch
from lbm.solver import SteadyFlow, run_to_steady, solve_steady, solve_steady_batch
from lbm.transfer import periodic_components, transfer_populations

__all__ = [
    "BatchedLattice",
    "BoundaryForces",
    "Measures",
    "PressureStartConfig",
    "SolverConfig",
    "SteadyFlow",
    "Topology",
    "add_discs",
    "boundary_forces",
    "build_topology",
    "depth_friction_lu",
    "label_discs",
    "periodic_components",
    "resolve_steady",
    "resolve_steady_batch",
    "run_to_steady",
    "solve_steady",
    "solid_discs",
    "solve_steady_batch",
    "transfer_populations",
    "trt_rates",
]
