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
    """Positions of ``values`` on a categorical axis (log-linear between grid values)."""
    return np.interp(np.log(values), np.log(grid), np.arange(len(grid)), left=np.nan,
                     right=np.nan)


def peclet_lines(ax, radii: np.ndarray, speeds: np.ndarray) -> None:
    """The Pe_t = 1 and Pe_r = 1 lines (water, plasma) on categorical grid axes."""
    from taichi_capillary.peclet import peclet_boundary_curves

    fine = np.geomspace(radii.min(), radii.max(), 200)
    for (kind, medium), boundary in peclet_boundary_curves(fine).items():
        colour, style = PECLET_STYLES[(kind, medium)]
        y = np.interp(np.log(boundary), np.log(speeds), np.arange(len(speeds)),
                      left=-0.5, right=len(speeds) - 0.5)
        inside = (boundary >= speeds.min() * 0.5) & (boundary <= speeds.max())
        label = f"Pe_{kind[0]} = 1 ({medium})"
        ax.plot(np.where(inside, to_index(fine, radii), np.nan), np.where(inside, y, np.nan),
                color=colour, linestyle=style, linewidth=1.2, label=label)


def save(fig, path) -> None:
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    fig.savefig(tmp, bbox_inches="tight")
    tmp.replace(path)
    plt.close(fig)
