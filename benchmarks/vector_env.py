"""Sub-environment steps per second: ChemotaxisVectorEnv (one batched engine) against Gymnasium's
SyncVectorEnv over one-robot ChemotaxisGymEnv copies (one engine per Python object). With one
robot per bed both run the same physics bit for bit (tests/test_envs_vector.py), so the ratio is
the batching alone. Both are measured in the same run, alternating, after a warm-up."""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--beds", type=int, default=16)
    parser.add_argument("--steps", type=int, default=82, help="steps per measurement")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()

    from gymnasium.vector import SyncVectorEnv

    from taichi_capillary.envs import ChemotaxisConfig, ChemotaxisGymEnv, ChemotaxisVectorEnv
    from taichi_capillary.runtime import init_taichi
    from taichi_capillary.scene import build_scene

    init_taichi("cpu", threads=args.threads)
    scene = build_scene(progress=False)
    task = ChemotaxisConfig(n_robots=1)
    batched = ChemotaxisVectorEnv(scene, task, n_beds=args.beds)
    separate = SyncVectorEnv([lambda: ChemotaxisGymEnv(scene, task)] * args.beds)
    actions = np.random.default_rng(0).integers(0, 4, size=(args.steps, args.beds))
    seeds = list(range(args.beds))

    def run(env) -> float:
        env.reset(seed=seeds)
        start = time.perf_counter()
        for row in actions:
            env.step(row)
        return args.beds * args.steps / (time.perf_counter() - start)

    run(batched), run(separate)  # warm-up: kernel compilation
    rates = {"vector": [], "sync": []}
    for _ in range(args.rounds):
        rates["vector"].append(run(batched))
        rates["sync"].append(run(separate))
    vector, sync = np.median(rates["vector"]), np.median(rates["sync"])
    print(f"{args.beds} beds x 1 robot, {args.threads} thread(s), "
          "default task (red blood cells on)")
    print(f"ChemotaxisVectorEnv: {vector:.0f} sub-env steps/s; "
          f"SyncVectorEnv of ChemotaxisGymEnv: {sync:.0f} sub-env steps/s; "
          f"ratio {vector / sync:.2f}x (medians of {args.rounds})")


if __name__ == "__main__":
    main()
