"""The observation grid of the policy descriptors, and the rules that name a phenotype.

Observation grid
----------------
A policy's descriptor is π(a | o) on a fixed grid of observations o = w·Δf (w = 100, f = 1/d in
1/µm, so o is dimensionless). The observations of the chemotaxis task span orders of magnitude
on both signs: a robot that moves Δd towards the source at distance d sees o ≈ 100·Δd/d². Far
from the source (d ≈ 100-200 µm) the slowest, smallest robots (a = 0.5 µm at 0.5 body
lengths/s, plus Brownian steps of ≈ 0.3 µm per decision) see |o| ≈ 1e-3; a typical robot
(a = 1.4 µm, 2.5 body lengths/s, Δd ≈ 0.7 µm) sees |o| ≈ 0.03 at 50 µm and 0.2 at 20 µm, and
tens within a few µm of the source, where the field is steep. Measured on the default bed (the
run-and-rotate heuristic, 10 robots, 150 s, both signs about equally often), the 5-95 % range
of |o| was 4e-4 … 0.09 at (a, speed) = (0.5 µm, 0.5 bl/s), 2e-3 … 7 at (1.4 µm, 2.5 bl/s; the
robots reach the source, 99 % below 40) and 1e-3 … 0.9 at (3 µm, 0.5 bl/s); larger values (up
to a few hundred) are rare. The grid is therefore uniform in u = asinh(o / s):

    o_i = ±s·sinh(u_i),  u_i = (i + 1/2)·Δu,  i = 0 … n−1,  Δu = asinh(o_max / s) / (n − 1/2)

with s = ``linear_scale`` = 0.01, o_max = ``max_observation`` = 50 and n = ``points_per_sign`` =
44 (88 points, no point at o = 0; the innermost are ±0.00106, the outermost ±50). The spacing is
≈ 0.0021 near zero (linear for |o| ≲ s), ≈ 0.024 at |o| = 0.1, ≈ 0.24 at 1 and ≈ 10 at 50:
dense where |o| is small and common, sparse where it is large and rare, with about 11 points per
decade of |o| above s. Every grid point weighs the same in the descriptor distances, so each
decade of |o| counts about equally. (Trained networks fed raw observations hardly tell
|o| < 1e-3 from 0, so the grid need not reach lower.) Trained networks see the grid through
their own frozen observation normaliser when they have one (``LearnedPolicy.normalise``), so the
descriptor is always in raw observation units.

Phenotype rules
---------------
The mean descriptor of a cluster is summarised by four regions of the grid, split at
``small_observation`` = s_o = 0.1 (|o| < 0.1: weak gradients, far from the source or moving
across the gradient; |o| ≥ 0.1: strong gradients, near the source):

    LN  o ≤ −s_o      large negative: receding, near the source    30 grid points
    SN  −s_o < o < 0  small negative                               14 grid points
    SP  0 < o < s_o   small positive                               14 grid points
    LP  o ≥ s_o       large positive: approaching, near the source  30 grid points

(the counts are those of the default grid)

P(r, a) is the mean of π(a | o) over the grid points of region r, and N = LN ∪ SN, P = SP ∪ LP
are the two halves of the grid. An action *dominates* a region when its mean
probability there exceeds ``dominance`` = 0.5 (more likely than all the others together, so at
most one action dominates a region). With T = translate, CCW / CW = rotate counter-clockwise /
clockwise, I = idle, rotation = CCW + CW, the rules are applied in this order and the first that
holds names the cluster (anything else is "unnamed"):

* **Run-and-Rotate CCW**: CCW dominates N and T dominates P (rotate while the signal falls, run
  while it rises, with the transition around o = 0; the heuristic ``RunAndRotatePolicy``). The
  halves, not the four regions, are used because a network fed raw observations changes little
  between o = −0.001 and o = +0.001, so its transition is smeared over the weak-signal regions.
* **Run-and-Rotate CW**: the same with CW dominating N.
* **Brownian Piloting**: I dominates LN, T dominates SN and LP (idle on strong negative signals
  and let Brownian rotation reorient; translate on weak negative and strong positive ones); SP is
  not constrained.
* **Search-and-Sit**: T dominates SN and SP while P(LN, T) < 1 − dominance and
  P(LP, T) < 1 − dominance (translate on weak signals of either sign, idle or rotate on strong
  ones, i.e. near the source; idling and rotating are not told apart, they are equivalent once
  the flow carries the robot).
* **Gradient Gliding**: T dominates LN and LP, and the rotation share in the weak-signal region
  (mean over SN ∪ SP of P(CCW) + P(CW)) is at least ``minor`` = 0.2 (nearly continuous
  translation, rotating only when the signal is weak).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from taichi_capillary.config import require
from taichi_capillary.envs.chemotaxis import Action

TRANSLATE, ROTATE_CCW, ROTATE_CW, IDLE = sorted(Action)  # columns of a descriptor
REGIONS = ("LN", "SN", "SP", "LP")
"""The grid regions of the phenotype rules: large negative, small negative, small positive,
large positive observation."""
RUN_AND_ROTATE_CCW = "Run-and-Rotate CCW"
RUN_AND_ROTATE_CW = "Run-and-Rotate CW"
BROWNIAN_PILOTING = "Brownian Piloting"
SEARCH_AND_SIT = "Search-and-Sit"
GRADIENT_GLIDING = "Gradient Gliding"
UNNAMED = "unnamed"
PHENOTYPES = (RUN_AND_ROTATE_CCW, RUN_AND_ROTATE_CW, BROWNIAN_PILOTING, SEARCH_AND_SIT,
              GRADIENT_GLIDING, UNNAMED)
"""Every phenotype name, in the order of the rules (unnamed last)."""


@dataclass(frozen=True)
class ObservationGrid:
    """Observation values at which every policy's action probabilities are evaluated."""

    max_observation: float = 50.0
    """Largest |o| on the grid (the outermost points are ±this)."""
    linear_scale: float = 0.01
    """s of o = ±s·sinh(u): the grid is about linear for |o| < s and logarithmic above."""
    points_per_sign: int = 44
    """Grid points on each sign (the grid has twice as many, none at o = 0)."""

    def __post_init__(self) -> None:
        require(math.isfinite(self.max_observation) and self.max_observation > 0,
                f"grid max_observation must be a positive number, got {self.max_observation}")
        require(0 < self.linear_scale < self.max_observation,
                f"grid linear_scale must be in (0, max_observation = {self.max_observation}), "
                f"got {self.linear_scale}")
        require(self.points_per_sign >= 4,
                f"grid points_per_sign must be at least 4, got {self.points_per_sign}")

    def values(self) -> np.ndarray:
        """The grid, ascending, float64 [2 · points_per_sign]."""
        n = self.points_per_sign
        step = math.asinh(self.max_observation / self.linear_scale) / (n - 0.5)
        positive = self.linear_scale * np.sinh((np.arange(n) + 0.5) * step)
        return np.concatenate([-positive[::-1], positive])


