"""Acceptance of the training issue: do agents trained for 10,000 episodes learn chemotaxis?

Trains a population (default 8 members) at the paper's best point (a = 1.4 µm, 2.5 body
lengths/s) on the default bed for the full 10,000 episodes (resumable: run it again to continue),
deploys every member's best checkpoint and the random policy for the deployment time (default
the paper's 2 h), and prints the fraction of members whose policy brings at least 8 of 10 robots
within 20 µm of the source, against the random policy's.

    python benchmarks/chemotaxis_acceptance.py --out runs/acceptance [--population 8]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the capillary command does (cli.py)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/acceptance"))
    parser.add_argument("--population", type=int, default=8)
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--deploy-duration-s", type=float, default=7200.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--arch", default="auto", choices=["auto", "cpu", "cuda"])
    args = parser.parse_args()

    from taichi_capillary.deployment.runner import DeployConfig
    from taichi_capillary.deployment.service import (
        baseline_groups,
        deploy_groups,
        learned_group,
        run_checkpoints,
    )
    from taichi_capillary.runtime import init_taichi, torch_device
    from taichi_capillary.scene import build_scene
    from taichi_capillary.training import TrainConfig, Trainer

    init_taichi(args.arch)
    scene = build_scene(arch=args.arch)
    config = TrainConfig(population=args.population, episodes=args.episodes, seed=args.seed)
    Trainer(config, args.out / "train", scene, device=torch_device()).train()
    learned, _ = learned_group(run_checkpoints(args.out / "train"), 1, args.seed + 2,
                               torch_device())
    deploy = DeployConfig(duration_s=args.deploy_duration_s, seed=args.seed + 1,
                          task=config.task)
    random = baseline_groups(args.seed + 3, torch_device())["random"]
    groups = {"learned": learned, "random": random}
    summary = deploy_groups(groups, scene, deploy, torch_device(), args.out / "deploy")
    learned = summary["groups"]["learned"]
    random = summary["groups"]["random"]
    print(json.dumps({name: {k: entry[k] for k in ("success", "robots_within_20um",
                                                   "equilibrium_distance_um")}
                      for name, entry in summary["policies"].items()}, indent=1))
    print(f"successful learned members: {learned['success_fraction']:.2f} of "
          f"{learned['members']} (random policy: {random['success_fraction']:.2f}); mean "
          f"equilibrium distance {learned['mean_equilibrium_distance_all_um']:.1f} um vs "
          f"{random['mean_equilibrium_distance_all_um']:.1f} um")


if __name__ == "__main__":
    main()
