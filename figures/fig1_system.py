"""Figure 1: the system (paper Fig. 1, extended).

Panels: a) the capillary bed with the lattice-Boltzmann flow speed and the source; b) the
chemical field f = 1/d_s of the source(s), walls respected, with the 20 µm success circle;
c) a snapshot of the robots and RBCs of one deployment over the walls; d) the robot's four
actions and its observation. Reads DIR/deploy.h5 of 'capillary deploy' (with
--record-particles-every-s for the RBCs) and, when given, the field.h5 of 'capillary field';
without --field the field is recomputed from the deployment's bed and sources (fast marching,
well under a second; the same settings as the deployment's scene).

    capillary deploy --policy run-and-rotate --duration-s 120 --record-particles-every-s 1 \\
        --out runs/deploy
    python figures/fig1_system.py runs/deploy --out fig1.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import matplotlib  # noqa: E402
import numpy as np  # noqa: E402
import style  # noqa: E402
from matplotlib import pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, FancyArrowPatch  # noqa: E402

from taichi_capillary.movie import (  # noqa: E402
    RBC_COLOUR,
    ROBOT_COLOUR,
    SOURCE_COLOUR,
    WALL_COLOUR,
    ZOOM_HALF_WIDTH_UM,
    MovieData,
    draw_sources,
    draw_speed_map,
    load_movie_data,
    particle_layer,
    show_frame,
)


def read_field(deployment: Path, field_path: Path | None, data: MovieData):
    """The chemical field: ``field_path`` (field.h5), else recomputed from the deployment."""
    from taichi_capillary.field import FieldConfig, compute_field, load_field
    from taichi_capillary.geometry import Geometry
    from taichi_capillary.runs import RunFolder

    if field_path is not None:
        if not field_path.exists():
            raise SystemExit(f"{field_path} does not exist: run 'capillary field --out "
                             f"{field_path}', or leave out --field")
        return load_field(field_path)
    scene = RunFolder(deployment).read_json(RunFolder.SUMMARY).get("scene", {})
    config = FieldConfig(sources_um=tuple(map(tuple, data.sources_um)),
                         upscale=int(scene.get("upscale", 4)),
                         combine=scene.get("combine", "sum"))
    geometry = Geometry(data.mask.astype(np.uint8), data.dx_um, "deployment")
    return compute_field(geometry, config)


def _map_axes(ax, data: MovieData, title: str) -> None:
    ax.set_xlim(0, data.width_um)
    ax.set_ylim(0, data.height_um)
    ax.set_xlabel("x (µm)")
    ax.set_ylabel("y (µm)")
    ax.set_title(title)


def flow_panel(fig, ax, data: MovieData) -> None:
    image = draw_speed_map(ax, data, cmap=style.SEQUENTIAL)
    draw_sources(ax, data, circle=False, markersize=12)
    fig.colorbar(image, ax=ax, shrink=0.8, label="flow speed / mean fluid speed")
    peak = float(np.max(data.flow_speed[data.mask]))
    _map_axes(ax, data, f"a) capillary bed and LB flow (peak/mean {peak:.2f})")


def field_panel(fig, ax, field, data: MovieData) -> None:
    extent = (0, field.mask.shape[1] * field.dx_um, 0, field.mask.shape[0] * field.dx_um)
    shown = np.where((field.mask > 0) & (field.concentration > 0), field.concentration, np.nan)
    image = ax.imshow(shown, origin="lower", extent=extent, cmap=style.FIELD,
                      norm=matplotlib.colors.LogNorm(), interpolation="nearest")
    ax.set_facecolor(WALL_COLOUR)
    draw_sources(ax, data, markersize=12)
    fig.colorbar(image, ax=ax, shrink=0.8, label="f = 1/d_s (1/µm)")
    _map_axes(ax, data, f"b) chemical field, walls respected (dashed: "
                        f"{data.success_radius_um:g} µm)")


def _particles(ax, data: MovieData, frame: int, shifts: tuple[float, ...] = (0.0,)) -> None:
    """The flow-speed map in grey, the sources, RBCs and robots (with their orientation) of
    ``frame``, repeated at the periodic y ``shifts`` (the movie's layers)."""
    draw_speed_map(ax, data, shifts)
    draw_sources(ax, data, markersize=12)
    show_frame(particle_layer(ax, data, shifts, robot_edge_width=0.7), data, frame)


def snapshot_panel(fig, ax, data: MovieData, frame: int) -> None:
    _particles(ax, data, frame)
    handles = []
    if data.rbc_position_um is not None:
        handles.append(plt.Line2D([], [], marker="o", color=RBC_COLOUR, linestyle="none",
                                  label=f"RBCs ({data.rbc_position_um.shape[1]}, "
                                        f"a = {data.rbc_radius_um:g} µm)"))
    handles.append(plt.Line2D([], [], marker="o", color=ROBOT_COLOUR, markeredgecolor="black",
                              linestyle="none",
                              label=f"robots ({data.robot_position_um.shape[1]}, "
                                    f"a = {data.robot_radius_um:g} µm)"))
    ax.legend(handles=handles, loc="lower left", fontsize=7, facecolor="0.9")
    note = "" if data.rbc_position_um is not None else " (RBCs not recorded)"
    _map_axes(ax, data, f"c) robots and RBCs at t = {data.time_s[frame]:g} s{note}")
    # a zoom around the first source, in the walls at the lower right (y periodic)
    zoom = ax.inset_axes((0.76, 0.015, 0.235, 0.235))
    _particles(zoom, data, frame, (0.0, data.height_um, -data.height_um))
    x, y = data.sources_um[0]
    zoom.set_xlim(x - ZOOM_HALF_WIDTH_UM, x + ZOOM_HALF_WIDTH_UM)
    zoom.set_ylim(y - ZOOM_HALF_WIDTH_UM, y + ZOOM_HALF_WIDTH_UM)
    zoom.set_xticks([])
    zoom.set_yticks([])
    zoom.set_title(f"±{ZOOM_HALF_WIDTH_UM:g} µm", fontsize=6, color="white", pad=2)
    for spine in zoom.spines.values():
        spine.set_edgecolor(SOURCE_COLOUR)


def actions_panel(ax) -> None:
    """The four actions (translate, rotate CCW, rotate CW, idle; docs/model.md#learning) and
    the observation."""
    ax.set_xlim(0, 4)
    ax.set_ylim(-0.2, 2.6)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    labels = ("translate\nv = n·2a", "rotate CCW\nω = +600°/s", "rotate CW\nω = −600°/s",
              "idle\nBrownian only")
    for k, label in enumerate(labels):
        centre = (0.5 + k, 1.55)
        ax.add_patch(Circle(centre, 0.22, facecolor=ROBOT_COLOUR, edgecolor="black"))
        ax.plot([centre[0], centre[0] + 0.22], [centre[1]] * 2, color="black", linewidth=1.2)
        if k == 0:
            arrow = FancyArrowPatch((centre[0] + 0.25, centre[1]), (centre[0] + 0.48,
                                                                   centre[1]),
                                    arrowstyle="-|>", mutation_scale=12, color="black")
            ax.add_patch(arrow)
        elif k in (1, 2):
            sign = 1 if k == 1 else -1
            arrow = FancyArrowPatch((centre[0] + 0.3, centre[1] - sign * 0.2),
                                    (centre[0] + 0.3 * 0.2, centre[1] + sign * 0.36),
                                    connectionstyle=f"arc3,rad={0.5 * sign}", arrowstyle="-|>",
                                    mutation_scale=12, color="black",
                                    linestyle="-" if k == 1 else "--")
            ax.add_patch(arrow)
        ax.text(centre[0], 0.95, label, ha="center", va="top", fontsize=7)
    ax.text(2.0, 2.35, "actions a ∈ {translate, CCW, CW, idle}, one per Δt = 0.1 s",
            ha="center", fontsize=7)
    ax.text(2.0, 0.05, "observation o = w·Δf (w = 100): the change of f = 1/d_s\n"
                       "at the robot since the last decision", ha="center", fontsize=7)
    ax.set_title("d) the robot's actions and observation")


def draw(data: MovieData, field, out: Path, frame: int, title: str = "") -> None:
    style.apply()
    fig, axes = plt.subplots(2, 2, figsize=(10, 8.6), layout="constrained")
    flow_panel(fig, axes[0, 0], data)
    field_panel(fig, axes[0, 1], field, data)
    snapshot_panel(fig, axes[1, 0], data, frame)
    actions_panel(axes[1, 1])
    if title:
        fig.suptitle(title)
    style.save(fig, out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="output folder of 'capillary deploy'")
    parser.add_argument("--field", type=Path, help="field.h5 of 'capillary field' (default: "
                        "recomputed from the deployment's bed and sources)")
    parser.add_argument("--group", help="policy group of deploy.h5 (default: the first)")
    parser.add_argument("--time-s", type=float, help="time of the snapshot (default: the last "
                        "recorded frame)")
    parser.add_argument("--out", type=Path, default=Path("fig1_system.png"))
    args = parser.parse_args(argv)
    try:
        data = load_movie_data(args.folder, args.group)
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))
    frame = (len(data.time_s) - 1 if args.time_s is None
             else int(np.argmin(np.abs(data.time_s - args.time_s))))
    draw(data, read_field(args.folder, args.field, data), args.out, frame,
         f"{args.folder.name}: the simulated system")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
