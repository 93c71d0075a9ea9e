"""Model transfer map: success of one trained policy deployed across the grid, beside the
success of policies trained at each point (when the sweep folder is given).

    python sweeps/transfer.py --preset quick --checkpoint PT --out runs/quick-transfer
    python figures/fig2_transfer.py runs/quick-transfer [--trained runs/quick] --out transfer.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import style  # noqa: E402
from fig2_phase_diagram import read  # noqa: E402
from matplotlib import pyplot as plt  # noqa: E402


def success_panel(ax, fig, table: dict[str, np.ndarray], title: str) -> None:
    radii, speeds = table["radius_um"], table["speed_bl_per_s"]
    values = table["success_probability"].T
    image = ax.imshow(values, origin="lower", cmap=style.SEQUENTIAL, vmin=0, vmax=1,
                      aspect="auto", interpolation="nearest")
    for i in range(len(radii)):
        for j in range(len(speeds)):
            ax.text(i, j, f"{int(table['successes'][i, j])}/{int(table['members'][i, j])}",
                    ha="center", va="center", fontsize=7,
                    color="white" if values[j, i] < 0.5 else "black")
    style.grid_axes(ax, radii, speeds)
    style.peclet_lines(ax, radii, speeds)
    ax.set_xlim(-0.5, len(radii) - 0.5)
    ax.set_ylim(-0.5, len(speeds) - 0.5)
    ax.set_title(title)
    fig.colorbar(image, ax=ax, shrink=0.85, label="success probability")


def training_cell(radii: np.ndarray, speeds: np.ndarray,
                  trained: dict) -> tuple[int, int] | None:
    """(radius index, speed index) of the grid cell of the training point; None when the
    grid does not hold it."""
    i = np.flatnonzero(np.isclose(np.asarray(radii, dtype=float), float(trained["radius_um"])))
    j = np.flatnonzero(np.isclose(np.asarray(speeds, dtype=float),
                                  float(trained["speed_bl_per_s"])))
    return (int(i[0]), int(j[0])) if i.size and j.size else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="transfer output folder")
    parser.add_argument("--trained", type=Path, help="the phase-diagram sweep folder")
    parser.add_argument("--out", type=Path, default=Path("fig2_transfer.png"))
    args = parser.parse_args()
    style.apply()
    transfer = read(args.folder)
    info = json.loads((args.folder / "transfer.json").read_text())
    trained_at = info["trained_task"]
    panels = 2 if args.trained else 1
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels, 4.2), layout="constrained",
                             squeeze=False)
    success_panel(axes[0, 0], fig, transfer,
                  f"one policy (trained at a = {trained_at['radius_um']:g} µm, "
                  f"{trained_at['speed_bl_per_s']:g} bl/s) everywhere")
    cell = training_cell(transfer["radius_um"], transfer["speed_bl_per_s"], trained_at)
    if cell is not None:  # the axes are categorical: the cell of the point, not its value
        i, j = cell
        axes[0, 0].add_patch(plt.Rectangle((i - 0.5, j - 0.5), 1, 1, fill=False,
                                           edgecolor="red", linewidth=2))
        axes[0, 0].plot(i, j + 0.3, marker="*", color="red", markersize=12, linestyle="none",
                        label="the policy was trained here")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(handles), 5),
               facecolor="0.85")
    if args.trained:
        success_panel(axes[0, 1], fig, read(args.trained), "policies trained at each point")
    style.save(fig, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
