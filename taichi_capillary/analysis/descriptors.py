"""Policy descriptors: every member's action probabilities π(a | o) on the observation grid
(``phenotypes.ObservationGrid``), with the member's robot, seed and deployment result.

Inputs are

* training run folders of ``capillary train`` (``RUN/checkpoints/member_KKK.pt``): radius, speed,
  seed, episode and reward of the best checkpoint come from the checkpoint; there is no
  deployment result (``deployed`` False, the result fields NaN);
* phase-diagram sweep folders (``DIR/sweep.json``, ``DIR/shards/shard_KKKK/train/``): member k
  of a shard's training run is record k of that shard's ``result.json`` (grid point, replicate,
  success, robots within 20 µm, equilibrium distance, time to equilibrium, cumulative training
  reward). A shard still training has checkpoints but no ``result.json``: its members are
  analysed without deployment results and a note says so; a shard without checkpoints is
  skipped with a note.

A checkpoint is evaluated as it is deployed: ``load_checkpoints`` builds the population network,
``LearnedPolicy.normalise`` applies the member's frozen observation normaliser (if it has one),
and the actor's logits on the grid give π(a | o) = softmax(logits).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from taichi_capillary.envs.chemotaxis import ACTION_NAMES
from taichi_capillary.runs import RunFolder

MEMBER_FIELDS: dict[str, str] = {
    "source": "the input folder (training run or sweep) the member was read from",
    "checkpoint": "path of the member's checkpoint",
    "shard": "shard index in a sweep (-1: a plain training run)",
    "member": "member index in its training run",
    "seed": "the member's training seed",
    "radius_um": "robot radius a (µm)",
    "speed_bl_per_s": "swim speed (body lengths per second)",
    "episode": "episode of the best (checkpointed) policy",
    "reward": "episode reward of the best policy",
    "point": "grid point of the sweep (-1: none)",
    "replicate": "replicate of the grid point (-1: none)",
    "deployed": "whether a deployment result is attached",
    "success": "deployment success: 1, 0, or NaN when not deployed",
    "robots_within_20um": "robots within 20 µm of the source at equilibrium (NaN: not deployed)",
    "equilibrium_distance_um": "equilibrium robot-source distance (NaN: not deployed)",
    "time_to_equilibrium_s": "time to equilibrium (NaN: not deployed or never settled)",
    "cumulative_reward": "sum of the member's episode rewards (NaN: not recorded)",
}
"""Per-member metadata, by field: what it holds."""
_STRINGS = ("source", "checkpoint")
_INTEGERS = ("shard", "member", "seed", "episode", "point", "replicate")
_RESULT_FLOATS = ("robots_within_20um", "equilibrium_distance_um", "time_to_equilibrium_s",
                  "cumulative_reward")


@dataclass(frozen=True)
class Population:
    """The policies to analyse: descriptors and per-member metadata."""

    grid: np.ndarray
    """Observation grid [K] (ascending)."""
    descriptors: np.ndarray
    """π(a | o) [n, K, 4] (actions in ``ACTION_NAMES`` order), float64."""
    members: dict[str, np.ndarray]
    """Per-member metadata [n] by field (``MEMBER_FIELDS``)."""
    notes: tuple[str, ...] = ()
    """What was skipped or is missing (incomplete shards, duplicate inputs)."""

    @property
    def size(self) -> int:
        return int(self.descriptors.shape[0])


def policy_descriptors(paths: Sequence[Path], grid: np.ndarray
                       ) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """π(a | o) [M, K, 4] of member checkpoints on ``grid`` [K], and their payloads."""
    from taichi_capillary.deployment.policies import LearnedPolicy, load_checkpoints

    model, payloads = load_checkpoints([Path(p) for p in paths])
    policy = LearnedPolicy(model, repeats=1, seed=0,
                           names=[f"member_{int(p['member']):03d}" for p in payloads],
                           member_seeds=[int(p["seed"]) for p in payloads],
                           normalisers=[p.get("observation_normaliser") for p in payloads])
    dtype = next(model.parameters()).dtype
    observations = torch.as_tensor(np.asarray(grid), dtype=dtype).reshape(1, -1, 1)
    observations = observations.expand(len(payloads), -1, -1).contiguous()
    with torch.no_grad():
        logits = policy.model.actor(policy.normalise(observations))
    probabilities = torch.softmax(logits.to(torch.float64), dim=-1)
    return probabilities.numpy(), payloads


def rule_descriptor(policy: Callable[[torch.Tensor], torch.Tensor], grid: np.ndarray
                    ) -> np.ndarray:
    """π(a | o) [K, 4] of a deterministic rule policy (e.g. ``RunAndRotatePolicy``): one-hot
    rows of the action it takes at each grid value (observations [1, K, 1] -> actions [1, K])."""
    observations = torch.as_tensor(np.asarray(grid), dtype=torch.float32).reshape(1, -1, 1)
    actions = policy(observations).reshape(-1).numpy()
    descriptor = np.zeros((len(actions), len(ACTION_NAMES)))
    descriptor[np.arange(len(actions)), actions] = 1.0
    return descriptor


def _record(source: Path, path: Path, payload: dict[str, Any], shard: int,
            result: dict[str, Any] | None) -> dict[str, Any]:
    task = payload["config"]["task"]
    record: dict[str, Any] = {
        "source": str(source), "checkpoint": str(path), "shard": shard,
        "member": int(payload["member"]), "seed": int(payload["seed"]),
        "radius_um": float(task["radius_um"]), "speed_bl_per_s": float(task["speed_bl_per_s"]),
        "episode": int(payload["episode"]) if payload.get("episode") is not None else -1,
        "reward": float(payload["reward"]) if payload.get("reward") is not None else math.nan,
        "point": -1, "replicate": -1, "deployed": False, "success": math.nan,
        **{name: math.nan for name in _RESULT_FLOATS},
    }
    if result is None:
        return record
    where = f"{path} (record {payload['member']} of its shard's result.json)"
    if int(result["seed"]) != record["seed"]:
        raise ValueError(f"{where}: the result is for seed {result['seed']} but the checkpoint "
                         f"has seed {record['seed']}; the shard's result.json does not belong "
                         "to its training run (rerun the shard)")
    for key in ("radius_um", "speed_bl_per_s"):
        if not np.isclose(float(result[key]), record[key]):
            raise ValueError(f"{where}: the result has {key} = {result[key]} but the "
                             f"checkpoint was trained with {record[key]}; rerun the shard")
    record.update({"point": int(result.get("point", -1)),
                   "replicate": int(result.get("replicate", -1)),
                   "deployed": True, "success": float(bool(result["success"]))})
    for name in _RESULT_FLOATS:
        value = result.get(name)
        record[name] = float(value) if value is not None else math.nan
    return record


def _checkpoints(run: Path) -> list[Path]:
    return RunFolder(run).checkpoints()


def _read_run(source: Path, grid: np.ndarray) -> tuple[list[np.ndarray], list[dict[str, Any]]]:
    paths = _checkpoints(source)
    if not paths:
        raise FileNotFoundError(f"{source} has no checkpoints/member_*.pt: give a training run "
                                "folder that has finished at least one episode")
    descriptors, payloads = policy_descriptors(paths, grid)
    records = [_record(source, p, payload, -1, None)
               for p, payload in zip(paths, payloads, strict=True)]
    return [descriptors], records


def _read_sweep(source: Path, grid: np.ndarray, notes: list[str]
                ) -> tuple[list[np.ndarray], list[dict[str, Any]]]:
    shards = sorted(p for p in (source / "shards").glob("shard_*") if p.is_dir())
    blocks: list[np.ndarray] = []
    records: list[dict[str, Any]] = []
    for folder in shards:
        try:
            shard = int(folder.name.split("_")[-1])
        except ValueError:
            continue
        paths = _checkpoints(folder / "train")
        if not paths:
            notes.append(f"{folder}: no checkpoints yet, skipped")
            continue
        results = None
        result_path = folder / "result.json"
        if result_path.exists():
            results = json.loads(result_path.read_text())["members"]
        else:
            notes.append(f"{folder}: no result.json (shard not finished): its {len(paths)} "
                         "members have no deployment result")
        descriptors, payloads = policy_descriptors(paths, grid)
        for path, payload in zip(paths, payloads, strict=True):
            result = None
            if results is not None:
                member = int(payload["member"])
                if not 0 <= member < len(results):
                    raise ValueError(f"{path}: member {member} has no record in {result_path} "
                                     f"({len(results)} records); rerun the shard")
                result = results[member]
            records.append(_record(source, path, payload, shard, result))
        blocks.append(descriptors)
    if not blocks:
        raise FileNotFoundError(f"sweep {source} has no shard with checkpoints "
                                f"({len(shards)} shard folders under {source / 'shards'}): "
                                "run the sweep (sweeps/phase_diagram.py --out) first")
    return blocks, records


def read_population(inputs: Sequence[str | Path], grid: np.ndarray) -> Population:
    """Descriptors and metadata of every member of the given run and sweep folders."""
    if not inputs:
        raise ValueError("no inputs: give training run folders or phase-diagram sweep folders")
    notes: list[str] = []
    blocks: list[np.ndarray] = []
    records: list[dict[str, Any]] = []
    for item in inputs:
        source = Path(item)
        if not source.is_dir():
            raise FileNotFoundError(f"{source} is not a folder: give a training run folder "
                                    "(capillary train --out) or a sweep folder "
                                    "(sweeps/phase_diagram.py --out)")
        if (source / "sweep.json").exists():
            new_blocks, new_records = _read_sweep(source, grid, notes)
        elif (source / "checkpoints").is_dir():
            new_blocks, new_records = _read_run(source, grid)
        else:
            raise FileNotFoundError(
                f"{source} is neither a training run folder (no checkpoints/ folder) nor a "
                "phase-diagram sweep folder (no sweep.json): give the folder that 'capillary "
                "train --out' or 'sweeps/phase_diagram.py --out' wrote")
        blocks.extend(new_blocks)
        records.extend(new_records)
    descriptors = np.concatenate(blocks)
    seen: dict[str, int] = {}
    keep = []
    for index, record in enumerate(records):
        key = str(Path(record["checkpoint"]).resolve())
        if key in seen:
            notes.append(f"{record['checkpoint']} was given twice; counted once")
            continue
        seen[key] = index
        keep.append(index)
    records = [records[i] for i in keep]
    descriptors = descriptors[keep]
    members: dict[str, np.ndarray] = {}
    for name in MEMBER_FIELDS:
        values = [r[name] for r in records]
        if name in _STRINGS:
            members[name] = np.array(values, dtype=object)
        elif name in _INTEGERS:
            members[name] = np.array(values, dtype=np.int64)
        elif name == "deployed":
            members[name] = np.array(values, dtype=bool)
        else:
            members[name] = np.array(values, dtype=np.float64)
    return Population(grid=np.asarray(grid, dtype=np.float64), descriptors=descriptors,
                      members=members, notes=tuple(notes))
