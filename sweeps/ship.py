"""Ship a sweep's compact results (tables, member records, best checkpoints, optional transfer
and strategy files, a manifest with checksums) into a folder of the docs, e.g.

    python sweeps/ship.py runs/paper-slice --out docs/results/paper-slice \\
        --transfer runs/paper-slice-transfer --strategies runs/paper-slice-strategies
    python sweeps/ship.py --verify docs/results/paper-slice
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep", type=Path, nargs="?", help="a complete sweep folder")
    parser.add_argument("--out", type=Path, help="destination, e.g. docs/results/NAME")
    parser.add_argument("--transfer", type=Path, help="a transfer run folder to ship beside")
    parser.add_argument("--strategies", type=Path, help="a strategy analysis folder")
    parser.add_argument("--verify", type=Path,
                        help="check a shipped folder against its MANIFEST.json and exit")
    args = parser.parse_args(argv)
    from taichi_capillary.sweeps.shipping import ship, verify

    if args.verify is not None:
        problems = verify(args.verify)
        print("\n".join(problems) or f"{args.verify}: every file matches its manifest")
        return 1 if problems else 0
    if args.sweep is None or args.out is None:
        parser.error("give a sweep folder and --out (or --verify FOLDER)")
    manifest = ship(args.sweep, args.out, transfer=args.transfer, strategies=args.strategies)
    print(f"shipped {manifest['members']} members, {len(manifest['files'])} files, "
          f"{manifest['total_bytes'] / 1e6:.1f} MB into {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
