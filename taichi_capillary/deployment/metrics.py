"""Deployment metrics: success rule, equilibrium distance and time to equilibrium.

The paper defines success as "at least eight of ten robots within 20 µm of the source during a
two-hour deployment" but gives no estimator for the equilibrium quantities. The estimators used
here (stated also in every ``summary.json``):

* **Equilibrium window**: the last ``window_fraction`` (default 25 %) of the run.
* **robots_within_20um**: the median, over the frames of the equilibrium window, of the number of
  robots within ``success_radius_um`` of the source. The median ignores brief excursions.
* **success**: ``robots_within_20um >= required_robots`` (default 8 of 10).
* **equilibrium_distance_um**: the median over the equilibrium window of the mean robot-source
  distance D(t).
* **time_to_equilibrium_s**: D(t) is smoothed with a centred running mean of ``smoothing_s``
  (default 60 s); the time to equilibrium is the first time the smoothed series comes within the
  band ``|D − D_eq| <= max(band_fraction·|D(0) − D_eq|, band_floor_um)`` (defaults 10 % and 1 µm).
  For D(t) = D_eq + (D0 − D_eq)·exp(−t/τ) this is τ·ln(1/band_fraction).
* **Distances**: Euclidean from each robot to the *nearest* source of the chemical field, with
  the minimum image in y (periodic domain).
* **Repeats** (``combine_repeats``): a policy deployed R > 1 times succeeds when at least half
  of its repeats succeed (a tie counts as success); robots_within_20um and
  equilibrium_distance_um are the medians over the repeats, time_to_equilibrium_s the
  nanmedian (repeats that never settle are ignored; NaN if none settles); success_fraction is
  the mean of the repeats' success flags (also reported for R = 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from taichi_capillary.config import require
from taichi_capillary.grid import minimum_image_along


@dataclass(frozen=True)
class MetricsConfig:
    """How deployment series are turned into the paper's metrics."""

    success_radius_um: float = 20.0
    """A robot counts as arrived when it is within this distance of the source."""
    required_robots: int = 8
    """Success needs at least this many robots within the radius (paper: 8 of 10)."""
    window_fraction: float = 0.25
    """Fraction of the run, at its end, taken as the equilibrium window."""
    smoothing_s: float = 60.0
    """Width of the centred running mean applied before detecting the time to equilibrium."""
    band_fraction: float = 0.1
    """Equilibrium band half-width as a fraction of the initial excess distance |D(0) − D_eq|."""
    band_floor_um: float = 1.0
    """Smallest equilibrium band half-width."""

    def __post_init__(self) -> None:
        require(self.success_radius_um > 0, "success_radius_um must be positive")
        require(self.required_robots >= 1, "required_robots must be at least 1")
        require(0 < self.window_fraction <= 1, "window_fraction must be in (0, 1]")
        require(self.smoothing_s >= 0, "smoothing_s must be non-negative")
        require(0 < self.band_fraction < 1, "band_fraction must be in (0, 1)")
        require(self.band_floor_um >= 0, "band_floor_um must be non-negative")

    def describe(self) -> str:
        """The estimator in words, for the output files."""
        return (
            "distances = Euclidean distance from each robot to the nearest source of the "
            "chemical field, minimum image in y; "
            f"equilibrium window = last {self.window_fraction:.0%} of the run; "
            f"robots_within_20um = median count within {self.success_radius_um} um over the window;"
            f" success = that count >= {self.required_robots}; equilibrium_distance_um = median of "
            f"the mean robot-source distance over the window; time_to_equilibrium_s = first time "
            f"the {self.smoothing_s} s running mean of that distance is within "
            f"max({self.band_fraction}*|D(0)-D_eq|, {self.band_floor_um} um) of D_eq; "
            + REPEAT_RULE
        )


REPEAT_RULE = (
    "repeats of a policy: success = at least half of the repeats succeed (a tie counts as "
    "success); robots_within_20um = median over the repeats; equilibrium_distance_um = median "
    "over the repeats; time_to_equilibrium_s = nanmedian over the repeats (repeats that never "
    "settle are ignored); success_fraction = mean over the repeats of their success"
)
"""How ``combine_repeats`` turns the metrics of R repeats into one entry (part of the
estimator text written into every summary)."""


