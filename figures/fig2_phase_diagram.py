"""Figure 2: the phase diagram over robot radius x swim speed, with the Pe = 1 lines.

Panels: a) success probability by the paper's rule (>= 8 of 10 robots within 20 µm at some
time of the deployment; colour, the cell's opacity is the success rate, the numbers are
successes/members), b) the stricter sustained rule (median count over the last quarter),
c) run-and-rotate deployed from the members' own starts (where the sweep has it: where it
succeeds and training does not, the training is to blame; where nothing succeeds, physics),
d) cumulative training reward, e) equilibrium distance to the source and f) time to
equilibrium, both over the successful members' arrived robots (empty where no member
succeeded). Reads DIR/phase_diagram.h5 of sweeps/phase_diagram.py (or of sweeps/transfer.py:
then panel d is empty, nothing was trained). Result folders of estimator version 1 have no
"reached" rule: panel a is then empty and panel b holds their success.

    python sweeps/phase_diagram.py --preset quick --out runs/quick
    python figures/fig2_phase_diagram.py runs/quick --out fig2.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import h5py  # noqa: E402
import numpy as np  # noqa: E402
import style  # noqa: E402
from matplotlib import pyplot as plt  # noqa: E402


def read(folder: Path) -> dict[str, np.ndarray]:
    path = folder / "phase_diagram.h5"
    if not path.exists():
        raise SystemExit(f"{path} does not exist: run sweeps/phase_diagram.py --out {folder}")
    with h5py.File(path, "r") as handle:
        return {name: handle[name][...] for name in handle}


def draw(table: dict[str, np.ndarray], out: Path, title: str = "") -> None:
    style.apply()
    radii, speeds = table["radius_um"], table["speed_bl_per_s"]
    # (array, successes, label, colour map, limits, unit)
    panels = [("success_probability", "successes", "a) success: reached (paper's rule)",
               style.SEQUENTIAL, (0, 1), "success probability"),
              ("sustained_probability", "sustained_successes", "b) success: sustained",
               style.SEQUENTIAL, (0, 1), "success probability"),
              ("heuristic_success_probability", "heuristic_successes",
               "c) run-and-rotate: reached", style.SEQUENTIAL, (0, 1), "success probability"),
              ("cumulative_reward", None, "d) cumulative training reward", style.SEQUENTIAL,
               None, "reward summed over episodes"),
              ("equilibrium_distance_um", None, "e) equilibrium distance (µm), successful",
               style.DIVERGING_FREE, None, "distance to the source (µm)"),
              ("time_to_equilibrium_s", None, "f) time to equilibrium (s), successful",
               style.DIVERGING_FREE, None, "time (s)")]
    fig, axes = plt.subplots(2, 3, figsize=(14, 8), layout="constrained")
    empty = np.full((len(radii), len(speeds)), np.nan)
    for ax, (name, count, label, cmap, limits, unit) in zip(axes.flat, panels, strict=True):
        values = table.get(name, empty).T  # rows: speeds
        finite = np.isfinite(values)
        vmin, vmax = limits or ((np.nanmin(values), np.nanmax(values)) if finite.any()
                                else (0, 1))
        image = ax.imshow(np.where(finite, values, np.nan), origin="lower", cmap=cmap,
                          vmin=vmin, vmax=vmax, aspect="auto", interpolation="nearest")
        if count is not None and finite.any():
            alpha = np.clip(0.25 + 0.75 * np.nan_to_num(values), 0, 1)
            image.set_alpha(alpha)
            members = table["heuristic_members" if name.startswith("heuristic")
                            else "members"]
            for i in range(len(radii)):
                for j in range(len(speeds)):
                    ax.text(i, j, f"{int(table[count][i, j])}/{int(members[i, j])}",
                            ha="center", va="center", fontsize=7, color="black")
        if not finite.any():
            ax.text(0.5, 0.5, "not available", transform=ax.transAxes, ha="center")
        flagged = table.get("flagged")
        if flagged is not None and flagged.any():
            i, j = np.nonzero(flagged)
            ax.plot(i + 0.35, j + 0.35, marker="x", color="red", markersize=7, linestyle="none",
                    label="safety counters above threshold")
        style.grid_axes(ax, radii, speeds)
        style.peclet_lines(ax, radii, speeds)
        ax.set_xlim(-0.5, len(radii) - 0.5)
        ax.set_ylim(-0.5, len(speeds) - 0.5)
        ax.set_title(label)
        fig.colorbar(image, ax=ax, shrink=0.85, label=unit)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=min(len(handles), 5),
                   facecolor="0.85")
    if title:
        fig.suptitle(title)
    style.save(fig, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="sweep output folder DIR")
    parser.add_argument("--out", type=Path, default=Path("fig2_phase_diagram.png"))
    args = parser.parse_args()
    table = read(args.folder)
    members = int(np.max(table["members"]))
    draw(table, args.out, f"{args.folder.name}: {members} member{'s' if members != 1 else ''} "
                          "per point")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
