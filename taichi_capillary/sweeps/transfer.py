"""Model transfer: one trained policy deployed at every point of a sweep's grid
(docs/model.md#sweeps).

The robots' radius and speed change from point to point; the policy does not. Each point gets
``deployments`` independent deployments (``SweepConfig.members_per_point`` by default: 30 in
the ``paper`` preset). Points are deployed in batches of at least 32 environments, and each
batch writes a completion marker, so an interrupted transfer run continues where it stopped.
Deployment ``r`` of every point starts from the same seed (common random numbers: the points
are compared on the same starts and noise streams, as deployments of different policies are).

Outputs, in the layout of a phase-diagram sweep: ``DIR/phase_diagram.h5`` and
``DIR/summary.csv`` (cumulative reward is NaN: nothing is trained), ``DIR/transfer.json``
(the checkpoint and its provenance), ``DIR/batches/batch_KKKK/`` (each batch's deployment).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from taichi_capillary.config import ConfigError, to_dict
from taichi_capillary.io import atomic_h5, code_version, write_json
from taichi_capillary.runs import RunFolder
from taichi_capillary.sweeps.plan import SweepConfig
from taichi_capillary.sweeps.results import tabulate, write_summary_csv, write_table

BATCH_ENVS = 32
"""Environments per deployment batch (points x deployments)."""
BATCH_RECORDS = "records.json"
"""A batch's per-deployment records inside its run folder, written when the batch is done."""


def run_transfer(checkpoint: str | os.PathLike[str], sweep: SweepConfig,
                 out: str | os.PathLike[str], deployments: int | None = None,
                 arch: str = "cpu", threads: int | None = None,
                 progress: bool = True) -> dict[str, np.ndarray]:
    """Deploy ``checkpoint`` at every (radius, speed) of ``sweep``; write and return the table."""
    from tqdm import tqdm

    from taichi_capillary.deployment.metrics import ESTIMATOR_VERSION
    from taichi_capillary.deployment.policies import load_checkpoints
    from taichi_capillary.runtime import torch_device
    from taichi_capillary.scene import build_scene
    from taichi_capillary.sweeps.shard import (
        configure_threads,
        deployment_particle_steps,
        deployment_record,
        robot_steps,
    )

    out = Path(out)
    repeats = int(deployments or sweep.members_per_point)
    _, payloads = load_checkpoints([Path(checkpoint)])
    configure_threads(arch, threads)
    scene_config = sweep.scene
    scene = build_scene(scene_config, arch=arch, progress=False)
    out.mkdir(parents=True, exist_ok=True)
    record = {"checkpoint": str(checkpoint), "member": payloads[0].get("member"),
              "seed": payloads[0].get("seed"), "episode": payloads[0].get("episode"),
              "trained_task": payloads[0]["config"]["task"], "deployments_per_point": repeats,
              "sweep": json.loads(json.dumps(to_dict(sweep)))}
    path = out / "transfer.json"
    if path.exists():
        saved = json.loads(path.read_text())
        saved.pop("code_version", None)
        if saved != json.loads(json.dumps(record)):
            raise ConfigError(f"{out} holds a transfer run of another checkpoint or grid; use "
                              f"another --out or the same options as before (see {path})")
    write_json(path, {**record, "code_version": code_version()})
    points = sweep.points
    per_batch = max(1, math.ceil(BATCH_ENVS / repeats))
    batches = [list(range(i, min(i + per_batch, len(points))))
               for i in range(0, len(points), per_batch)]
    records: list[dict[str, Any]] = []
    particle_steps = deployment_particle_steps(sweep, scene.geometry)
    steps = robot_steps(sweep)
    for index, batch in enumerate(tqdm(batches, desc="transfer", unit="batch",
                                       disable=not progress)):
        folder = RunFolder(out / "batches" / f"batch_{index:04d}")
        done = folder.path / BATCH_RECORDS  # written last: the batch is complete
        if not done.exists():
            summary = _deploy_batch(checkpoint, sweep, [points[p] for p in batch], repeats,
                                    scene, torch_device(), folder.path)
            batch_records = []
            for slot, point in enumerate(batch):
                entry = summary["policies"][f"point_{slot:03d}"]
                for repeat, metrics in enumerate(entry.get("repeats", [entry])):
                    radius, speed = points[point]
                    batch_records.append({
                        "point": point, "radius_um": radius, "speed_bl_per_s": speed,
                        "replicate": repeat, "seed": int(sweep.seed),
                        "estimator_version": ESTIMATOR_VERSION,
                        "starts": "independent repeats of one policy",
                        "cumulative_reward": float("nan"), **deployment_record(metrics),
                        "particle_steps": particle_steps, "robot_steps": steps})
            folder.write_json(BATCH_RECORDS, batch_records)
        records.extend(folder.read_json(BATCH_RECORDS))
    transfer_sweep = dataclasses.replace(sweep, members_per_point=repeats)
    table = tabulate(records, transfer_sweep)
    with atomic_h5(out / "phase_diagram.h5", to_dict(transfer_sweep), seed=sweep.seed) as handle:
        write_table(handle, table)
        handle.attrs["layout"] = "member arrays [radius, speed, deployment]; point arrays " \
                                 "[radius, speed]"
        handle.attrs["transfer_checkpoint"] = str(checkpoint)
        handle.attrs["code_version"] = code_version()
    write_summary_csv(out / "summary.csv", table)
    return table


def _deploy_batch(checkpoint: str | os.PathLike[str], sweep: SweepConfig,
                  points: list[tuple[float, float]], repeats: int, scene: Any, device: str,
                  folder: Path) -> dict[str, Any]:
    from taichi_capillary.deployment.runner import DeployConfig
    from taichi_capillary.deployment.service import deploy_groups, learned_group

    group, _ = learned_group([Path(checkpoint)] * len(points), repeats=repeats,
                             seed=sweep.seed, device=device)
    names = [f"point_{slot:03d}" for slot in range(len(points))]
    group["names"] = names
    group["policy"].names = names
    group["member_parameters"] = {"radius_um": [r for r, _ in points],
                               "speed_bl_per_s": [v for _, v in points],
                               "flow_scale": [sweep.task.flow_scale] * len(points)}
    config = DeployConfig(duration_s=sweep.deploy_duration_s, repeats=repeats,
                          record_every_s=sweep.deploy_record_every_s, seed=sweep.seed,
                          task=sweep.task, trajectory_envs=0)
    return deploy_groups({"transfer": group}, scene, config, device, folder, progress=False)
