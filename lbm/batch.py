"""A batch of same-size D2Q9 lattices advanced together, one kernel launch per step or two.

State lives in torch tensors on the device Taichi runs on (zero-copy kernel arguments), so the
same code runs on Taichi CPU and CUDA. Only wall-free (fluid) cells are stored.
"""

from __future__ import annotations

import numpy as np
import taichi as ti
import torch

from lbm import kernels
from lbm.config import SolverConfig
from lbm.lattice import Topology, build_topology

_TORCH_DTYPE = {"f32": torch.float32, "f64": torch.float64}
_TAICHI_DTYPE = {"f32": ti.f32, "f64": ti.f64}


def taichi_device() -> torch.device:
    """The torch device matching the initialised Taichi arch.

    Raises:
        RuntimeError: if Taichi has not been initialised.
    """
    if ti.lang.impl.get_runtime().prog is None:
        raise RuntimeError(
            "Taichi is not initialised; call ti.init (or taichi_capillary.runtime.init_taichi) "
            "before building a lattice"
        )
    arch = ti.lang.impl.current_cfg().arch
    return torch.device("cuda" if arch == ti.cuda else "cpu")


class BatchedLattice:
    """B masks of the same size [ny, nx], periodic in y, walls outside x, solved in one launch.

    Args:
        masks: [ny, nx] or [B, ny, nx], nonzero = fluid, row j = y index.
        config: physical and numerical parameters (shared by the whole batch).
    """

    def __init__(self, masks: np.ndarray, config: SolverConfig) -> None:
        self.config = config
        self.topology: Topology = build_topology(masks)
        self.device = taichi_device()
        self.dtype = _TORCH_DTYPE[config.precision]
        self._real = _TAICHI_DTYPE[config.precision]
        n = self.topology.n_cells
        self._source = torch.from_numpy(self.topology.source).to(self.device).contiguous()
        self._buffers = [torch.zeros(9 * n, dtype=self.dtype, device=self.device)
                         for _ in range(2)]
        self._current = 0
        self._density = torch.zeros(n, dtype=self.dtype, device=self.device)
        self._velocity = torch.zeros((n, 2), dtype=self.dtype, device=self.device)
        self.steps = 0
        """Time steps taken since the populations were last set."""
        omega_plus, omega_minus = config.rates
        self._collision_args = (0.0, -float(config.force_lu), float(config.friction_lu),
                                float(omega_plus), float(omega_minus))
        self._flux_links = None

    @property
    def n_cells(self) -> int:
        """Number of fluid cells over the whole batch."""
        return self.topology.n_cells

    @property
    def batch_size(self) -> int:
        return self.topology.batch_size

    @property
    def populations(self) -> torch.Tensor:
        """Current post-collision populations minus their weights, a [9, n_cells] view."""
        return self._buffers[self._current].view(9, self.n_cells)

    def set_populations(self, values: np.ndarray | torch.Tensor) -> None:
        """Replace the state with shifted populations [9, n_cells] (f - w)."""
        values = torch.as_tensor(values, dtype=self.dtype).reshape(9 * self.n_cells)
        self._buffers[self._current].copy_(values.to(self.device))
        self.steps = 0

    def populations_dense(self) -> np.ndarray:
        """Shifted populations as [B, 9, ny, nx] (zero in walls), e.g. to warm-start a new mask."""
        topo = self.topology
        ny, nx = topo.shape
        out = np.zeros((topo.batch_size, 9, ny, nx), dtype=np.float64)
        values = self.populations.cpu().numpy()
        for q in range(9):
            out[topo.batch, q, topo.row, topo.column] = values[q]
        return out

    def warm_start(self, dense: np.ndarray) -> None:
        """Start from shifted populations [B, 9, ny, nx] of a related solve (e.g. another mask).

        Cells that are fluid here but were wall there start at rest (their values are zero).
        """
        topo = self.topology
        dense = np.asarray(dense)
        expected = (topo.batch_size, 9, *topo.shape)
        if dense.shape != expected:
            raise ValueError(
                f"warm-start populations must have shape {expected}, got {dense.shape}"
            )
        values = np.stack([dense[topo.batch, q, topo.row, topo.column] for q in range(9)])
        self.set_populations(values)

    def advance(self, steps: int) -> None:
        """Take ``steps`` time steps (two per launch where possible)."""
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        here, other = self._buffers[self._current], self._buffers[1 - self._current]
        for _ in range(steps // 2):
            kernels.stream_collide_twice(here, other, self._source, *self._collision_args,
                                         self._real)
        if steps % 2:
            kernels.stream_collide(here, other, self._source, *self._collision_args, self._real)
            self._current = 1 - self._current
        self.steps += steps

    def cell_fields(self) -> tuple[np.ndarray, np.ndarray]:
        """(density [n_cells], velocity [n_cells, 2]) of the current state, as float64 NumPy."""
        force_x, force_y, friction = self._collision_args[:3]
        kernels.macroscopic(self.populations.reshape(-1), self._source, self._density,
                            self._velocity, force_x, force_y, friction, self._real)
        return (self._density.cpu().numpy().astype(np.float64),
                self._velocity.cpu().numpy().astype(np.float64))

    def to_dense(self, cell_values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Scatter per-cell values [n_cells, ...] to [B, ny, nx, ...] (``fill`` in walls)."""
        topo = self.topology
        out = np.full((topo.batch_size, *topo.shape, *cell_values.shape[1:]), fill,
                      dtype=cell_values.dtype)
        out[topo.batch, topo.row, topo.column] = cell_values
        return out

    def flux_per_row(self) -> np.ndarray:
        """[B, ny]: mass crossing the cut between rows j and j+1 (mod ny) per step, +y positive.

        Counted on the lattice links: the post-collision populations that stream across the cut
        between two fluid cells. At steady state every cut carries the same flux.
        """
        if self._flux_links is None:
            self._flux_links = self.topology.flux_links()
        index, cut, sign = self._flux_links
        values = self.populations.reshape(-1).cpu().numpy().astype(np.float64)
        ny = self.topology.shape[0]
        flux = np.bincount(cut, weights=sign * values[index], minlength=self.batch_size * ny)
        return flux.reshape(self.batch_size, ny)
