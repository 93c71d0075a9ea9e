"""Learning with bfloat16 matrix products in the PPO update against float32, same seeds.

Trains populations on the default bed at the default point (radius 1.4 um, 2.5 body lengths/s)
with the trainer's PPO schedule, once with ``PPOConfig.matmul_dtype = None`` (float32, the
reference) and once with ``"bfloat16"``, for each root seed; a member's seed depends only on the
root seed and its index, so member k of the two runs starts from the same weights and the same
environment streams. Each run goes to ``OUT/<setting>_seed<seed>``; runs already complete are
skipped, so two processes (one per setting, ``--settings``) can share the cores.
``--compare`` only reads the folders and prints, per setting, the mean training reward per member
over episode windows (mean and standard error over all members of all seeds), the difference
bfloat16 - float32 member by member, and the measured learning time per episode.

``--timing EPISODES`` instead times the two settings in one process on one thread (a sweep
worker's setting), one trainer each, alternating episode by episode after ``--warmup`` untimed
ones, and prints the median per episode of wall time, simulation and learning (acting + PPO
update), with the ratios float32 / bfloat16.

    python benchmarks/ppo_precision_parity.py --out runs/parity --settings float32
    python benchmarks/ppo_precision_parity.py --out runs/parity --settings bfloat16
    python benchmarks/ppo_precision_parity.py --out runs/parity --compare
    python benchmarks/ppo_precision_parity.py --out /tmp/timing --timing 20 --population 24
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the capillary command does (cli.py)

SETTINGS = {"float32": None, "bfloat16": "bfloat16"}
"""Setting name -> ``PPOConfig.matmul_dtype``."""


def train(out: Path, setting: str, seed: int, population: int, episodes: int) -> Path:
    """One population training (skipped if complete); returns its folder."""
    import torch

    from taichi_capillary.runs import RunFolder
    from taichi_capillary.runtime import init_taichi
    from taichi_capillary.scene import build_scene
    from taichi_capillary.training import TrainConfig, Trainer

    folder = out / f"{setting}_seed{seed}"
    if RunFolder(folder).is_complete:
        return folder
    torch.set_num_threads(1)
    init_taichi("cpu")
    scene = build_scene(arch="cpu", progress=False)
    base = TrainConfig()
    config = TrainConfig(population=population, episodes=episodes, seed=seed,
                         ppo=dataclasses.replace(base.ppo, matmul_dtype=SETTINGS[setting]))
    Trainer(config, folder, scene, device="cpu").train(progress=False)
    return folder


def timing(out: Path, population: int, episodes: int, warmup: int) -> None:
    """Median episode costs of the two settings, alternating episodes in one process."""
    import time

    import torch

    from taichi_capillary.runtime import init_taichi
    from taichi_capillary.scene import build_scene
    from taichi_capillary.training import TrainConfig, Trainer, read_metrics

    torch.set_num_threads(1)
    init_taichi("cpu")
    scene = build_scene(arch="cpu", progress=False)
    base = TrainConfig()
    trainers = {}
    for setting, matmul_dtype in SETTINGS.items():
        config = TrainConfig(population=population, episodes=warmup + episodes,
                             ppo=dataclasses.replace(base.ppo, matmul_dtype=matmul_dtype))
        trainers[setting] = Trainer(config, out / f"timing_{setting}", scene, device="cpu")
    wall = {setting: [] for setting in SETTINGS}
    for episode in range(warmup + episodes):
        for setting, trainer in trainers.items():
            tic = time.perf_counter()
            trainer.train(progress=False, stop_after_episodes=1)
            if episode >= warmup:
                wall[setting].append(time.perf_counter() - tic)
    medians = {}
    for setting in SETTINGS:
        table = read_metrics(out / f"timing_{setting}")
        medians[setting] = {"wall": float(np.median(wall[setting])),
                            "simulation": float(np.median(table["simulation_s"][warmup:, 0])),
                            "learning": float(np.median(table["learning_s"][warmup:, 0]))}
    print(f"population {population}, 1 thread, {episodes} alternating episodes per setting "
          f"after {warmup} untimed; median seconds per episode")
    print(f"{'':10s} {'wall':>8s} {'simulation':>11s} {'learning':>9s}")
    for setting, values in medians.items():
        print(f"{setting:10s} {values['wall']:8.3f} {values['simulation']:11.3f} "
              f"{values['learning']:9.3f}")
    print("ratio f32/bf16 " + " ".join(
        f"{name} {medians['float32'][name] / medians['bfloat16'][name]:.2f}x"
        for name in ("wall", "simulation", "learning")))


def mean_and_error(values: np.ndarray) -> str:
    """``mean +- standard error`` over the entries of a 1-d array."""
    return f"{values.mean():8.1f} +- {values.std(ddof=1) / math.sqrt(values.size):6.1f}"


def compare(out: Path, seeds: list[int], windows: int) -> None:
    """Print the learning curves of both settings and their member-by-member differences."""
    from taichi_capillary.training import read_metrics

    tables = {setting: [read_metrics(out / f"{setting}_seed{seed}") for seed in seeds]
              for setting in SETTINGS}
    rewards = {setting: np.concatenate([t["reward"] for t in runs], axis=1)
               for setting, runs in tables.items()}  # [episode, member of all seeds]
    episodes = min(r.shape[0] for r in rewards.values())
    edges = np.linspace(0, episodes, windows + 1).astype(int)
    members = rewards["float32"].shape[1]
    print(f"{members} members per setting ({len(seeds)} root seeds), {episodes} episodes; "
          "training reward per episode, window mean per member, then mean +- s.e. over members")
    print(f"{'episodes':>12s} {'float32':>18s} {'bfloat16':>18s} {'bf16 - f32 (paired)':>22s}")
    for start, stop in zip(edges[:-1], edges[1:], strict=True):
        means = {s: r[start:stop].mean(axis=0) for s, r in rewards.items()}
        print(f"{start:5d}-{stop:<6d} {mean_and_error(means['float32'])} "
              f"{mean_and_error(means['bfloat16'])} "
              f"{mean_and_error(means['bfloat16'] - means['float32'])}")
    for setting, runs in tables.items():
        learning = np.concatenate([t["learning_s"][:, 0] for t in runs])
        simulation = np.concatenate([t["simulation_s"][:, 0] for t in runs])
        print(f"{setting:>9s}: learning (acting + update) median {np.median(learning):.3f} s "
              f"per episode, simulation median {np.median(simulation):.3f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="folder of the runs")
    parser.add_argument("--settings", default="float32,bfloat16",
                        help="comma-separated settings to train: float32, bfloat16 (both)")
    parser.add_argument("--seeds", default="0,1", help="comma-separated root seeds (0,1)")
    parser.add_argument("--population", type=int, default=10, help="members per run (10)")
    parser.add_argument("--episodes", type=int, default=300, help="episodes per run (300)")
    parser.add_argument("--windows", type=int, default=6, help="episode windows printed (6)")
    parser.add_argument("--compare", action="store_true", help="only read and print")
    parser.add_argument("--timing", type=int, default=0, metavar="EPISODES",
                        help="time EPISODES alternating episodes per setting instead of training")
    parser.add_argument("--warmup", type=int, default=2, help="untimed episodes of --timing (2)")
    args = parser.parse_args()
    if args.timing:
        timing(args.out, args.population, args.timing, args.warmup)
        return
    seeds = [int(s) for s in args.seeds.split(",")]
    if not args.compare:
        for setting in args.settings.split(","):
            if setting not in SETTINGS:
                parser.error(f"unknown setting {setting!r}; choose from {sorted(SETTINGS)}")
            for seed in seeds:
                print(f"trained {train(args.out, setting, seed, args.population, args.episodes)}",
                      flush=True)
    if args.compare:
        compare(args.out, seeds, args.windows)


if __name__ == "__main__":
    main()
