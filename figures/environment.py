"""Figure: the simulated environment (paper Fig. 1): flow speed and chemical field.

    capillary lbm solve --out flow.h5
    capillary field --flow flow.h5 --out field.h5
    python figures/environment.py flow.h5 field.h5 --out environment.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import h5py  # noqa: E402
import matplotlib  # noqa: E402
import numpy as np  # noqa: E402
import style  # noqa: E402
from matplotlib import pyplot as plt  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("flow", type=Path, help="flow.h5")
    parser.add_argument("field", type=Path, help="field.h5")
    parser.add_argument("--out", type=Path, default=Path("environment.png"))
    args = parser.parse_args()
    for path in (args.flow, args.field):
        if not path.exists():
            parser.error(f"{path} does not exist (see the commands in this script's help)")
    with h5py.File(args.flow, "r") as handle:
        mask = handle["mask"][...] > 0
        speed = np.linalg.norm(handle["velocity"][...], axis=-1)
        dx = float(handle.attrs["dx_um"])
    with h5py.File(args.field, "r") as handle:
        concentration = handle["concentration"][...]
        fine_dx = float(handle.attrs["dx_um"])
        fine_mask = handle["mask"][...] > 0
    extent = (0, mask.shape[1] * dx, 0, mask.shape[0] * dx)
    style.apply()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), layout="constrained")
    image = axes[0].imshow(np.where(mask, speed, np.nan), origin="lower", extent=extent,
                           cmap=style.SEQUENTIAL, interpolation="nearest")
    fig.colorbar(image, ax=axes[0], label="flow speed / mean speed")
    axes[0].set_title(f"a) geometry and LB flow (peak/mean {speed[mask].max():.2f})")
    fine_extent = (0, fine_mask.shape[1] * fine_dx, 0, fine_mask.shape[0] * fine_dx)
    shown = np.where(fine_mask & (concentration > 0), concentration, np.nan)
    image = axes[1].imshow(shown, origin="lower", extent=fine_extent, cmap=style.FIELD,
                           norm=matplotlib.colors.LogNorm(), interpolation="nearest")
    fig.colorbar(image, ax=axes[1], label="f = 1/d_s (1/µm)")
    axes[1].set_title("b) chemical field, walls respected")
    for ax in axes:
        ax.set_facecolor("0.2")
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("y (µm)")
    style.save(fig, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
