"""The paper's numbers at the points of its phase diagram it states, beside ours.

The paper gives few numbers in its text (its Figure 2 is a colour map): the best point,
(1.4 µm, 2.5 body lengths/s) with 80 % success; that the fastest robots there do worse
("maximum propulsion does not guarantee maximum success"); a forbidden regime for small,
slow robots; and equilibrium distances of successful strategies between 2 and 11 µm over the
grid. ``comparison_rows`` puts ours beside them from a sweep's ``phase_diagram.h5`` table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

PAPER_POINTS: dict[tuple[float, float], dict[str, Any]] = {
    (1.4, 2.5): {"success": 0.80, "claim": "highest success probability of the grid, 80 %"},
    (1.4, 5.0): {"success": None,
                 "claim": "below the 80 % of 2.5 bl/s (maximum propulsion does not guarantee "
                          "maximum success)"},
    (0.5, 0.5): {"success": 0.0, "claim": "inside the forbidden regime for small, slow robots"},
}
"""(radius µm, speed bl/s) -> the paper's success probability there (None: not stated as a
number) and its claim in words."""

PAPER_EQUILIBRIUM_RANGE_UM = (2.0, 11.0)
"""Equilibrium distances of the paper's successful strategies over the whole grid."""


def _point_index(table: dict[str, np.ndarray], point: tuple[float, float]
                 ) -> tuple[int, int] | None:
    radii = [float(r) for r in table["radius_um"]]
    speeds = [float(v) for v in table["speed_bl_per_s"]]
    for i, r in enumerate(radii):
        for j, v in enumerate(speeds):
            if np.isclose(r, point[0]) and np.isclose(v, point[1]):
                return i, j
    return None


def comparison_rows(table: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """One row per paper point present in ``table`` (a ``sweeps.results.tabulate`` table):
    the paper's success and claim, and ours: success by both rules with their intervals,
    cumulative reward, equilibrium distance and time over the successful members, and
    run-and-rotate's success where the sweep deployed it."""
    rows = []
    for point, paper in PAPER_POINTS.items():
        index = _point_index(table, point)
        if index is None:
            continue

        def value(name: str, index: tuple[int, int] = index) -> float:
            return float(table[name][index]) if name in table else float("nan")

        rows.append({
            "radius_um": point[0], "speed_bl_per_s": point[1],
            "paper_success": paper["success"], "paper_claim": paper["claim"],
            "members": int(value("members")), "successes": int(value("successes")),
            "success": value("success_probability"),
            "ci": (value("ci_low"), value("ci_high")),
            "sustained": value("sustained_probability"),
            "sustained_ci": (value("sustained_ci_low"), value("sustained_ci_high")),
            "cumulative_reward": value("cumulative_reward"),
            "equilibrium_distance_um": value("equilibrium_distance_um"),
            "time_to_equilibrium_s": value("time_to_equilibrium_s"),
            "run_and_rotate_success": value("heuristic_success_probability"),
            "agrees": _agrees(paper["success"], value("ci_low"), value("ci_high")),
        })
    return rows


def _agrees(paper: float | None, low: float, high: float) -> bool | None:
    """Whether the paper's number lies inside our 95 % interval (None: nothing to compare)."""
    if paper is None or not (np.isfinite(low) and np.isfinite(high)):
        return None
    return bool(low <= paper <= high)


def comparison_markdown(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""
    def percent(x: float) -> str:
        return "–" if x is None or not np.isfinite(x) else f"{x:.0%}"

    def interval(pair: tuple[float, float]) -> str:
        return "" if not all(np.isfinite(pair)) else f" [{pair[0]:.0%}, {pair[1]:.0%}]"

    lines = ["| point (µm, bl/s) | paper | ours: reached (95 % CI) | ours: sustained | "
             "run-and-rotate | eq. distance (µm) | time to eq. (s) | cumulative reward |"
             " paper inside our CI |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        agrees = {None: "–", True: "yes", False: "no"}[row["agrees"]]
        lines.append(
            f"| ({row['radius_um']:g}, {row['speed_bl_per_s']:g}) | "
            f"{percent(row['paper_success'])}: {row['paper_claim']} | "
            f"{row['successes']}/{row['members']} = {percent(row['success'])}"
            f"{interval(row['ci'])} | {percent(row['sustained'])}{interval(row['sustained_ci'])}"
            f" | {percent(row['run_and_rotate_success'])} | "
            f"{row['equilibrium_distance_um']:.1f} | {row['time_to_equilibrium_s']:.0f} | "
            f"{row['cumulative_reward']:.3g} | {agrees} |")
    return "\n".join(lines)
