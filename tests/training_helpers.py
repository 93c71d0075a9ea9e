"""Small training runs shared by the training tests: a configuration and its metric rows."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.training import TrainConfig

SMALL_TASK: dict[str, Any] = {"n_robots": 3, "decisions_per_episode": 4,
                              "system": {"rbc_count": 4}}
"""3 robots and 4 RBCs per bed, 4 decisions per episode: a training of seconds."""


def small_train_config(task_changes: dict[str, Any] | None = None, **changes: Any) -> TrainConfig:
    """Two members, five episodes, resume state every two, on the small task."""
    task = ChemotaxisConfig(**{**SMALL_TASK, **(task_changes or {})})
    values = {"population": 2, "episodes": 5, "seed": 3, "checkpoint_every_episodes": 2,
              "task": task}
    values.update(changes)
    return TrainConfig(**values)


def metric_rows(path: Path) -> list[dict[str, str]]:
    """metrics.csv rows of a run folder without the wall-clock columns (they differ)."""
    with (path / "metrics.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        row.pop("simulation_s")
        row.pop("learning_s")
    return rows
