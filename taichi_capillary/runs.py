"""The run folder: one layout for training runs, sweep shards, deployments and figures.

A run folder holds whichever of these its producer writes:

    config.json                 resolved configuration, seeds, code and package versions
    metrics.csv                 one row per (episode, member)
    checkpoints/member_KKK.pt   one checkpoint per member
    state/train_state.pt        everything needed to resume
    progress.json               how far a long job has come (read by progress displays)
    result.json                 the records a finished job produced (sweep shards)
    summary.json                headline numbers (deployments)
    train/, deploy/             nested run folders (a sweep shard trains, then deploys)
    COMPLETE                    written last, atomically: the job is done and is skipped

Every file is written atomically (``taichi_capillary.io``), so a folder never holds a torn file
and the presence of ``COMPLETE`` means everything before it was written.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taichi_capillary.io import atomic_path, write_json


@dataclass(frozen=True)
class RunFolder:
    """Paths and markers of one run folder (nothing is created until something is written)."""

    path: Path
    """The folder itself."""

    CONFIG = "config.json"
    METRICS = "metrics.csv"
    CHECKPOINTS = "checkpoints"
    STATE = "state/train_state.pt"
    PROGRESS = "progress.json"
    RESULT = "result.json"
    SUMMARY = "summary.json"
    COMPLETE = "COMPLETE"

    def __post_init__(self) -> None:
        if not isinstance(self.path, (str, os.PathLike)):
            raise TypeError(f"a run folder is a path, got {type(self.path).__name__}")
        object.__setattr__(self, "path", Path(self.path))

    # -- paths ----------------------------------------------------------------------------
    @property
    def config_path(self) -> Path:
        return self.path / self.CONFIG

    @property
    def metrics_path(self) -> Path:
        return self.path / self.METRICS

    @property
    def checkpoint_dir(self) -> Path:
        return self.path / self.CHECKPOINTS

    @property
    def state_path(self) -> Path:
        return self.path / self.STATE

    @property
    def progress_path(self) -> Path:
        return self.path / self.PROGRESS

    @property
    def result_path(self) -> Path:
        return self.path / self.RESULT

    @property
    def summary_path(self) -> Path:
        return self.path / self.SUMMARY

    @property
    def complete_path(self) -> Path:
        return self.path / self.COMPLETE

    def member_checkpoint(self, member: int) -> Path:
        """``checkpoints/member_KKK.pt`` of member ``member``."""
        if member < 0:
            raise ValueError(f"member must be >= 0, got {member}")
        return self.checkpoint_dir / f"member_{member:03d}.pt"

    def child(self, name: str) -> RunFolder:
        """A nested run folder (e.g. a shard's ``train`` or ``deploy``)."""
        return RunFolder(self.path / name)

    # -- contents -------------------------------------------------------------------------
    def checkpoints(self) -> list[Path]:
        """The member checkpoints, in member order (may be empty)."""
        return sorted(self.checkpoint_dir.glob("member_*.pt"))

    def require_checkpoints(self) -> list[Path]:
        """The member checkpoints; a clear error if there are none."""
        paths = self.checkpoints()
        if not paths:
            raise FileNotFoundError(
                f"{self.path} has no {self.CHECKPOINTS}/member_*.pt: is it a training run "
                "folder, and has it finished at least one episode?")
        return paths

    @property
    def is_complete(self) -> bool:
        """Whether ``COMPLETE`` has been written."""
        return self.complete_path.exists()

    def mark_complete(self, note: str) -> None:
        """Write ``COMPLETE`` (atomically) with a one-line note; call it last."""
        with atomic_path(self.complete_path) as tmp:
            tmp.write_text(note.rstrip("\n") + "\n")

    def read_json(self, name: str) -> Any:
        """A JSON file of the folder (``config.json``, ``result.json``, ...)."""
        path = self.path / name
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: the run has not written it yet")
        return json.loads(path.read_text())

    def write_json(self, name: str, data: Any) -> Path:
        """Write a JSON file of the folder atomically; returns its path."""
        path = self.path / name
        write_json(path, data)
        return path

    def read_config(self) -> dict[str, Any] | None:
        """The saved ``config.json`` record, or None if the run has not started."""
        return self.read_json(self.CONFIG) if self.config_path.is_file() else None