@dataclass(frozen=True)
class PhenotypeRules:
    """Thresholds of the phenotype rules (module docstring)."""

    small_observation: float = 0.1
    """|o| below this is a weak signal (regions SN, SP), at or above a strong one (LN, LP)."""
    dominance: float = 0.5
    """An action dominates a region when its mean probability there exceeds this (>= 0.5, so
    that one action at most dominates a region)."""
    minor: float = 0.2
    """Gradient Gliding needs at least this rotation share on weak signals."""

    def __post_init__(self) -> None:
        require(self.small_observation > 0,
                f"small_observation must be positive, got {self.small_observation}")
        require(0.5 <= self.dominance < 1,
                f"dominance must be in [0.5, 1) so that one action at most dominates a region, "
                f"got {self.dominance}")
        require(0 < self.minor < 1, f"minor must be in (0, 1), got {self.minor}")


def region_masks(grid: np.ndarray, small_observation: float) -> np.ndarray:
    """bool [4 regions (REGIONS), K]: which grid points belong to LN, SN, SP, LP."""
    grid = np.asarray(grid, dtype=float)
    masks = np.stack([grid <= -small_observation,
                      (grid > -small_observation) & (grid < 0),
                      (grid > 0) & (grid < small_observation),
                      grid >= small_observation])
    empty = [REGIONS[r] for r in range(len(REGIONS)) if not masks[r].any()]
    if empty:
        raise ValueError(f"the observation grid [{grid.min():.3g}, {grid.max():.3g}] has no "
                         f"points in region(s) {empty} of small_observation = "
                         f"{small_observation}: choose small_observation inside the grid")
    return masks


def region_probabilities(descriptor: np.ndarray, grid: np.ndarray,
                         small_observation: float) -> np.ndarray:
    """P(r, a) [4 regions, 4 actions]: mean action probabilities over each region's points.

    ``descriptor`` is π(a | o) [K, 4] on ``grid`` [K]."""
    descriptor = np.asarray(descriptor, dtype=float)
    masks = region_masks(grid, small_observation)
    return np.stack([descriptor[mask].mean(axis=0) for mask in masks])


def name_phenotype(descriptor: np.ndarray, grid: np.ndarray,
                   rules: PhenotypeRules | None = None) -> str:
    """The phenotype of π(a | o) [K, 4] on ``grid`` by the rules of the module docstring."""
    rules = rules or PhenotypeRules()
    p = region_probabilities(descriptor, grid, rules.small_observation)
    ln, sn, sp, lp = range(len(REGIONS))
    grid = np.asarray(grid, dtype=float)
    descriptor = np.asarray(descriptor, dtype=float)
    negative = descriptor[grid < 0].mean(axis=0)
    positive = descriptor[grid > 0].mean(axis=0)

    def dominates(region: int, action: int) -> bool:
        return bool(p[region, action] > rules.dominance)

    if positive[TRANSLATE] > rules.dominance:
        if negative[ROTATE_CCW] > rules.dominance:
            return RUN_AND_ROTATE_CCW
        if negative[ROTATE_CW] > rules.dominance:
            return RUN_AND_ROTATE_CW
    if dominates(ln, IDLE) and dominates(sn, TRANSLATE) and dominates(lp, TRANSLATE):
        return BROWNIAN_PILOTING
    if (dominates(sn, TRANSLATE) and dominates(sp, TRANSLATE)
            and p[ln, TRANSLATE] < 1 - rules.dominance and p[lp, TRANSLATE] < 1 - rules.dominance):
        return SEARCH_AND_SIT
    weak_rotation = float(np.mean(p[[sn, sp]][:, [ROTATE_CCW, ROTATE_CW]].sum(axis=1)))
    if dominates(ln, TRANSLATE) and dominates(lp, TRANSLATE) and weak_rotation >= rules.minor:
        return GRADIENT_GLIDING
    return UNNAMED
