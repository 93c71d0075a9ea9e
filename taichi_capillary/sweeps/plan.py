"""Phase-diagram sweeps: the configuration, its presets and the plan of shards
(docs/model.md#sweeps).

A sweep trains ``members_per_point`` independent PPO agents at every (radius, speed) point of a
grid, deploys each member's best checkpoint and reports success per point. The unit of work is
a **shard**: one process training one batched population whose members mix points and seeds
(``TrainConfig.members``), then deploying them batched. Member seeds depend only on the root
seed, the point and the replicate index, so a member's run is the same whatever shard it lands
in, however the sweep is split and whichever executor runs it.

Presets:

* ``paper``: the paper's protocol exactly (docs/model.md#sweeps), 7 radii x 8 speeds x 30
  members, 10,000 episodes, 2 h deployments.
* ``quick``: 4 radii x 4 speeds x 3 members, 2,000 episodes, 30-min deployments: the corners
  and the middle of the paper's grid, about an hour end to end on a 2-core machine.
* ``paper-slice``: the paper's protocol (10,000 episodes, 2 h deployments) at the two contested
  points (1.4 µm, 2.5 and 5 bl/s) with 24 members each, one shard per point.
* ``tiny``: 2 radii x 1 speed x 1 member, a few short episodes (tests).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from taichi_capillary.config import ConfigError, from_mapping, require
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.scene import SceneConfig
from taichi_capillary.training import Member, TrainConfig

PAPER_RADII_UM = (0.5, 0.9, 1.4, 1.8, 2.2, 2.6, 3.0)
"""The paper's robot radii of the phase diagram."""
PAPER_SPEEDS_BL_PER_S = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
"""The paper's swim speeds (body lengths per second) of the phase diagram."""


@dataclass(frozen=True)
class SweepConfig:
    """A phase-diagram sweep over robot radius x swim speed."""

    radii_um: tuple[float, ...] = PAPER_RADII_UM
    """Robot radii of the grid."""
    speeds_bl_per_s: tuple[float, ...] = PAPER_SPEEDS_BL_PER_S
    """Swim speeds of the grid, in body lengths (2a) per second."""
    members_per_point: int = 30
    """Independent trainings per grid point."""
    episodes: int = 10000
    """Training episodes per member."""
    deploy_duration_s: float = 7200.0
    """Simulated time of each member's deployment (paper: 2 h)."""
    deploy_record_every_s: float = 1.0
    """Interval of the recorded robot-source distances during deployment."""
    members_per_shard: int = 32
    """Members trained together in one process (one batched population)."""
    seed: int = 0
    """Root seed: member (point, replicate) gets a seed derived from (seed, radius, speed,
    replicate) only."""
    checkpoint_every_episodes: int = 100
    """Resume interval of each shard's training (a killed sweep loses at most this)."""
    task: ChemotaxisConfig = field(default_factory=ChemotaxisConfig)
    """The chemotaxis task; its radius and speed are replaced by each member's point."""
    train: dict[str, Any] = field(default_factory=dict)
    """Other TrainConfig keys for every shard (e.g. ``{"ppo": {"epochs": 20}}``)."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """Geometry, flow and chemical field shared by every member."""
    flag_counter_rate: float = 1e-4
    """A point is flagged when the robots' own wall push-backs or displacement caps (the larger
    of the two, summed over its members) per robot-step during deployment exceed this rate
    (``robot_step_rate``; records without robot counters fall back to all particles' events per
    particle-step, ``sweeps.results``)."""

    def __post_init__(self) -> None:
        for name in ("radii_um", "speeds_bl_per_s"):
            values = tuple(float(v) for v in getattr(self, name))
            require(len(values) >= 1, f"{name} needs at least one value")
            require(len(set(values)) == len(values), f"{name} has repeated values: {values}")
            object.__setattr__(self, name, values)
        require(all(r > 0 for r in self.radii_um), "radii_um must be positive")
        require(all(v > 0 for v in self.speeds_bl_per_s), "speeds_bl_per_s must be positive")
        require(self.members_per_point >= 1, "members_per_point must be at least 1")
        require(self.episodes >= 1, "episodes must be at least 1")
        require(self.members_per_shard >= 1, "members_per_shard must be at least 1")
        require(self.deploy_duration_s > 0, "deploy_duration_s must be positive")
        require(self.checkpoint_every_episodes >= 1, "checkpoint_every_episodes must be >= 1")
        reserved = {"population", "members", "episodes", "seed", "task", "scene",
                    "checkpoint_every_episodes", "first_member"}
        clash = sorted(reserved & set(self.train))
        require(not clash, f"train must not set {clash}: the sweep sets them")
        # validate the extra TrainConfig keys now rather than inside a worker
        self.shard_config([Member(self.radii_um[0], self.speeds_bl_per_s[0], seed=0)])

    @property
    def points(self) -> list[tuple[float, float]]:
        """(radius, speed) of every grid point, radius-major."""
        return [(r, v) for r in self.radii_um for v in self.speeds_bl_per_s]

    def member_seed(self, radius_um: float, speed_bl_per_s: float, replicate: int) -> int:
        """The seed of replicate ``replicate`` at point (radius, speed): a 63-bit value
        derived from the root seed and the point's values (in units of 1e-4)."""
        key = [int(self.seed), int(round(radius_um * 1e4)), int(round(speed_bl_per_s * 1e4)),
               int(replicate)]
        low, high = np.random.SeedSequence(key).generate_state(2, np.uint32)
        return (int(high) << 32 | int(low)) & ((1 << 63) - 1)

    def members(self) -> list[dict[str, Any]]:
        """Every member of the sweep: point index, radius, speed, replicate and seed."""
        rows = []
        for point, (radius, speed) in enumerate(self.points):
            for replicate in range(self.members_per_point):
                rows.append({"point": point, "radius_um": radius, "speed_bl_per_s": speed,
                             "replicate": replicate,
                             "seed": self.member_seed(radius, speed, replicate)})
        return rows

    def shards(self) -> list[list[dict[str, Any]]]:
        """Members grouped into shards of ``members_per_shard`` (in member order)."""
        members = self.members()
        size = self.members_per_shard
        return [members[i:i + size] for i in range(0, len(members), size)]

    def shard_config(self, members: list[Member]) -> TrainConfig:
        """The training configuration of a shard holding ``members``."""
        return from_mapping(TrainConfig, dict(self.train), population=len(members),
                            members=tuple(members), episodes=self.episodes,
                            checkpoint_every_episodes=self.checkpoint_every_episodes,
                            task=self.task, scene=self.scene)


