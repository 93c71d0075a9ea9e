"""Plots of deployment results, drawn from ``deploy.h5`` only."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    """Write the figure atomically (temporary file, then rename)."""
    from taichi_capillary.io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, format="png")


def plot_flow_speed(flow, path: str | Path, title: str = "",
                    sources_um: Sequence[Sequence[float]] | None = None) -> Path:
    """Draw the normalised speed |u| / mean over the fluid (walls grey), with the chemical
    sources ``sources_um`` (e.g. ``scene.field.sources_um``) as stars if given."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mask = np.asarray(flow.mask) > 0
    speed = np.where(mask, np.linalg.norm(flow.velocity, axis=-1), np.nan)
    height, width = mask.shape[0] * flow.dx_um, mask.shape[1] * flow.dx_um
    fig, ax = plt.subplots(figsize=(6.0, 5.2))
    ax.set_facecolor("0.3")
    image = ax.imshow(speed, origin="lower", extent=(0, width, 0, height), cmap="viridis",
                      interpolation="nearest")
    for x, y in sources_um or ():
        ax.plot(x, y, marker="*", color="gold", markersize=12, markeredgecolor="k")
    fig.colorbar(image, ax=ax, shrink=0.85, label="speed / mean fluid speed")
    ax.set_xlabel("x (µm)")
    ax.set_ylabel("y (µm)")
    ax.set_title(f"{title} steady flow: peak/mean {np.nanmax(speed) / np.nanmean(speed):.2f}"
                 .strip())
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def read_sources_um(handle: h5py.File) -> np.ndarray:
    """The chemical sources [K, 2] (µm) of a deploy.h5: ``sources_um``, or the single
    ``source_um`` of files written by older versions."""
    if "sources_um" in handle.attrs:
        return np.asarray(handle.attrs["sources_um"], dtype=float).reshape(-1, 2)
    if "source_um" in handle.attrs:
        return np.asarray(handle.attrs["source_um"], dtype=float).reshape(-1, 2)
    raise ValueError(f"{handle.filename} has no sources_um attribute; is it a deploy.h5 written "
                     "by 'capillary deploy'?")


def plot_deployment(folder: str | Path) -> list[Path]:
    """Draw ``trajectories.png`` and ``distance.png`` into ``folder`` from its deploy.h5."""
    folder = Path(folder)
    path = folder / "deploy.h5"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: run 'capillary deploy --out {folder}'")
    plt = _pyplot()
    with h5py.File(path, "r") as handle:
        mask = handle["mask"][...]
        speed = handle["flow_speed"][...]
        dx = float(handle.attrs["dx_um"])
        sources = read_sources_um(handle)
        groups = {name: {key: handle[name][key][...] for key in handle[name]}
                  for name in handle if isinstance(handle[name], h5py.Group)}
    height, width = mask.shape[0] * dx, mask.shape[1] * dx
    written = []

    fig, axes = plt.subplots(1, len(groups), figsize=(4.0 * len(groups) + 1.0, 4.2),
                             squeeze=False, layout="constrained")
    shown = np.where(mask > 0, speed, np.nan)
    for ax, (name, data) in zip(axes[0], groups.items(), strict=True):
        image = ax.imshow(shown, origin="lower", extent=(0, width, 0, height), cmap="Greys",
                          vmin=0.0, vmax=float(np.nanmax(shown)) * 1.3, interpolation="nearest")
        ax.set_facecolor("0.15")
        trajectory = data["trajectory_um"]  # [frame, env, robot, 2], y unwrapped
        env0 = trajectory[:, 0]
        for robot in range(env0.shape[1]):
            x = env0[:, robot, 0]
            y = np.mod(env0[:, robot, 1], height)
            jumps = np.nonzero(np.abs(np.diff(y)) > height / 2)[0] + 1
            for xs, ys in zip(np.split(x, jumps), np.split(y, jumps), strict=True):
                ax.plot(xs, ys, lw=0.9)
        for source in sources:
            ax.plot(*source, marker="*", color="gold", markersize=12, markeredgecolor="k")
            ax.add_patch(plt.Circle(tuple(source), 20.0, fill=False, color="gold", ls="--"))
        ax.set_title(name)
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("y (µm)")
    fig.colorbar(image, ax=axes[0].tolist(), shrink=0.8, label="flow speed / mean speed")
    fig.suptitle("robot trajectories of one deployment per policy (star: source, dashed: 20 µm)")
    out = folder / "trajectories.png"
    _save(fig, out)
    plt.close(fig)
    written.append(out)

    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    for name, data in groups.items():
        time_min = data["time_s"] / 60.0
        mean = data["mean_distance_um"]  # [frame, env]
        line = ax.plot(time_min, mean.mean(axis=1), lw=1.6, label=name)[0]
        if mean.shape[1] > 1:
            ax.fill_between(time_min, mean.min(axis=1), mean.max(axis=1), alpha=0.15,
                            color=line.get_color())
    ax.axhline(20.0, color="k", ls=":", lw=1, label="20 µm")
    ax.set_xlabel("time (min)")
    ax.set_ylabel("mean robot–source distance (µm)")
    ax.legend()
    ax.set_title("distance to the source (line: mean over deployments;\nband: range over "
                 "deployments)", fontsize=10)
    fig.tight_layout()
    out = folder / "distance.png"
    _save(fig, out)
    plt.close(fig)
    written.append(out)
    return written
