"""One style for every figure: fonts, colour maps readable in greyscale and by colour-blind
readers (viridis, cividis, magma), and the Pe = 1 lines of the phase diagrams."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SEQUENTIAL = "viridis"
"""Colour map of quantities that grow (success, reward)."""
DIVERGING_FREE = "cividis"
"""Colour map of distances and times (perceptually uniform, colour-blind safe)."""
FIELD = "magma"
"""Colour map of the chemical field f = 1/d_s (log scale; perceptually uniform)."""
PECLET_STYLES = {("translational", "water"): ("white", "-"),
                 ("translational", "plasma"): ("white", ":"),
                 ("rotational", "water"): ("black", "-"),
                 ("rotational", "plasma"): ("black", ":")}
"""Colour and line style of each Pe = 1 line."""


def apply() -> None:
    plt.rcParams.update({"font.size": 9, "axes.titlesize": 9, "axes.labelsize": 9,
                         "legend.fontsize": 7, "figure.dpi": 110, "savefig.dpi": 150})


def grid_axes(ax, radii: np.ndarray, speeds: np.ndarray) -> None:
    """Categorical axes: radius along x, speed along y, one cell per grid point."""
    ax.set_xticks(range(len(radii)), [f"{r:g}" for r in radii])
    ax.set_yticks(range(len(speeds)), [f"{v:g}" for v in speeds])
    ax.set_xlabel("robot radius a (µm)")
    ax.set_ylabel("swim speed (body lengths/s)")


def to_index(values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Positions of ``values`` on a categorical axis: linear in log(value) between grid values,
    extended by the end segments half a cell beyond the first and last values (NaN further)."""
    logs, positions = np.log(np.asarray(grid, dtype=float)), np.arange(len(grid), dtype=float)
    x = np.log(np.asarray(values, dtype=float))
    if len(grid) == 1:
        return np.where(np.isclose(x, logs[0]), 0.0, np.nan)
    inside = np.interp(x, logs, positions)
    low = (x - logs[0]) / (logs[1] - logs[0])
    high = len(grid) - 1 + (x - logs[-1]) / (logs[-1] - logs[-2])
    index = np.where(x < logs[0], low, np.where(x > logs[-1], high, inside))
    return np.where((index >= -0.5) & (index <= len(grid) - 0.5), index, np.nan)


def peclet_lines(ax, radii: np.ndarray, speeds: np.ndarray) -> None:
    """The Pe_t = 1 and Pe_r = 1 lines (water, plasma) on categorical grid axes."""
    from taichi_capillary.peclet import peclet_boundary_curves

    # radii half a cell beyond the grid on both sides (log-linear extension)
    logs = np.log(radii)
    step_low = logs[1] - logs[0] if len(radii) > 1 else 0.1
    step_high = logs[-1] - logs[-2] if len(radii) > 1 else 0.1
    fine = np.exp(np.linspace(logs[0] - 0.5 * step_low, logs[-1] + 0.5 * step_high, 400))
    for (kind, medium), boundary in peclet_boundary_curves(fine).items():
        colour, style = PECLET_STYLES[(kind, medium)]
        label = f"Pe_{kind[0]} = 1 ({medium})"
        ax.plot(to_index(fine, radii), to_index(boundary, speeds), color=colour,
                linestyle=style, linewidth=1.4, label=label)


def save(fig, path) -> None:
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    fig.savefig(tmp, bbox_inches="tight")
    tmp.replace(path)
    plt.close(fig)
