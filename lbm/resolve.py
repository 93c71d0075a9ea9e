"""Warm re-solves: carry a converged state over to a changed mask and solve from there.

The state is carried over by ``lbm.transfer.transfer_populations`` (kept cells keep their
populations, removed ones are dropped, added ones start at the mean density of their old fluid
neighbours, and every connected fluid region gets the mass of a solve from rest, so that a
warm and a cold solve tend to the same steady state; see ``lbm.transfer``).
``periodic_components`` and ``transfer_populations`` are re-exported here.

``resolve_steady(..., start="pressure")`` adds the network's pressure change to that start and
corrects the running lattice a few times (``lbm.pressure_start``): the slow mode of a plain warm
start, the pressure equilibration across the network, is then gone before the stopping rule
takes over.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from lbm.config import SolverConfig
from lbm.solver import ProgressCallback, SteadyFlow, run_to_steady, solve_steady_batch
from lbm.transfer import periodic_components, transfer_populations

if TYPE_CHECKING:
    from lbm.pressure_start import PressureStartConfig

__all__ = ["START_MODES", "periodic_components", "resolve_steady", "resolve_steady_batch",
           "transfer_populations"]

START_MODES = ("populations", "pressure")
"""Warm starts of ``resolve_steady``: "populations" (``transfer_populations``), "pressure"
(that plus the Darcy pressure change and running corrections, ``lbm.pressure_start``)."""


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