def combine_repeats(block: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One policy's metrics from its repeats' metrics, by ``REPEAT_RULE``.

    With one repeat its own metrics are kept; with several the combined values are returned
    with the per-repeat metrics under ``"repeats"``. ``success_fraction`` is always added.
    """
    if not block:
        raise ValueError("combine_repeats needs the metrics of at least one repeat")
    successes = [bool(b["success"]) for b in block]
    if len(block) == 1:
        entry = dict(block[0])
    else:
        times = np.asarray([b["time_to_equilibrium_s"] for b in block], dtype=float)
        entry = {
            "success": bool(np.mean(successes) >= 0.5),
            "robots_within_20um": float(np.median([b["robots_within_20um"] for b in block])),
            "equilibrium_distance_um": float(np.median(
                [b["equilibrium_distance_um"] for b in block])),
            "time_to_equilibrium_s": (float(np.nanmedian(times)) if np.isfinite(times).any()
                                      else float("nan")),
            "repeats": list(block)}
    entry["success_fraction"] = float(np.mean(successes))
    return entry


def periodic_distance_um(
    positions_um: np.ndarray, source_um: tuple[float, float], height_um: float
) -> np.ndarray:
    """Euclidean distance to the source with the minimum image in y (positions [..., 2])."""
    dx = positions_um[..., 0] - source_um[0]
    dy = positions_um[..., 1] - source_um[1]
    return np.hypot(dx, minimum_image_along(dy, height_um))


def nearest_source_distance_um(
    positions_um: np.ndarray, sources_um: Sequence[Sequence[float]], height_um: float
) -> np.ndarray:
    """Distance to the nearest of ``sources_um`` with the minimum image in y ([..., 2] -> [...])."""
    sources = np.asarray(sources_um, dtype=float).reshape(-1, 2)
    if sources.shape[0] == 0:
        raise ValueError("at least one source is needed")
    return np.min([periodic_distance_um(np.asarray(positions_um, dtype=float), tuple(s),
                                        height_um) for s in sources], axis=0)


def running_mean(series: np.ndarray, width: int) -> np.ndarray:
    """Centred running mean over ``width`` samples, shrinking the window at the ends."""
    width = min(width, len(series))
    if width <= 1:
        return series.astype(float)
    kernel = np.ones(width)
    sums = np.convolve(series, kernel, mode="same")
    counts = np.convolve(np.ones_like(series, dtype=float), kernel, mode="same")
    return sums / counts


def deployment_metrics(
    time_s: np.ndarray, distances_um: np.ndarray, config: MetricsConfig = MetricsConfig()
) -> dict[str, float | bool | int]:
    """Metrics of one deployment from distances [frame, robot] sampled at ``time_s`` [frame]."""
    time_s = np.asarray(time_s, dtype=float)
    distances_um = np.asarray(distances_um, dtype=float)
    if distances_um.ndim != 2 or distances_um.shape[0] != time_s.shape[0]:
        raise ValueError(
            f"distances_um must be [frame, robot] with {time_s.shape[0]} frames, "
            f"got shape {distances_um.shape}"
        )
    if time_s.shape[0] < 2:
        raise ValueError("a deployment needs at least two recorded frames")
    n_frames = time_s.shape[0]
    start = min(n_frames - 1, int(np.floor(n_frames * (1.0 - config.window_fraction))))
    window = slice(start, n_frames)
    within = (distances_um < config.success_radius_um).sum(axis=1)
    robots_within = float(np.median(within[window]))
    mean_distance = distances_um.mean(axis=1)
    equilibrium = float(np.median(mean_distance[window]))
    frame_dt = float(np.median(np.diff(time_s)))
    width = max(1, int(round(config.smoothing_s / frame_dt))) if frame_dt > 0 else 1
    smooth = running_mean(mean_distance, width)
    band = max(config.band_fraction * abs(mean_distance[0] - equilibrium), config.band_floor_um)
    inside = np.nonzero(np.abs(smooth - equilibrium) <= band)[0]
    time_to_equilibrium = float(time_s[inside[0]] - time_s[0]) if inside.size else float("nan")
    return {
        "success": bool(robots_within >= config.required_robots),
        "robots_within_20um": robots_within,
        "equilibrium_distance_um": equilibrium,
        "time_to_equilibrium_s": time_to_equilibrium,
        "final_mean_distance_um": float(mean_distance[-1]),
    }
