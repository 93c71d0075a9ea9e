"""A D2Q9 lattice-Boltzmann library on Taichi.

Knows masks and fields only: nothing here imports ``taichi_capillary`` or ``rl``.
TRT collision (magic parameter 3/16), Guo forcing, half-way bounce-back walls, periodic in y,
optional linear depth friction, float32 or float64, Taichi CPU or CUDA. Only fluid cells are
stored, and several same-size masks can be advanced in one launch (``BatchedLattice``).
Taichi must be initialised by the caller before a lattice is built.
"""

from lbm.batch import BatchedLattice
from lbm.config import SolverConfig
from lbm.lattice import Topology, build_topology, depth_friction_lu, trt_rates
from lbm.solver import SteadyFlow, solve_steady, solve_steady_batch

__all__ = [
    "BatchedLattice",
    "SolverConfig",
    "SteadyFlow",
    "Topology",
    "build_topology",
    "depth_friction_lu",
    "solve_steady",
    "solve_steady_batch",
    "trt_rates",
]
