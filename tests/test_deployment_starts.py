"""Deployment starts: members are independent trials unless a paired design is asked for."""

from __future__ import annotations

import torch

from taichi_capillary.deployment.runner import (
    DeployConfig,
    deployment_env_seeds,
    describe_starts,
)


def test_members_start_from_their_own_systems() -> None:
    config = DeployConfig(duration_s=1.0, record_every_s=0.5, repeats=3, seed=4)
    seeds = deployment_env_seeds(config, [11, 12, 13]).reshape(3, 3)
    assert len(set(seeds.flatten().tolist())) == 9  # no two environments share a start
    # a member's starts depend on its own seed only, not on the members beside it
    alone = deployment_env_seeds(config, [12])
    torch.testing.assert_close(seeds[1], alone)
    # and on the deployment seed
    other = deployment_env_seeds(DeployConfig(duration_s=1.0, record_every_s=0.5, repeats=3,
                                              seed=5), [12])
    assert not set(other.tolist()) & set(alone.tolist())
    assert describe_starts(config).startswith("independent")


def test_shared_starts_are_the_same_systems_for_every_member() -> None:
    config = DeployConfig(duration_s=1.0, record_every_s=0.5, repeats=2, seed=4,
                          shared_starts=True)
    seeds = deployment_env_seeds(config, [11, 12, 13]).reshape(3, 2)
    assert (seeds == seeds[0]).all()
    assert seeds[0, 0] != seeds[0, 1]
    assert "paired design" in describe_starts(config)
