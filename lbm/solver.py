"""Steady-state driver: advance a batch of lattices until the flow stops changing, or a step cap.

Stopping rule (per lattice, every ``check_interval_steps``):
``||u(t) - u(t - window)|| / ||u(t)|| < tolerance`` over fluid cells AND
``|Q(t) - Q(t - window)| / |Q(t)| < tolerance`` for the mean flux Q through the horizontal cuts.
The first window is shortened so that the last check always closes on the final step: with
``tolerance = 0`` a solve runs exactly ``max_steps`` steps and its residual covers the last full
window.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lbm.batch import BatchedLattice
from lbm.config import SolverConfig

ProgressCallback = Callable[[int, int, float], None]
"""Called as ``progress(steps_done, max_steps, worst_residual)`` after each check."""


@dataclass(frozen=True)
class SteadyFlow:
    """The result of a steady solve of one mask (lattice units)."""

    mask: np.ndarray
    """uint8 [ny, nx], 1 = fluid."""
    velocity: np.ndarray
    """float64 [ny, nx, 2]: (ux, uy) with the half-force shift, zero in walls."""
    density: np.ndarray
    """float64 [ny, nx]: density, 0 in walls."""
    flux_per_row: np.ndarray
    """float64 [ny]: mass per step through the cut between rows j and j+1 (+y positive)."""
    converged: bool
    """Whether the stopping rule was met before the step cap."""
    steps: int
    """Time steps taken from the initial state."""
    residual: float
    """Last relative L2 change of u over one window."""
    flux_change: float
    """Last relative change of the mean flux over one window."""
    history: np.ndarray
    """float64 [n_checks, 4]: (step, residual, flux_change, mean flux) at each check."""

    @property
    def speed(self) -> np.ndarray:
        """|u| [ny, nx]."""
        return np.hypot(self.velocity[..., 0], self.velocity[..., 1])

    @property
    def mean_speed(self) -> float:
        """Mean |u| over fluid cells."""
        return float(self.speed[self.mask != 0].mean())

    @property
    def peak_to_mean(self) -> float:
        """max |u| / mean |u| over fluid cells."""
        return float(self.speed.max() / self.mean_speed)


def _relative_change(new: float, old: float) -> float:
    scale = abs(new)
    if scale == 0.0:
        return 0.0 if old == 0.0 else float("inf")
    return abs(new - old) / scale


def solve_steady_batch(
    masks: np.ndarray,
    config: SolverConfig,
    progress: ProgressCallback | None = None,
    initial: np.ndarray | None = None,
) -> list[SteadyFlow]:
    """Solve B same-size masks [B, ny, nx] together; stop when all are steady or at the cap.

    Args:
        masks: [B, ny, nx] (or [ny, nx]) fluid masks, nonzero = fluid, row j = y index.
        config: solver parameters.
        progress: optional callback ``progress(steps_done, max_steps, worst_residual)``.
        initial: optional warm start, shifted populations [B, 9, ny, nx] (``BatchedLattice.
            populations_dense`` of an earlier solve); default: fluid at rest.

    Returns:
        One ``SteadyFlow`` per mask.
    """
    lattice = BatchedLattice(masks, config)
    if initial is not None:
        lattice.warm_start(initial)
    topo = lattice.topology
    batch_size = lattice.batch_size
    window = config.check_interval_steps
    cell_batch = topo.batch

    def measure() -> tuple[np.ndarray, np.ndarray]:
        _, velocity = lattice.cell_fields()
        return velocity, lattice.flux_per_row().mean(axis=1)

    velocity_old, flux_old = measure()
    residual = np.full(batch_size, np.inf)
    flux_change = np.full(batch_size, np.inf)
    history: list[list[tuple[float, float, float, float]]] = [[] for _ in range(batch_size)]
    converged = np.zeros(batch_size, dtype=bool)
    first = config.max_steps % window or window
    while lattice.steps < config.max_steps:
        lattice.advance(first if lattice.steps == 0 else window)
        velocity, flux = measure()
        difference = np.bincount(cell_batch, weights=((velocity - velocity_old) ** 2).sum(axis=1),
                                 minlength=batch_size)
        norm = np.bincount(cell_batch, weights=(velocity**2).sum(axis=1), minlength=batch_size)
        with np.errstate(divide="ignore", invalid="ignore"):
            residual = np.where(norm > 0, np.sqrt(difference / norm), np.where(difference > 0,
                                                                                np.inf, 0.0))
        flux_change = np.array([_relative_change(flux[b], flux_old[b]) for b in range(batch_size)])
        for b in range(batch_size):
            history[b].append((lattice.steps, residual[b], flux_change[b], flux[b]))
        # A lattice that met the rule stays converged while the rest of the batch finishes.
        converged |= (residual < config.tolerance) & (flux_change < config.tolerance)
        velocity_old, flux_old = velocity, flux
        if progress is not None:
            progress(lattice.steps, config.max_steps, float(np.max(residual)))
        if not np.all(np.isfinite(velocity)):
            raise FloatingPointError(
                f"the flow became non-finite after {lattice.steps} steps; lower force_lu or "
                "check the mask (isolated one-pixel features, unstable viscosity)"
            )
        if converged.all():
            break
    density, velocity = lattice.cell_fields()
    dense_velocity = lattice.to_dense(velocity)
    dense_density = lattice.to_dense(density)
    flux_rows = lattice.flux_per_row()
    return [
        SteadyFlow(
            mask=topo.masks[b], velocity=dense_velocity[b], density=dense_density[b],
            flux_per_row=flux_rows[b], converged=bool(converged[b]), steps=lattice.steps,
            residual=float(residual[b]), flux_change=float(flux_change[b]),
            history=np.array(history[b], dtype=np.float64).reshape(-1, 4),
        )
        for b in range(batch_size)
    ]


def solve_steady(
    mask: np.ndarray,
    config: SolverConfig | None = None,
    progress: ProgressCallback | None = None,
    initial: np.ndarray | None = None,
) -> SteadyFlow:
    """Solve one mask [ny, nx] (nonzero = fluid) to the steady state; see ``solve_steady_batch``."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D [ny, nx], got shape {mask.shape}; "
                         "use solve_steady_batch for several masks")
    initial_batch = None if initial is None else np.asarray(initial).reshape(1, 9, *mask.shape)
    return solve_steady_batch(mask[None], config or SolverConfig(), progress, initial_batch)[0]
