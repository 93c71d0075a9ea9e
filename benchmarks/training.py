"""Wall time of a paper-length training (10,000 episodes) amortised over a population.

Runs a short population training (default: population 30 and, as the reference measured in
the same run, population 1) on the default bed at the paper's best point, measures the wall time
per episode and its split between simulation (engine) and learning (acting + PPO update), and
extrapolates to 10,000 episodes per member. Target: at most 5 minutes per training on a 2-core
machine (the paper: about 6 hours per training on one core).

    python benchmarks/training.py [--episodes 20] [--population 30] [--arch cpu]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the capillary command does (cli.py)


def measure(population: int, episodes: int, scene, device: str, warmup: int) -> dict:
    from taichi_capillary.training import TrainConfig, Trainer, read_metrics

    with tempfile.TemporaryDirectory() as folder:
        trainer = Trainer(TrainConfig(population=population, episodes=warmup + episodes),
                          folder, scene, device=device)
        trainer.train(progress=False, stop_after_episodes=warmup)
        tic = time.perf_counter()
        trainer.train(progress=False)
        wall = time.perf_counter() - tic
        table = read_metrics(folder)
    simulation_each = table["simulation_s"][warmup:, 0]
    learning_each = table["learning_s"][warmup:, 0]
    simulation = float(np.nansum(simulation_each))
    learning = float(np.nansum(learning_each))
    per_episode = wall / episodes
    # The median episode, scaled by the measured overhead outside run_episode (metrics rows,
    # checkpoints): robust to bursts of load from the machine's neighbours.
    inside = simulation_each + learning_each
    median_episode = float(np.median(inside)) * wall / float(np.sum(inside))
    return {"population": population, "wall_per_episode_s": per_episode,
            "simulation_share": simulation / wall, "learning_share": learning / wall,
            "per_training_s": per_episode * 10_000 / population,
            "median_per_training_s": median_episode * 10_000 / population}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20, help="timed episodes")
    parser.add_argument("--warmup", type=int, default=2, help="untimed episodes (JIT, caches)")
    parser.add_argument("--population", type=int, default=30)
    parser.add_argument("--arch", default="cpu", choices=["auto", "cpu", "cuda"])
    args = parser.parse_args()

    from taichi_capillary.runtime import init_taichi, torch_device
    from taichi_capillary.scene import build_scene

    arch = init_taichi(args.arch)
    scene = build_scene(arch=args.arch, progress=False)
    results = [measure(p, args.episodes, scene, torch_device(), args.warmup)
               for p in (1, args.population)]
    print(f"taichi arch {arch}; {args.episodes} timed episodes, 10 robots + RBCs, default bed")
    print(f"{'population':>10}{'s/episode':>11}{'sim share':>11}{'learn share':>12}"
          f"{'min per 10k-episode training (mean, median episode)':>54}")
    for r in results:
        print(f"{r['population']:>10}{r['wall_per_episode_s']:>11.3f}"
              f"{r['simulation_share']:>11.1%}{r['learning_share']:>12.1%}"
              f"{r['per_training_s'] / 60:>42.2f}{r['median_per_training_s'] / 60:>12.2f}")
    single, population = results
    print(f"amortised speed-up of population {args.population} over population 1: "
          f"{single['per_training_s'] / population['per_training_s']:.1f}x")
    typical = population["median_per_training_s"]
    print(f"per training: {typical / 60:.2f} min from the median episode, "
          f"{population['per_training_s'] / 60:.2f} min from the mean "
          f"(target <= 5 min: ratio {typical / 300:.2f}; paper ~360 min: "
          f"{360 * 60 / typical:.0f}x faster)")
    print(f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}; load average at end "
          f"{os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
