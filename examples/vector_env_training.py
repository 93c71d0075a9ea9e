"""Train a tiny policy on ``ChemotaxisVectorEnv`` with plain REINFORCE (a CleanRL-style loop).

Every robot of every bed is one sub-environment of a Gymnasium vector env; one batched engine
advances them all. Each iteration runs one episode (``decisions_per_episode`` decisions) of all
sub-environments and takes one policy-gradient step on the rewards-to-go.

    python examples/vector_env_training.py --iterations 20 --beds 4 --robots 10

The first run solves and caches the default bed's flow (about a minute on two cores).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch


def parse_arguments(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=20, help="episodes (updates)")
    parser.add_argument("--beds", type=int, default=4, help="capillary beds in the batch")
    parser.add_argument("--robots", type=int, default=10, help="robots per bed")
    parser.add_argument("--decisions", type=int, default=40, help="decisions per episode")
    parser.add_argument("--learning-rate", type=float, default=3e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    parser.add_argument("--threads", type=int, default=None, help="Taichi CPU threads")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None, scene: Any = None) -> dict[str, Any]:
    """Run the training; returns the mean episode return per iteration and the policy."""
    from taichi_capillary.envs import ChemotaxisConfig, ChemotaxisVectorEnv
    from taichi_capillary.runtime import init_taichi

    args = parse_arguments(argv)
    init_taichi(args.device, threads=args.threads)
    task = ChemotaxisConfig(n_robots=args.robots, decisions_per_episode=args.decisions)
    envs = ChemotaxisVectorEnv(scene, task, n_beds=args.beds, device=args.device)

    torch.manual_seed(args.seed)
    policy = torch.nn.Sequential(torch.nn.Linear(1, 32), torch.nn.Tanh(), torch.nn.Linear(32, 4))
    optimiser = torch.optim.Adam(policy.parameters(), lr=args.learning_rate)
    mean_returns = []
    observations, _ = envs.reset(seed=args.seed)
    for iteration in range(args.iterations):
        log_probabilities, rewards = [], []
        for _ in range(args.decisions):  # one episode of every sub-environment
            logits = policy(torch.as_tensor(observations))
            distribution = torch.distributions.Categorical(logits=logits)
            actions = distribution.sample()
            observations, reward, terminated, truncated, infos = envs.step(actions.numpy())
            log_probabilities.append(distribution.log_prob(actions))
            rewards.append(torch.as_tensor(reward, dtype=torch.float32))
        episode_returns = infos["episode"]["r"]  # the episode ended: every robot truncated
        rewards_to_go = torch.stack(rewards).flip(0).cumsum(0).flip(0)
        advantages = rewards_to_go - rewards_to_go.mean(dim=1, keepdim=True)
        loss = -(torch.stack(log_probabilities) * advantages).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        mean_returns.append(float(np.mean(episode_returns)))
        print(f"iteration {iteration}: mean return {mean_returns[-1]:.4f}")
        observations, _ = envs.reset()  # the next episode: fresh starts in every bed
    envs.close()
    return {"mean_returns": mean_returns, "policy": policy}


if __name__ == "__main__":
    main()
