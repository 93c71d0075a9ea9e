"""Profile of one training episode: where the time of a population-PPO episode goes.

Trains a population of quick-sweep members (radii and speeds mixed, as in a sweep shard) for a
few warm-up episodes, then profiles ``--episodes`` more with cProfile and prints the wall time
per episode and its parts: the engine (``ParticleEngine.advance``), the environment step around
it, the policy acting, the PPO update. Run it on another checkout with ``PYTHONPATH=<checkout>``
for a before/after in one session (alternate the two; the machine is noisy).

    python benchmarks/episode_profile.py [--threads 2] [--population 30] [--episodes 10]
        [--matmul-dtype float32|bfloat16] [--top 0]
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import os
import pstats
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

PARTS = (("engine (advance)", "engine.py:advance"), ("environment step", "chemotaxis.py:step"),
         ("policy acting", "networks.py:act"), ("PPO update", "ppo.py:ppo_update"),
         ("whole episode", ":run_episode"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--population", type=int, default=30)
    parser.add_argument("--episodes", type=int, default=10, help="profiled episodes")
    parser.add_argument("--warmup", type=int, default=3, help="episodes before profiling")
    parser.add_argument("--matmul-dtype", choices=("float32", "bfloat16"), default=None,
                        help="PPOConfig.matmul_dtype of the update (default: the config's)")
    parser.add_argument("--top", type=int, default=0, help="also print the N costliest calls")
    args = parser.parse_args()

    import torch

    from taichi_capillary.runtime import init_taichi, torch_device

    torch.set_num_threads(args.threads)
    init_taichi("cpu", threads=args.threads)
    from taichi_capillary.scene import build_scene
    from taichi_capillary.sweeps import sweep_config
    from taichi_capillary.training import Member, Trainer

    sweep = sweep_config("quick", episodes=args.warmup + args.episodes,
                         members_per_shard=args.population)
    plan = sweep.members()
    members = [Member(m["radius_um"], m["speed_bl_per_s"], seed=m["seed"])
               for m in (plan * (args.population // len(plan) + 1))[: args.population]]
    config = sweep.shard_config(members)
    if args.matmul_dtype is not None:
        config = dataclasses.replace(config, ppo=dataclasses.replace(
            config.ppo, matmul_dtype=args.matmul_dtype))
    scene = build_scene(config.scene, arch="cpu", progress=False)
    with tempfile.TemporaryDirectory() as folder:
        trainer = Trainer(config, Path(folder) / "train", scene, device=torch_device())
        trainer.train(progress=False, stop_after_episodes=args.warmup)
        profile = cProfile.Profile()
        tic = time.perf_counter()
        profile.enable()
        trainer.train(progress=False, stop_after_episodes=args.episodes)
        profile.disable()
        wall = (time.perf_counter() - tic) / args.episodes
    stats = pstats.Stats(profile)

    def per_episode(pattern: str) -> float:
        return sum(value[3] for key, value in stats.stats.items()
                   if pattern in f"{key[0]}:{key[2]}") / args.episodes

    print(f"population {args.population}, {args.threads} thread(s), "
          f"matmul {args.matmul_dtype or 'default'}: {wall:.3f} s per episode (wall)")
    for label, pattern in PARTS:
        print(f"  {label:18s} {per_episode(pattern):.3f} s")
    if args.top:
        stats.sort_stats("cumulative").print_stats(args.top)


if __name__ == "__main__":
    main()
