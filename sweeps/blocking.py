"""Blocking sweep: N robots x radius, sources at the centre of every vessel at y = 90 µm, leak
rate per vessel and in total (docs/model.md#applications; library:
``taichi_capillary.applications.blocking``).

Writes DIR/blocking.json (settings, table of the settled leak per N and radius with its spread
over repeats, the policy's name, code version) and DIR/blocking.h5 (arrays); each robot count is
a part under DIR/parts/ and complete parts are skipped, so the same command continues a killed
sweep.

    python sweeps/blocking.py --preset quick --out runs/blocking
    python sweeps/blocking.py --preset quick --checkpoint runs/rr-1p8/checkpoints/member_000.pt \\
        --out runs/blocking-learned
    python figures/fig4_applications.py runs/blocking runs/unblocking --out fig4.png
"""

from __future__ import annotations

import argparse
import os
import sys
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from _arguments import add_run_arguments, float_list, resolved_arch  # noqa: E402


def int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers such as 0,4,8,16, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    from taichi_capillary.applications.blocking import PRESETS, blocking_preset, run_blocking

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="quick")
    parser.add_argument("--config", type=Path, help="TOML file with BlockingConfig keys")
    parser.add_argument("--radii", type=float_list, help="robot radii in µm, e.g. 1,1.8,2.6")
    parser.add_argument("--robots", type=int_list, help="robot counts, e.g. 0,4,8,16,32")
    parser.add_argument("--repeats", type=int, help="systems per (N, radius)")
    parser.add_argument("--duration-s", type=float, help="simulated seconds per deployment")
    parser.add_argument("--checkpoint", type=Path,
                        help="deploy this trained member (transferred to every radius) "
                             "instead of the heuristic run-and-rotate policy")
    parser.add_argument("--seed", type=int)
    add_run_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, help="output folder DIR")
    args = parser.parse_args(argv)
    values = tomllib.loads(args.config.read_text()) if args.config else {}
    if args.checkpoint is not None:
        if not args.checkpoint.exists():
            parser.error(f"checkpoint {args.checkpoint} does not exist")
        values.update(policy="learned", checkpoint=str(args.checkpoint))
    config = blocking_preset(args.preset, **values, radii_um=args.radii,
                             robot_counts=args.robots, repeats=args.repeats,
                             duration_s=args.duration_s, seed=args.seed)
    path = run_blocking(config, args.out, progress=not args.no_progress, arch=resolved_arch(args),
                        threads=args.threads)
    print(format_table(path))
    print(f"wrote {path} and {args.out / 'blocking.h5'}")
    return 0


def format_table(path: Path) -> str:
    import json

    report = json.loads(Path(path).read_text())
    lines = [f"policy: {report['policy']}; settled: {report['settled']}",
             f"{'N':>4}{'a (um)':>8}{'total leak':>12}{'std':>8}   per vessel"]
    for row in report["table"]:
        vessels = " ".join(f"{v:.3f}" for v in row["branches"])
        lines.append(f"{row['robots']:>4}{row['radius_um']:>8.2f}{row['total']:>12.4f}"
                     f"{row['total_std']:>8.4f}   {vessels}")
    lines.append(f"robots for a total leak < 5 %: {report['robots_for_leak_below_5_percent']}")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
