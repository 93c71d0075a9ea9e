"""Steady-state driver: advance a batch of lattices until the flow stops changing, or a step cap.

Stopping rules (per lattice, every ``check_interval_steps``; ``SolverConfig.stop_rule``):

- "velocity_and_flux" (default): ``||u(t) - u(t - window)|| / ||u(t)|| < tolerance`` over fluid
  cells AND ``|Q(t) - Q(t - window)| / |Q(t)| < tolerance`` for the mean flux Q through the
  horizontal cuts.
- "cut_flux": the flux through the watched cut has settled: the estimated remaining relative
  error |dQ| / |Q| * max(1, r / (1 - r)), r the ratio of its last two window changes, and the
  velocity change ||u(t) - u(t - window)|| / ||u(t)|| are both below ``flux_tolerance`` at two
  consecutive checks (the second condition keeps a chance small change in a fast transient, as
  after an extrapolation, from stopping the solve). With ``reference_flux`` and
  ``reference_velocity_norm`` the denominators are max(|Q|, reference) and max(||u||,
  reference), so a flow that stops altogether (a network closed by solids) also settles.
- "vessel_flux": the "cut_flux" rule, and the same estimate below ``flux_tolerance`` for the
  flux Q_v of every vessel crossing the cut (a run of columns, ``vessel_columns``) at the same
  two consecutive checks, each judged against max(|Q_v|, ``reference_vessel_flux[v]``) so that
  a vessel that closes (Q_v -> 0) settles too. The total can settle while flow still moves
  from one vessel to another; this rule waits for that. A change below 1 % of the tolerance
  that did not shrink counts as noise here (``VesselSettling``). The vessel fluxes come from
  the populations at each check (a host copy, as ``lbm.extrapolation`` makes anyway).

The first window is shortened so that the last check always closes on the final step: with a
zero tolerance a solve runs exactly ``max_steps`` steps and its residual covers the last full
window. With ``extrapolation_depth`` > 0 the state is replaced every that many windows by its
reduced-rank extrapolation (``lbm.extrapolation``); the rules are judged on the plain windows
that follow. The measurements run on the device (``BatchedLattice.measure``); only per-row sums
come back to the host.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lbm.batch import BatchedLattice, Measures
from lbm.config import SETTLE_CHECKS, SolverConfig
from lbm.extrapolation import Extrapolator

VESSEL_NOISE_FRACTION = 1e-2
"""The "vessel_flux" rule's noise floor as a fraction of ``flux_tolerance`` (``VesselSettling``)."""
ProgressCallback = Callable[[int, int, float], None]
"""Called as ``progress(steps_done, max_steps, worst_residual)`` after each check."""


@dataclass(frozen=True)
class SteadyFlow:
    """The result of a steady solve of one mask (lattice units)."""

    mask: np.ndarray
    """uint8 [ny, nx], 1 = fluid."""
    velocity: np.ndarray
    """float64 [ny, nx, 2]: (ux, uy) with the half-force shift, zero in walls; the mean of the
    states after ``steps`` and ``steps + 1`` (removes an undamped period-2 oscillation that pure
    2-D flows can carry; with depth friction it is damped and the mean changes nothing)."""
    density: np.ndarray
    """float64 [ny, nx]: density, 0 in walls (two-step mean)."""
    flux_per_row: np.ndarray
    """float64 [ny]: mass per step through the cut between rows j and j+1 (+y positive), counted
    on the lattice links (two-step mean)."""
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
    flux_error_estimate: float = float("nan")
    """Last estimated remaining relative error of the watched cut flux (see ``stop_rule``);
    nan before two equal windows."""
    vessel_flux_error_estimate: np.ndarray | None = None
    """float64 [n_vessels]: the same estimate for each vessel of the cut ("vessel_flux" rule
    only, else None)."""
    extrapolations: int = 0
    """How many times the state was replaced by its extrapolation."""
    cut_flux_per_column: np.ndarray | None = None
    """float64 [nx]: the flux through the watched cut (``SolverConfig.cut_row``) split by
    column, each link at the column of its end in row ``cut_row`` (two-step mean); None when no
    cut is watched. Sums of runs of columns give the flux of each vessel the cut crosses."""
    populations: np.ndarray | None = None
    """float64 [9, ny, nx] shifted post-collision populations after ``steps`` (zero in walls)
    when the solve was asked to keep them (``keep_populations=True``): the start of a warm
    re-solve."""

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

    @property
    def mean_flux(self) -> float:
        """Mean of ``flux_per_row`` (the flux through any cut at steady state)."""
        return float(self.flux_per_row.mean())


