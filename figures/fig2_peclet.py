"""Success against the translational and rotational Péclet numbers (paper appendix).

Each grid point of a sweep (or a transfer run) is one marker: its success probability with the
95 % Wilson interval against Pe_t = v·2a/D_t and Pe_r = v/(2a·D_r) (water), coloured by radius.

    python figures/fig2_peclet.py runs/quick --out fig2_peclet.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import style  # noqa: E402
from fig2_phase_diagram import read  # noqa: E402
from matplotlib import pyplot as plt  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="sweep or transfer output folder")
    parser.add_argument("--medium", choices=["water", "plasma"], default="water")
    parser.add_argument("--out", type=Path, default=Path("fig2_peclet.png"))
    args = parser.parse_args()
    style.apply()
    table = read(args.folder)
    radius = np.broadcast_to(table["radius_um"][:, None], table["success_probability"].shape)
    success = table["success_probability"]
    error = np.clip(np.stack([success - table["ci_low"], table["ci_high"] - success]), 0, None)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), layout="constrained", sharey=True)
    for ax, kind, label in ((axes[0], "t", "Pe_t = v·2a / D_t"),
                            (axes[1], "r", "Pe_r = v / (2a·D_r)")):
        pe = table[f"pe_{kind}_{args.medium}"]
        ax.errorbar(pe.ravel(), success.ravel(), yerr=error.reshape(2, -1), fmt="none",
                    ecolor="0.6", elinewidth=0.8)
        points = ax.scatter(pe.ravel(), success.ravel(), c=radius.ravel(), cmap="cividis",
                            edgecolors="black", linewidths=0.4, zorder=3)
        ax.axvline(1.0, color="black", linestyle=":", linewidth=1)
        ax.set_xscale("log")
        ax.set_xlabel(f"{label} ({args.medium})")
        ax.set_ylim(-0.05, 1.05)
    axes[0].set_ylabel("success probability (95 % Wilson interval)")
    fig.colorbar(points, ax=axes, label="robot radius a (µm)")
    style.save(fig, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
