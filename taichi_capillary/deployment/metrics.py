"""Deployment metrics: success rules, equilibrium distance and time to equilibrium.

The paper defines success as "at least eight of ten robots within 20 µm of the source during a
two-hour deployment" and reports the equilibrium distance (2-11 µm) and the time to equilibrium
of *successful* strategies, without giving an estimator. The estimators used here (version
``ESTIMATOR_VERSION``, stated also in every ``summary.json``):

* **success** (the paper's reading, ``success_rule = "reached"``): at some recorded frame at
  least ``required_robots`` (default 8 of 10) robots are within ``success_radius_um`` (20 µm) of
  the source, and the count stays there for at least ``success_hold_s`` (default 0: one frame).
  ``first_success_s`` is the first such time (NaN if never).
* **success_sustained** (stricter, reported beside it): the median count within 20 µm over the
  equilibrium window (the last ``window_fraction``, default 25 %, of the run), which is
  ``robots_within_20um``, is at least ``required_robots``. A Search-and-Sit policy that reaches
  the source again and again but drifts off between visits passes "reached" and may fail this.
* **arrived robots**: the robots that came within ``success_radius_um`` at some frame
  (``arrived_robots`` counts them).
* **equilibrium_distance_um**: the robot-level statistic D_arr(t) = mean distance of the
  arrived robots at frame t; its median over the equilibrium window (NaN when no robot
  arrived). Lost robots that never came near do not enter it.
* **time_to_equilibrium_s**: D_arr(t) smoothed with a centred running mean of ``smoothing_s``
  (default 60 s); the first time the smoothed series comes within the band
  ``|D - D_eq| <= max(band_fraction·|D(0) - D_eq|, band_floor_um)`` (defaults 10 % and 1 µm).
  For D(t) = D_eq + (D0 - D_eq)·exp(-t/τ) this is τ·ln(1/band_fraction).
* ``equilibrium_distance_all_um`` and ``time_to_equilibrium_all_s``: the same over all robots
  (the estimator of version 1), kept for comparison and for policies that never arrive.
* **Distances**: Euclidean from each robot to the *nearest* source of the chemical field, with
  the minimum image in y (periodic domain).
* **Repeats** (``combine_repeats``): a policy deployed R > 1 times succeeds when at least half
  of its repeats succeed (a tie counts as success), by either rule; counts and distances are
  the nanmedians over the repeats, times the nanmedian over the repeats that settled;
  success_fraction (and success_sustained_fraction) is the mean of the repeats' flags.

A sweep takes its per-point equilibrium distance and time over the successful members only
(``sweeps.results``).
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
    success_hold_s: float = 0.0
    """The "reached" success rule asks the count within the radius to stay at or above
    ``required_robots`` for at least this long (0: one recorded frame, the paper's reading)."""

    def __post_init__(self) -> None:
        require(self.success_radius_um > 0, "success_radius_um must be positive")
        require(self.required_robots >= 1, "required_robots must be at least 1")
        require(0 < self.window_fraction <= 1, "window_fraction must be in (0, 1]")
        require(self.smoothing_s >= 0, "smoothing_s must be non-negative")
        require(0 < self.band_fraction < 1, "band_fraction must be in (0, 1)")
        require(self.band_floor_um >= 0, "band_floor_um must be non-negative")
        require(self.success_hold_s >= 0, "success_hold_s must be non-negative")

    def describe(self) -> str:
        """The estimator in words, for the output files."""
        hold = ("at one recorded frame" if self.success_hold_s == 0 else
                f"for at least {self.success_hold_s:g} s in a row")
        return (
            f"estimator version {ESTIMATOR_VERSION}; "
            "distances = Euclidean distance from each robot to the nearest source of the "
            "chemical field, minimum image in y; "
            f"success (rule 'reached', the paper's) = at least {self.required_robots} robots "
            f"within {self.success_radius_um} um {hold} during the run; "
            f"equilibrium window = last {self.window_fraction:.0%} of the run; "
            f"robots_within_20um = median count within {self.success_radius_um} um over the window;"
            f" success_sustained = that count >= {self.required_robots}; arrived robots = robots "
            f"within {self.success_radius_um} um at some frame; equilibrium_distance_um = median "
            "over the window of the mean distance of the arrived robots (NaN if none arrived); "
            f"time_to_equilibrium_s = first time the {self.smoothing_s} s running mean of that "
            f"distance is within max({self.band_fraction}*|D(0)-D_eq|, {self.band_floor_um} um) "
            "of D_eq; equilibrium_distance_all_um, time_to_equilibrium_all_s = the same over all "
            "robots; "
            + REPEAT_RULE
        )


ESTIMATOR_VERSION = 2
"""Version of the estimators written into summaries and sweep results: 1 = success by the median
count over the last quarter, equilibrium over all robots, one shared start per deployment seed;
2 = the rules of this module's docstring, independent starts per member."""


REPEAT_RULE = (
    "repeats of a policy: success = at least half of the repeats succeed (a tie counts as "
    "success), success_sustained likewise; robots_within_20um = median over the repeats; "
    "equilibrium_distance_um = median over the repeats (nanmedian: repeats without arrived "
    "robots are ignored); time_to_equilibrium_s = nanmedian over the repeats (repeats that never "
    "settle are ignored); success_fraction = mean over the repeats of their success"
)
"""How ``combine_repeats`` turns the metrics of R repeats into one entry (part of the
estimator text written into every summary)."""


def combine_repeats(block: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One policy's metrics from its repeats' metrics, by ``REPEAT_RULE``.

    With one repeat its own metrics are kept; with several the combined values are returned
    with the per-repeat metrics under ``"repeats"``. ``success_fraction`` (and
    ``success_sustained_fraction`` where the repeats have that rule) is always added.
    """
    if not block:
        raise ValueError("combine_repeats needs the metrics of at least one repeat")
    successes = [bool(b["success"]) for b in block]
    sustained = [bool(b["success_sustained"]) for b in block if "success_sustained" in b]
    if len(block) == 1:
        entry = dict(block[0])
    else:
        entry = {"success": bool(np.mean(successes) >= 0.5),
                 "robots_within_20um": _nanmedian([b["robots_within_20um"] for b in block]),
                 "repeats": list(block)}
        if len(sustained) == len(block):
            entry["success_sustained"] = bool(np.mean(sustained) >= 0.5)
        for name in MEDIAN_OVER_REPEATS:
            if all(name in b for b in block):
                entry[name] = _nanmedian([b[name] for b in block])
    entry["success_fraction"] = float(np.mean(successes))
    if len(sustained) == len(block):
        entry["success_sustained_fraction"] = float(np.mean(sustained))
    return entry


MEDIAN_OVER_REPEATS = ("equilibrium_distance_um", "time_to_equilibrium_s",
                       "equilibrium_distance_all_um", "time_to_equilibrium_all_s",
                       "max_robots_within_20um", "arrived_robots", "first_success_s",
                       "final_mean_distance_um")
"""Metrics that ``combine_repeats`` takes as the nanmedian over the repeats."""


def _nanmedian(values: Sequence[float]) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.median(values[np.isfinite(values)])) if np.isfinite(values).any() \
        else float("nan")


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


def settling(time_s: np.ndarray, mean_distance: np.ndarray, window: slice,
             config: MetricsConfig) -> tuple[float, float]:
    """(equilibrium distance, time to equilibrium) of one mean-distance series: the median over
    ``window`` and the first time the running mean enters the band (NaN if it never does)."""
    equilibrium = float(np.median(mean_distance[window]))
    frame_dt = float(np.median(np.diff(time_s)))
    width = max(1, int(round(config.smoothing_s / frame_dt))) if frame_dt > 0 else 1
    smooth = running_mean(mean_distance, width)
    band = max(config.band_fraction * abs(mean_distance[0] - equilibrium), config.band_floor_um)
    inside = np.nonzero(np.abs(smooth - equilibrium) <= band)[0]
    time = float(time_s[inside[0]] - time_s[0]) if inside.size else float("nan")
    return equilibrium, time


def first_held_time(time_s: np.ndarray, condition: np.ndarray, hold_s: float) -> float:
    """The first time at which ``condition`` [frame] starts a run of frames that holds for at
    least ``hold_s`` (a run still going at the end counts up to the last frame); NaN if none."""
    frames = np.flatnonzero(condition)
    if frames.size == 0:
        return float("nan")
    # runs of consecutive true frames: starts where the gap to the previous true frame > 1
    breaks = np.flatnonzero(np.diff(frames) > 1)
    starts = frames[np.r_[0, breaks + 1]]
    ends = frames[np.r_[breaks, frames.size - 1]]
    lengths = time_s[ends] - time_s[starts]
    held = np.flatnonzero(lengths >= hold_s - 1e-9)
    return float(time_s[starts[held[0]]] - time_s[0]) if held.size else float("nan")


def deployment_metrics(
    time_s: np.ndarray, distances_um: np.ndarray, config: MetricsConfig = MetricsConfig()
) -> dict[str, float | bool | int]:
    """Metrics of one deployment from distances [frame, robot] sampled at ``time_s`` [frame]
    (the estimators of this module's docstring)."""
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
    near = distances_um < config.success_radius_um
    within = near.sum(axis=1)
    robots_within = float(np.median(within[window]))
    first_success = first_held_time(time_s, within >= config.required_robots,
                                    config.success_hold_s)
    mean_distance = distances_um.mean(axis=1)
    equilibrium_all, time_all = settling(time_s, mean_distance, window, config)
    arrived = near.any(axis=0)
    if arrived.any():
        equilibrium, time = settling(time_s, distances_um[:, arrived].mean(axis=1), window,
                                     config)
    else:
        equilibrium, time = float("nan"), float("nan")
    return {
        "success": bool(np.isfinite(first_success)),
        "success_sustained": bool(robots_within >= config.required_robots),
        "first_success_s": first_success,
        "robots_within_20um": robots_within,
        "max_robots_within_20um": float(within.max()),
        "arrived_robots": int(arrived.sum()),
        "equilibrium_distance_um": equilibrium,
        "time_to_equilibrium_s": time,
        "equilibrium_distance_all_um": equilibrium_all,
        "time_to_equilibrium_all_s": time_all,
        "final_mean_distance_um": float(mean_distance[-1]),
    }
