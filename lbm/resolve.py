"""Warm re-solves: carry a converged state over to a changed mask and solve from there.

``transfer_populations`` maps the shifted populations of a state on ``old_mask`` to
``new_mask``:

- cells fluid in both keep their populations;
- cells that became solid are dropped (their populations are gone; the fluid cells next to them
  now bounce back on the new wall from the next step on, as the pull table says);
- cells that became fluid get the rest equilibrium f_q - w_q = w_q drho, with drho the mean of
  their old fluid neighbours (0 if none);
- finally, in every connected fluid region of the new mask (8-connected, periodic in y, as the
  D2Q9 links connect cells) a uniform density shift w_q eps is added so that the region holds
  the mass of a solve from rest (sum of drho = 0).

The last point is what makes a warm and a cold solve tend to the same steady state: the total
mass of a connected region is the only quantity a step conserves, and the steady state of a
region depends on it (a uniform density offset eps changes u by a relative eps). Without it the
warm answer would differ from the cold one by the mass the removed cells carried.

``resolve_steady(..., start="pressure")`` adds the network's pressure change to that start and
corrects the running lattice a few times (``lbm.pressure_start``): the slow mode of a plain warm
start, the pressure equilibration across the network, is then gone before the stopping rule
takes over.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from lbm.config import SolverConfig
from lbm.lattice import WEIGHTS
from lbm.solver import ProgressCallback, SteadyFlow, run_to_steady, solve_steady_batch

if TYPE_CHECKING:
    from lbm.pressure_start import PressureStartConfig

START_MODES = ("populations", "pressure")
"""Warm starts of ``resolve_steady``: "populations" (``transfer_populations``), "pressure"
(that plus the Darcy pressure change and running corrections, ``lbm.pressure_start``)."""


def periodic_components(mask: np.ndarray, connectivity: int = 8) -> tuple[np.ndarray, int]:
    """Label the connected fluid regions of ``mask`` [ny, nx], periodic in y (not in x).

    ``connectivity`` 8 (the D2Q9 links, default) or 4 (faces only, as a five-point stencil).

    Returns:
        (labels int64 [ny, nx] with 0 in walls and 1..count in fluid, count).
    """
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity!r}")
    fluid = np.asarray(mask) != 0
    structure = ndimage.generate_binary_structure(2, 2 if connectivity == 8 else 1)
    labels, count = ndimage.label(fluid, structure=structure)
    if count == 0 or fluid.shape[0] < 2:
        return labels.astype(np.int64), int(count)
    parent = np.arange(count + 1)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    top, bottom = labels[-1], labels[0]
    nx = fluid.shape[1]
    # top row cell i touches bottom row cells i - 1, i, i + 1 (8) or i only (4)
    for shift in (-1, 0, 1) if connectivity == 8 else (0,):
        lo, hi = max(0, -shift), min(nx, nx - shift)
        a = top[lo:hi]
        b = bottom[lo + shift:hi + shift]
        both = (a > 0) & (b > 0)
        for x, y in set(zip(a[both].tolist(), b[both].tolist(), strict=True)):
            root_x, root_y = find(x), find(y)
            if root_x != root_y:
                parent[max(root_x, root_y)] = min(root_x, root_y)
    roots = np.array([find(a) for a in range(count + 1)])
    unique, compact = np.unique(roots[1:], return_inverse=True)
    relabel = np.concatenate([[0], compact + 1])
    return relabel[labels].astype(np.int64), int(unique.size)


def _neighbour_mean_density(delta_rho: np.ndarray, old_fluid: np.ndarray) -> np.ndarray:
    """Mean of ``delta_rho`` over the old-fluid 8-neighbours of each cell (0 where none)."""
    total = np.zeros_like(delta_rho)
    count = np.zeros_like(delta_rho)
    weight = old_fluid.astype(np.float64)
    values = delta_rho * weight
    nx = delta_rho.shape[1]
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            if dj == 0 and di == 0:
                continue
            rolled_values = np.roll(values, dj, axis=0)
            rolled_weight = np.roll(weight, dj, axis=0)
            shifted_values = np.zeros_like(values)
            shifted_weight = np.zeros_like(weight)
            # neighbour at column i - di, with no wrap in x
            if di >= 0:
                shifted_values[:, di:] = rolled_values[:, :nx - di]
                shifted_weight[:, di:] = rolled_weight[:, :nx - di]
            else:
                shifted_values[:, :di] = rolled_values[:, -di:]
                shifted_weight[:, :di] = rolled_weight[:, -di:]
            total += shifted_values
            count += shifted_weight
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(count > 0, total / count, 0.0)


def transfer_populations(populations: np.ndarray, old_mask: np.ndarray,
                         new_mask: np.ndarray) -> np.ndarray:
    """Shifted populations [9, ny, nx] for ``new_mask`` from a state on ``old_mask``.

    See the module docstring for how removed, added and kept cells are treated; every connected
    fluid region of ``new_mask`` ends with the mass of a solve from rest.

    Raises:
        ValueError: on shape mismatches.
    """
    populations = np.asarray(populations, dtype=np.float64)
    old_fluid = np.asarray(old_mask) != 0
    new_fluid = np.asarray(new_mask) != 0
    if old_fluid.shape != new_fluid.shape or populations.shape != (9, *old_fluid.shape):
        raise ValueError(
            f"populations {populations.shape}, old mask {old_fluid.shape} and new mask "
            f"{new_fluid.shape} must be [9, ny, nx], [ny, nx], [ny, nx] of one grid"
        )
    out = np.where((old_fluid & new_fluid)[None], populations, 0.0)
    added = new_fluid & ~old_fluid
    if added.any():
        delta_rho = np.where(old_fluid, populations.sum(axis=0), 0.0)
        start = _neighbour_mean_density(delta_rho, old_fluid)
        out += np.where(added[None], WEIGHTS[:, None, None] * start[None], 0.0)
    labels, count = periodic_components(new_fluid)
    if count:
        mass = np.bincount(labels.ravel(), weights=out.sum(axis=0).ravel(), minlength=count + 1)
        cells = np.bincount(labels.ravel(), minlength=count + 1)
        shift = np.zeros(count + 1)
        shift[1:] = -mass[1:] / cells[1:]
        out += WEIGHTS[:, None, None] * np.where(new_fluid, shift[labels], 0.0)[None]
    return out


def _previous_state(previous: SteadyFlow) -> np.ndarray:
    if previous.populations is None:
        raise ValueError("the previous flow has no populations to start from; solve it with "
                         "keep_populations=True (solve_steady / solve_steady_batch)")
    return previous.populations


def resolve_steady_batch(
    previous: SteadyFlow,
    masks: np.ndarray,
    config: SolverConfig,
    progress: ProgressCallback | None = None,
    keep_populations: bool = False,
    start: str = "populations",
    pressure: PressureStartConfig | None = None,
) -> list[SteadyFlow]:
    """Re-solve B changed masks [B, ny, nx] of ``previous``'s grid, all warm-started from it.

    ``previous`` must carry its populations (solved with ``keep_populations=True``). The
    masks are solved together in one batched lattice (``solve_steady_batch``); ``steps`` count
    from the warm start. ``start``: "populations" (the state transferred by
    ``transfer_populations``) or "pressure" (that plus the Darcy pressure change and
    ``pressure.cycles`` corrections of the running lattice, ``lbm.pressure_start``; their steps
    are included in ``steps`` and in ``max_steps``). ``pressure``: a
    ``lbm.pressure_start.PressureStartConfig`` (default settings when None).
    """
    if start not in START_MODES:
        raise ValueError(f"start must be one of {START_MODES}, got {start!r}")
    if pressure is not None and start != "pressure":
        raise ValueError(f"pressure settings are used only with start='pressure', got "
                         f"start={start!r}")
    state = _previous_state(previous)
    masks = np.asarray(masks)
    if masks.ndim == 2:
        masks = masks[None]
    if masks.shape[1:] != previous.mask.shape:
        raise ValueError(f"masks of shape {masks.shape[1:]} do not match the previous flow's "
                         f"grid {previous.mask.shape}")
    if start == "populations":
        initial = np.stack([transfer_populations(state, previous.mask, mask) for mask in masks])
        return solve_steady_batch(masks, config, progress, initial, keep_populations)
    return _resolve_from_pressure(previous.mask, state, masks, config, progress,
                                  keep_populations, pressure)


def _resolve_from_pressure(previous_mask: np.ndarray, state: np.ndarray, masks: np.ndarray,
                           config: SolverConfig, progress: ProgressCallback | None,
                           keep_populations: bool,
                           settings: PressureStartConfig | None) -> list[SteadyFlow]:
    """``resolve_steady_batch`` from ``lbm.pressure_start`` starts (state: the previous
    populations on ``previous_mask``)."""
    from lbm import pressure_start
    from lbm.batch import BatchedLattice

    settings = settings or pressure_start.PressureStartConfig()
    physics = (config.viscosity_lu, config.friction_lu, config.force_lu)
    old = pressure_start.network(previous_mask, *physics)
    networks = [pressure_start.network(mask, *physics) for mask in masks]
    initial = np.stack([pressure_start.pressure_start(state, old, net)
                        for net in networks])
    per_cycle = settings.relax_steps + settings.rate_window_steps
    # the corrections leave at least one step of max_steps to the stopping rule
    settings = dataclasses.replace(
        settings, cycles=min(settings.cycles, (config.max_steps - 1) // per_cycle))
    with BatchedLattice(masks, config) as lattice:
        lattice.warm_start(initial)
        before = pressure_start.correct_running(lattice, networks, settings)
        results = run_to_steady(lattice, config.replace(max_steps=config.max_steps - before),
                                progress, keep_populations)
    return [dataclasses.replace(r, steps=r.steps + before,
                                history=r.history + np.array([before, 0.0, 0.0, 0.0]))
            for r in results]


def resolve_steady(
    previous: SteadyFlow,
    mask: np.ndarray,
    config: SolverConfig,
    progress: ProgressCallback | None = None,
    keep_populations: bool = False,
    start: str = "populations",
    pressure: PressureStartConfig | None = None,
) -> SteadyFlow:
    """Re-solve one changed mask [ny, nx] warm-started from ``previous``; see the batch form."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D [ny, nx], got shape {mask.shape}; "
                         "use resolve_steady_batch for several masks")
    return resolve_steady_batch(previous, mask[None], config, progress, keep_populations,
                                start, pressure)[0]