def _preset_values() -> dict[str, dict[str, Any]]:
    return {
        "paper": {},
        "quick": {"radii_um": (0.5, 1.4, 2.2, 3.0), "speeds_bl_per_s": (0.5, 1.5, 2.5, 5.0),
                  "members_per_point": 3, "episodes": 2000, "deploy_duration_s": 1800.0,
                  "members_per_shard": 24, "checkpoint_every_episodes": 50},
        "paper-slice": {"radii_um": (1.4,), "speeds_bl_per_s": (2.5, 5.0),
                        "members_per_point": 24, "members_per_shard": 24,
                        "checkpoint_every_episodes": 100},
        "tiny": {"radii_um": (0.9, 2.2), "speeds_bl_per_s": (2.5,), "members_per_point": 1,
                 "episodes": 3, "deploy_duration_s": 2.0, "deploy_record_every_s": 0.5,
                 "members_per_shard": 1, "checkpoint_every_episodes": 2,
                 "task": {"n_robots": 3, "decisions_per_episode": 4,
                          "system": {"rbc_count": 4}}},
    }


PRESETS = tuple(_preset_values())
"""Names of the built-in presets."""


def sweep_config(preset: str = "paper", values: Mapping[str, Any] | None = None,
                 **overrides: Any) -> SweepConfig:
    """A SweepConfig from a preset, then ``values`` (e.g. a TOML file), then ``overrides``
    (command-line flags; None values are ignored)."""
    presets = _preset_values()
    if preset not in presets:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {sorted(presets)}")
    preset_values, values = dict(presets[preset]), dict(values or {})
    task = {**preset_values.pop("task", {}), **_as_mapping(values.pop("task", {}))}
    return from_mapping(SweepConfig, {**preset_values, **values, "task": task}, **overrides)


def _as_mapping(value: Any) -> dict[str, Any]:
    return dataclasses.asdict(value) if dataclasses.is_dataclass(value) else dict(value)
