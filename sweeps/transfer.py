"""Model transfer: one trained policy deployed at every point of the grid.

The robots' radius and speed change, the policy is fixed; MEMBERS deployments per point
(30 in the paper preset). Writes DIR/phase_diagram.h5 and DIR/summary.csv in the layout of
the phase-diagram sweep, and DIR/transfer.json. An interrupted run continues where it stopped.

    python sweeps/transfer.py --preset quick --out runs/quick-transfer \\
        --checkpoint runs/quick/shards/shard_0001/train/checkpoints/member_000.pt
    python figures/fig2_transfer.py runs/quick-transfer --out transfer.png
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from _arguments import (  # noqa: E402
    add_grid_arguments,
    add_run_arguments,
    resolved_arch,
    sweep_from_arguments,
)


def main(argv: list[str] | None = None) -> int:
    from phase_diagram import format_table

    from taichi_capillary.sweeps.transfer import run_transfer

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True,
                        help="a member checkpoint (.pt) of 'capillary train' or of a sweep")
    add_grid_arguments(parser)
    add_run_arguments(parser, "hide the progress bar")
    args = parser.parse_args(argv)
    if not args.checkpoint.exists():
        parser.error(f"checkpoint {args.checkpoint} does not exist")
    sweep = sweep_from_arguments(args)
    table = run_transfer(args.checkpoint, sweep, args.out, arch=resolved_arch(args),
                         threads=args.threads, progress=not args.no_progress)
    print(format_table(table))
    print(f"wrote {args.out / 'phase_diagram.h5'} and {args.out / 'summary.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