def _relative_change(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    scale = np.abs(new)
    difference = np.abs(new - old)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(scale > 0, difference / scale, np.where(difference > 0, np.inf, 0.0))


class FluxSettling:
    """The "cut_flux" estimate: remaining relative error of a flux from its last two changes.

    With dQ_k = Q_k - Q_(k-1) over equal windows and r = dQ_k / dQ_(k-1): if |r| < 1 the
    estimate is |dQ_k| / |Q_k| * max(1, r / (1 - r)) (the rest of a geometric tail, or one change
    when the sign alternates), else infinity. ``settled_checks`` counts consecutive checks at
    which the estimate and the velocity change were both below the tolerance.

    ``batch_size`` may be a shape, e.g. (B, n_vessels) for one flux per vessel; then
    ``reference_flux`` may be an array that broadcasts against it, and the residual [B] and the
    selection ``which`` [B] of ``restart`` apply to every flux of a lattice. ``noise_floor``
    (relative, default 0: off): a change that does not shrink (|r| >= 1) but is below it is
    taken as noise of the solve, its estimate the change itself instead of infinity.
    """

    def __init__(self, batch_size: int | tuple[int, ...], tolerance: float,
                 reference_flux: float | np.ndarray | None = None,
                 noise_floor: float = 0.0) -> None:
        self.tolerance = tolerance
        self.noise_floor = noise_floor
        if reference_flux is None:
            self.reference_flux = 0.0
        elif np.ndim(reference_flux) == 0:
            self.reference_flux = abs(float(reference_flux))
        else:
            self.reference_flux = np.abs(np.asarray(reference_flux, dtype=np.float64))
        self.flux = np.full(batch_size, np.nan)
        self.change = np.full(batch_size, np.nan)
        self.estimate = np.full(batch_size, np.nan)
        self.settled_checks = np.zeros(batch_size, dtype=np.int64)

    def restart(self, flux: np.ndarray, which: np.ndarray | None = None) -> None:
        """Start afresh from ``flux`` (for the lattices selected by ``which``, default all)."""
        which = np.ones(self.flux.shape, dtype=bool) if which is None else self._per_flux(which)
        self.flux = np.where(which, flux, self.flux)
        self.change = np.where(which, np.nan, self.change)
        self.estimate = np.where(which, np.nan, self.estimate)
        self.settled_checks = np.where(which, 0, self.settled_checks)

    def update(self, flux: np.ndarray, residual: np.ndarray,
               equal_window: bool = True) -> np.ndarray:
        """Take the flux and velocity change at the end of the next window; returns the
        estimates [B] (or the shape given)."""
        residual = self._per_flux(residual)
        change = flux - self.flux
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = change / self.change if equal_window else np.full(change.shape, np.nan)
            relative = np.abs(change) / np.maximum(np.abs(flux), self.reference_flux)
            tail = np.where(np.abs(ratio) < 1, np.maximum(1.0, ratio / (1.0 - ratio)), np.inf)
            estimate = np.where(np.isfinite(ratio), relative * tail, np.inf)
            if self.noise_floor > 0:
                noise = np.isfinite(ratio) & (np.abs(ratio) >= 1) & (relative < self.noise_floor)
                estimate = np.where(noise, relative, estimate)
            estimate = np.where(change == 0, 0.0, estimate)
        self.flux, self.change, self.estimate = flux, change, estimate
        below = (estimate < self.tolerance) & (residual < self.tolerance)
        self.settled_checks = np.where(below, self.settled_checks + 1, 0)
        return estimate

    def _per_flux(self, values: np.ndarray) -> np.ndarray:
        """Per-lattice values [B] broadcast over the trailing axes of the fluxes."""
        values = np.asarray(values)
        return values.reshape(values.shape + (1,) * (self.flux.ndim - values.ndim))

    @property
    def settled(self) -> np.ndarray:
        """[B]: the estimate was below the tolerance at ``SETTLE_CHECKS`` checks in a row."""
        return self.settled_checks >= SETTLE_CHECKS


class VesselSettling:
    """The "vessel_flux" rule: the "cut_flux" estimate for the total cut flux and for every
    vessel's flux, all below the tolerance at the same ``SETTLE_CHECKS`` consecutive checks.

    Changes below ``VESSEL_NOISE_FRACTION`` x tolerance that do not shrink count as noise (see
    ``FluxSettling``): with many fluxes watched, one of them nearly always shows a change at
    the noise level (1e-8 of its flux, sound waves and rounding) that grew since the last
    window, which the plain estimate calls infinite; on the default bed that doubled the steps
    of a batch of 4 re-solves without changing a leak by more than 2e-7.

    Args:
        batch_size: lattices B.
        tolerance: ``flux_tolerance``.
        reference_flux: floor of the total's denominator (None: |Q|).
        reference_vessel_flux: [n_vessels] floors of the vessels' denominators (None: |Q_v|).
        n_vessels: vessels per lattice (needed when ``reference_vessel_flux`` is None).
    """

    def __init__(self, batch_size: int, tolerance: float, reference_flux: float | None,
                 reference_vessel_flux: np.ndarray | None, n_vessels: int | None = None) -> None:
        if reference_vessel_flux is not None:
            reference_vessel_flux = np.asarray(reference_vessel_flux, dtype=np.float64)
            n_vessels = reference_vessel_flux.size
        if n_vessels is None or n_vessels < 1:
            raise ValueError("the vessel rule needs at least one vessel")
        floor = VESSEL_NOISE_FRACTION * tolerance
        self.total = FluxSettling(batch_size, tolerance, reference_flux, floor)
        self.vessels = FluxSettling((batch_size, n_vessels), tolerance, reference_vessel_flux,
                                    floor)

    def restart(self, total: np.ndarray, vessels: np.ndarray,
                which: np.ndarray | None = None) -> None:
        """Start afresh from the fluxes total [B] and vessels [B, n_vessels]."""
        self.total.restart(total, which)
        self.vessels.restart(vessels, which)

    def update(self, total: np.ndarray, vessels: np.ndarray, residual: np.ndarray,
               equal_window: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Take the fluxes and velocity change at the end of the next window; returns the
        estimates (total [B], vessels [B, n_vessels])."""
        return (self.total.update(total, residual, equal_window),
                self.vessels.update(vessels, residual, equal_window))

    @property
    def settled(self) -> np.ndarray:
        """[B]: the total and every vessel settled at the same consecutive checks."""
        return self.total.settled & self.vessels.settled.all(axis=1)


def fluid_runs(row: np.ndarray) -> list[tuple[int, int]]:
    """Column ranges [i0, i1) of the runs of nonzero entries of ``row``, left to right."""
    fluid = np.concatenate([[0], (np.asarray(row) != 0).astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(fluid))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _vessels(topology, config: SolverConfig) -> tuple[list[tuple[int, int]], np.ndarray | None]:
    """The vessel columns and the floors of their denominators for the "vessel_flux" rule."""
    nx = topology.shape[1]
    if config.vessel_columns is not None:
        columns = [tuple(r) for r in config.vessel_columns]
        if max(i1 for _, i1 in columns) > nx:
            raise ValueError(f"vessel_columns {config.vessel_columns} reach beyond the {nx} "
                             "columns of the mask")
    else:
        any_fluid = (np.asarray(topology.masks)[:, config.cut_row] != 0).any(axis=0)
        columns = fluid_runs(any_fluid)
        if not columns:
            raise ValueError(f"no vessel crosses the watched cut (row {config.cut_row})")
    if config.reference_vessel_flux is not None:
        if len(config.reference_vessel_flux) != len(columns):
            raise ValueError(f"reference_vessel_flux has {len(config.reference_vessel_flux)} "
                             f"values for the {len(columns)} vessels of the cut")
        return columns, np.asarray(config.reference_vessel_flux, dtype=np.float64)
    if config.reference_flux is not None:
        return columns, np.full(len(columns), abs(config.reference_flux) / len(columns))
    return columns, None


def _vessel_flux(lattice: BatchedLattice, cut_row: int,
                 columns: list[tuple[int, int]]) -> np.ndarray:
    """[B, n_vessels]: the cut flux summed over each vessel's columns."""
    per_column = lattice.cut_flux_by_column(cut_row)
    return np.stack([per_column[:, i0:i1].sum(axis=1) for i0, i1 in columns], axis=1)


def _watched_flux(measures: Measures, cut_row: int | None) -> np.ndarray:
    if cut_row is None:
        return measures.flux_per_row.mean(axis=1)
    return measures.flux_per_row[:, cut_row]


def _rule_residual(measures: Measures, config: SolverConfig) -> np.ndarray:
    """The velocity change the "cut_flux" rule judges (see ``reference_velocity_norm``)."""
    if config.reference_velocity_norm is None:
        return measures.residual
    scale = np.maximum(measures.norm_squared, config.reference_velocity_norm**2)
    return np.sqrt(measures.change_squared / scale)


def run_to_steady(
    lattice: BatchedLattice,
    config: SolverConfig,
    progress: ProgressCallback | None = None,
    keep_populations: bool = False,
) -> list[SteadyFlow]:
    """Advance ``lattice`` from its current state until each lattice meets the stopping rule.

    The lattice ends one step after the reported ``steps`` (the fields are two-step means).

    Returns:
        One ``SteadyFlow`` per mask; ``steps`` counts from the state the lattice had.
    """
    topo = lattice.topology
    batch_size = lattice.batch_size
    window = config.check_interval_steps
    ny = topo.shape[0]
    if config.cut_row is not None and config.cut_row >= ny:
        raise ValueError(f"cut_row {config.cut_row} is outside the {ny} rows of the mask")
    flux_rule = config.stop_rule in ("cut_flux", "vessel_flux")
    measures = lattice.measure()  # the reference velocity for the first window
    flux_old = measures.flux_per_row.mean(axis=1)
    vessels = None
    if config.stop_rule == "vessel_flux":
        columns, references = _vessels(topo, config)
        vessels = VesselSettling(batch_size, config.flux_tolerance, config.reference_flux,
                                 references, len(columns))
        settling = vessels.total  # its estimate is the reported flux_error_estimate
    else:
        settling = FluxSettling(batch_size, config.flux_tolerance, config.reference_flux)

    def restart_settling(now: Measures, which: np.ndarray | None = None) -> None:
        watched = _watched_flux(now, config.cut_row)
        if vessels is None:
            settling.restart(watched, which)
        else:
            vessels.restart(watched, _vessel_flux(lattice, config.cut_row, columns), which)

    restart_settling(measures)
    residual = np.full(batch_size, np.inf)
    flux_change = np.full(batch_size, np.inf)
    history: list[list[tuple[float, float, float, float]]] = [[] for _ in range(batch_size)]
    converged = np.zeros(batch_size, dtype=bool)
    extrapolator = None
    if config.extrapolation_depth:
        starts = np.searchsorted(topo.batch, np.arange(batch_size + 1))
        extrapolator = Extrapolator(config.extrapolation_depth, starts)
    extrapolations = np.zeros(batch_size, dtype=np.int64)
    steps = 0
    last_window = 0
    first = config.max_steps % window or window
    while steps < config.max_steps:
        this_window = first if steps == 0 else window
        lattice.advance(this_window)
        steps += this_window
        measures = lattice.measure()
        residual = measures.residual
        flux = measures.flux_per_row.mean(axis=1)
        flux_change = _relative_change(flux, flux_old)
        flux_old = flux
        watched, equal = _watched_flux(measures, config.cut_row), this_window == last_window
        if vessels is None:
            settling.update(watched, _rule_residual(measures, config), equal)
        else:
            vessels.update(watched, _vessel_flux(lattice, config.cut_row, columns),
                           _rule_residual(measures, config), equal)
        last_window = this_window
        for b in range(batch_size):
            history[b].append((steps, residual[b], flux_change[b], flux[b]))
        # A lattice that met the rule stays converged while the rest of the batch finishes.
        if vessels is not None:
            converged |= vessels.settled
        elif flux_rule:
            converged |= settling.settled
        else:
            converged |= (residual < config.tolerance) & (flux_change < config.tolerance)
        if progress is not None:
            progress(steps, config.max_steps, float(np.max(residual)))
        if not (np.all(np.isfinite(flux)) and np.all(np.isfinite(measures.norm_squared))):
            raise FloatingPointError(
                f"the flow became non-finite after {steps} steps; lower force_lu or "
                "check the mask (isolated one-pixel features, unstable viscosity)"
            )
        if converged.all():
            break
        if extrapolator is not None and steps < config.max_steps and this_window == window:
            extrapolator.add(lattice.populations())
            if extrapolator.full:
                state, done = extrapolator.extrapolate(~converged)
                if done.any():
                    lattice.set_populations(state)
                    extrapolations += done
                    measures = lattice.measure()  # windows restart from the extrapolated state
                    flux_old = np.where(done, measures.flux_per_row.mean(axis=1), flux_old)
                    restart_settling(measures, done)
                extrapolator.restart(state)
    dense_populations = lattice.populations_dense() if keep_populations else None
    # Report the mean of the states after steps t and t + 1: a pure 2-D flow can carry an
    # undamped oscillation of period two steps (u_y alternating from row to row), invisible to
    # the even windows of the stopping rule and different after a warm start.
    density, velocity = lattice.cell_fields()
    flux_rows = lattice.measure().flux_per_row
    watched = config.cut_row
    columns = None if watched is None else lattice.cut_flux_by_column(watched)
    lattice.advance(1)
    density_next, velocity_next = lattice.cell_fields()
    flux_rows = (flux_rows + lattice.measure().flux_per_row) / 2
    if columns is not None:
        columns = (columns + lattice.cut_flux_by_column(watched)) / 2
    dense_velocity = lattice.to_dense((velocity + velocity_next) / 2)
    dense_density = lattice.to_dense((density + density_next) / 2)
    return [
        SteadyFlow(
            mask=topo.masks[b], velocity=dense_velocity[b], density=dense_density[b],
            flux_per_row=flux_rows[b], converged=bool(converged[b]), steps=steps,
            residual=float(residual[b]), flux_change=float(flux_change[b]),
            history=np.array(history[b], dtype=np.float64).reshape(-1, 4),
            flux_error_estimate=float(settling.estimate[b]),
            vessel_flux_error_estimate=(None if vessels is None
                                        else vessels.vessels.estimate[b].copy()),
            extrapolations=int(extrapolations[b]),
            cut_flux_per_column=None if columns is None else columns[b],
            populations=None if dense_populations is None else dense_populations[b],
        )
        for b in range(batch_size)
    ]


def solve_steady_batch(
    masks: np.ndarray,
    config: SolverConfig,
    progress: ProgressCallback | None = None,
    initial: np.ndarray | None = None,
    keep_populations: bool = False,
) -> list[SteadyFlow]:
    """Solve B same-size masks [B, ny, nx] together; stop when all are steady or at the cap.

    Args:
        masks: [B, ny, nx] (or [ny, nx]) fluid masks, nonzero = fluid, row j = y index.
        config: solver parameters.
        progress: optional callback ``progress(steps_done, max_steps, worst_residual)``.
        initial: optional warm start, shifted populations [B, 9, ny, nx] given on the grid and
            taken as they are at the fluid cells (``lbm.resolve`` prepares them for a changed
            mask); default: fluid at rest.
        keep_populations: return the final populations in ``SteadyFlow.populations``.

    Returns:
        One ``SteadyFlow`` per mask.
    """
    with BatchedLattice(masks, config) as lattice:
        if initial is not None:
            lattice.warm_start(initial)
        return run_to_steady(lattice, config, progress, keep_populations)


def solve_steady(
    mask: np.ndarray,
    config: SolverConfig | None = None,
    progress: ProgressCallback | None = None,
    initial: np.ndarray | None = None,
    keep_populations: bool = False,
) -> SteadyFlow:
    """Solve one mask [ny, nx] (nonzero = fluid) to the steady state; see ``solve_steady_batch``."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D [ny, nx], got shape {mask.shape}; "
                         "use solve_steady_batch for several masks")
    initial_batch = None if initial is None else np.asarray(initial).reshape(1, 9, *mask.shape)
    return solve_steady_batch(mask[None], config or SolverConfig(), progress, initial_batch,
                              keep_populations)[0]
