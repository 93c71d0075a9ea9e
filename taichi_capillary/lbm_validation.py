"""Analytic checks of the LB solver, shared by ``capillary validate lbm`` and the tests.

Each case solves a small problem with ``lbm`` and returns the measured error next to the bound it
must meet. Channels run along y (periodic, force along -y) with half-way walls on the outer faces
of the first and last column, so the analytic wall positions are x = 0 and x = W.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from taichi_capillary.analytic.channel_flow import (
    brinkman_velocity,
    cell_centres,
    poiseuille_velocity,
)

CHANNEL_ROWS = 4
"""Rows of a channel lattice (the flow is uniform in y, so a few rows suffice)."""
POISEUILLE_WIDTHS = (3, 4, 7, 12, 20)
"""Channel widths (fluid cells) of the Poiseuille cases."""
BRINKMAN_WIDTHS = (10, 30, 80)
"""Channel widths of the Brinkman cases."""
BOUNDS = {"f64": 1e-12, "f32": 2e-5}
"""Maximum relative error of the Poiseuille profile per precision."""
BRINKMAN_BOUND = 1e-3
"""Maximum relative error of the Brinkman profile."""
FLUX_BOUND = 1e-6
"""Maximum relative spread of the flux through the rows of a steady network (f64)."""


@dataclass(frozen=True)
class CaseResult:
    """One validation case."""

    name: str
    """What was solved."""
    error: float
    """Measured error (relative, see ``metric``)."""
    bound: float
    """The error it must not exceed."""
    metric: str
    """How ``error`` is defined."""
    steps: int
    """LB steps taken."""

    @property
    def passed(self) -> bool:
        return bool(self.error <= self.bound)


def _channel(width: int, config) -> tuple[np.ndarray, int]:
    import lbm

    result = lbm.solve_steady(np.ones((CHANNEL_ROWS, width), dtype=np.uint8), config)
    if not result.converged:
        raise RuntimeError(f"channel of width {width} did not converge in {result.steps} steps")
    # Flow along -y; compare the magnitude of the row-averaged profile.
    return -result.velocity[..., 1].mean(axis=0), result.steps


def _relative_max_error(measured: np.ndarray, expected: np.ndarray) -> float:
    return float(np.abs(measured - expected).max() / np.abs(expected).max())


def poiseuille_case(width: int, precision: str = "f64") -> CaseResult:
    """Force-driven Poiseuille channel, TRT Lambda = 3/16: exact up to round-off."""
    import lbm

    tolerance = 1e-13 if precision == "f64" else 1e-7
    config = lbm.SolverConfig(precision=precision, tolerance=tolerance, max_steps=200_000)
    measured, steps = _channel(width, config)
    expected = poiseuille_velocity(cell_centres(width), width, config.force_lu,
                                   config.viscosity_lu)
    return CaseResult(f"Poiseuille W={width} {precision}", _relative_max_error(measured, expected),
                      BOUNDS[precision], "max |u - u_exact| / max u_exact", steps)


def brinkman_case(width: int, depth_lu: float = 20.0, precision: str = "f64") -> CaseResult:
    """Channel with depth friction k = 8 nu / h^2 against the Brinkman profile."""
    import lbm

    config = lbm.SolverConfig(precision=precision, depth_lu=depth_lu, tolerance=1e-12,
                              max_steps=200_000)
    measured, steps = _channel(width, config)
    expected = brinkman_velocity(cell_centres(width), width, config.force_lu,
                                 config.viscosity_lu, config.friction_lu)
    return CaseResult(f"Brinkman W={width} h={depth_lu:g} {precision}",
                      _relative_max_error(measured, expected), BRINKMAN_BOUND,
                      "max |u - u_exact| / max u_exact", steps)


def flux_spread(flux_per_row: np.ndarray) -> float:
    """(max - min) / |mean| of the flux through the rows."""
    flux = np.asarray(flux_per_row, dtype=np.float64)
    return float((flux.max() - flux.min()) / abs(flux.mean()))


def network_flux_case(mask: np.ndarray, name: str, depth_lu: float | None = 20.0,
                      tolerance: float = 1e-9) -> CaseResult:
    """Mass conservation: the same flux through every row of a steady network (f64)."""
    import lbm

    config = lbm.SolverConfig(depth_lu=depth_lu, tolerance=tolerance, max_steps=100_000)
    result = lbm.solve_steady(mask, config)
    return CaseResult(f"row flux, {name}", flux_spread(result.flux_per_row), FLUX_BOUND,
                      "(max - min) / |mean| of the flux per row", result.steps)


def channel_cases(quick: bool = False) -> list[Callable[[], CaseResult]]:
    """The analytic channel cases, as deferred calls (``quick``: one width each)."""
    poiseuille = POISEUILLE_WIDTHS[1:3] if quick else POISEUILLE_WIDTHS
    brinkman = BRINKMAN_WIDTHS[:1] if quick else BRINKMAN_WIDTHS
    cases: list[Callable[[], CaseResult]] = []
    for precision in ("f64", "f32"):
        cases += [lambda w=w, p=precision: poiseuille_case(w, p) for w in poiseuille]
    cases += [lambda w=w: brinkman_case(w) for w in brinkman]
    return cases
