"""Phase diagram: success over robot radius x swim speed (the paper's Figure 2).

Trains MEMBERS independent PPO agents at every grid point, batched into shards (one process
trains a mixed population of points and seeds), deploys each member's best checkpoint and
writes DIR/phase_diagram.h5 and DIR/summary.csv. Complete shards are skipped: the same command
started again continues a killed sweep.

    python sweeps/phase_diagram.py --preset quick --out runs/quick
    python sweeps/phase_diagram.py --preset paper --executor slurm --slurm-partition cpu \\
        --out runs/paper
    python figures/fig2_phase_diagram.py runs/quick --out fig2.png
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
    resolved_arch,
    sweep_from_arguments,
)


def build_parser() -> argparse.ArgumentParser:
    from taichi_capillary.sweeps import EXECUTORS

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_grid_arguments(parser)
    parser.add_argument("--members-per-shard", type=int,
                        help="members trained together in one process (default: the preset's, "
                             "lowered so that every local worker gets a shard)")
    parser.add_argument("--executor", choices=EXECUTORS, default="local",
                        help="local processes, Ray tasks or a SLURM array (submitit)")
    parser.add_argument("--workers", type=int,
                        help="shards at once (local: processes, default one per core with one "
                             "thread each; ray/slurm: default or 0 = no limit)")
    parser.add_argument("--threads", type=int,
                        help="threads per shard (default: cores / workers locally)")
    parser.add_argument("--arch", choices=["auto", "cpu", "cuda"], default="auto",
                        help="Taichi backend (default: auto, CUDA when a GPU is present)")
    parser.add_argument("--ray-address", help="running Ray cluster (default: start a local one)")
    parser.add_argument("--slurm-partition", help="SLURM partition")
    parser.add_argument("--slurm-time-min", type=int, default=720,
                        help="SLURM time limit per shard (minutes)")
    parser.add_argument("--slurm-cpus-per-task", type=int, default=4, help="CPUs per shard")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    from taichi_capillary.sweeps import ExecutorConfig, collect, run_shards
    from taichi_capillary.sweeps.executors import balance_shards

    args = build_parser().parse_args(argv)
    sweep = sweep_from_arguments(args, members_per_shard=args.members_per_shard)
    executor = ExecutorConfig(executor=args.executor, workers=args.workers,
                              threads=args.threads, arch=resolved_arch(args),
                              ray_address=args.ray_address, slurm_partition=args.slurm_partition,
                              slurm_time_min=args.slurm_time_min,
                              slurm_cpus_per_task=args.slurm_cpus_per_task)
    if args.members_per_shard is None:  # no idle cores: at least one shard per local worker
        sweep = balance_shards(sweep, args.out, executor)
    print(f"{len(sweep.points)} points x {sweep.members_per_point} members = "
          f"{len(sweep.members())} trainings of {sweep.episodes} episodes in "
          f"{len(sweep.shards())} shards -> {args.out}", file=sys.stderr)
    run_shards(sweep, args.out, executor, progress=not args.no_progress)
    table = collect(args.out)
    print(format_table(table))
    from taichi_capillary.reproduce.paper_points import comparison_markdown, comparison_rows

    rows = comparison_rows(table)
    if rows:
        print("\nthe paper's numbers beside ours:\n" + comparison_markdown(rows))
    print(f"wrote {args.out / 'phase_diagram.h5'} and {args.out / 'summary.csv'}")
    return 0


def format_table(table) -> str:
    speeds = table["speed_bl_per_s"]
    lines = ["success probability, reached rule (rows: radius µm, columns: speed bl/s)",
             "a \\ n " + "".join(f"{v:>7.1f}" for v in speeds)]
    for i, radius in enumerate(table["radius_um"]):
        lines.append(f"{radius:>6.2f}" + "".join(
            f"{table['success_probability'][i, j]:>7.2f}" for j in range(len(speeds))))
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
