"""One shard of a sweep: train a batched mixed population, deploy its members, record results.

A shard's folder ``DIR/shards/shard_KKKK/`` is a ``RunFolder`` holding

    train/         an ordinary training run folder (resumable)
    deploy/        batch_KKK/summary.json and deploy.h5 of the members' deployments
    progress.json  episodes done (read by the sweep's progress display)
    result.json    one record per member: point, replicate, seed, cumulative training reward,
                   deployment metrics and safety counters
    COMPLETE       written last; a shard with it is skipped

Running a shard again continues its training from the last resume state (``Trainer``) and
repeats an interrupted deployment; a complete shard returns at once. The function takes only
picklable arguments and returns the folder, so any executor (processes, Ray, SLURM) can run it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from taichi_capillary.io import code_version
from taichi_capillary.runs import RunFolder
from taichi_capillary.sweeps.plan import SweepConfig


def shard_run(out: str | os.PathLike[str], index: int) -> RunFolder:
    """The run folder of shard ``index`` of the sweep in ``out``."""
    return RunFolder(Path(out) / "shards" / f"shard_{index:04d}")


def shard_folder(out: str | os.PathLike[str], index: int) -> Path:
    """The path of shard ``index``'s folder."""
    return shard_run(out, index).path


def shard_complete(out: str | os.PathLike[str], index: int) -> bool:
    return shard_run(out, index).is_complete


def _configure_threads(arch: str, threads: int | None) -> str:
    import torch

    from taichi_capillary.runtime import init_taichi

    if threads is not None:
        torch.set_num_threads(int(threads))
        os.environ.setdefault("OMP_NUM_THREADS", str(threads))
    return init_taichi(arch, threads=threads)


def run_shard(sweep: SweepConfig, index: int, out: str | os.PathLike[str],
              threads: int | None = None, arch: str = "cpu") -> str:
    """Train, deploy and record shard ``index`` of ``sweep`` under ``out`` (idempotent)."""
    from taichi_capillary.runtime import torch_device
    from taichi_capillary.scene import build_scene
    from taichi_capillary.training import Member, Trainer

    run = shard_run(out, index)
    folder = run.path
    if run.is_complete:
        return str(folder)
    rows = sweep.shards()[index]
    folder.mkdir(parents=True, exist_ok=True)
    _configure_threads(arch, threads)
    members = [Member(r["radius_um"], r["speed_bl_per_s"], seed=r["seed"]) for r in rows]
    config = sweep.shard_config(members)
    scene = build_scene(config.scene, arch=arch, progress=False)
    device = torch_device()

    def report(episodes: int, stage: str = "train") -> None:
        if stage != "train" or episodes % 10 == 0 or episodes == sweep.episodes:
            run.write_json(RunFolder.PROGRESS, {"stage": stage, "episodes": episodes,
                                                "of": sweep.episodes, "members": len(members)})

    trainer = Trainer(config, folder / "train", scene, device=device)
    trainer.train(progress=False, on_episode=report)
    report(sweep.episodes, stage="deploy")
    deployment = deploy_members(sweep, folder / "train", folder / "deploy", scene, device)
    records = member_records(rows, folder / "train", deployment, sweep,
                             deployment_particle_steps(sweep, scene.geometry))
    run.write_json(RunFolder.RESULT, {"shard": index, "code_version": code_version(),
                                      "members": records})
    report(sweep.episodes, stage="done")
    run.mark_complete(f"{len(records)} members")
    return str(folder)


DEPLOY_BATCH_MEMBERS = 8
"""Members deployed together; each batch is kept when done, so an interrupted shard repeats at
most one batch of deployments. Members are independent of the batch they are deployed in
(own action generator, environments seeded by the deployment seed), so the batch size does
not change any result."""


def deploy_members(sweep: SweepConfig, run: Path, out: Path, scene: Any, device: str,
                   batch_members: int = DEPLOY_BATCH_MEMBERS) -> dict[str, Any]:
    """Deploy every member's best checkpoint of ``run`` at its own radius and speed, in batches
    of ``batch_members`` (``out/batch_KKK/``); returns the merged per-member summaries."""
    from taichi_capillary.deployment.runner import DeployConfig
    from taichi_capillary.deployment.service import deploy_groups, learned_group

    paths = RunFolder(run).require_checkpoints()
    config = DeployConfig(duration_s=sweep.deploy_duration_s, repeats=1,
                          record_every_s=sweep.deploy_record_every_s, seed=sweep.seed,
                          task=sweep.task, trajectory_envs=0)
    policies: dict[str, Any] = {}
    for index, start in enumerate(range(0, len(paths), batch_members)):
        folder = out / f"batch_{index:03d}"
        summary_path = RunFolder(folder).summary_path  # written last: the batch is complete
        if not summary_path.exists():
            group, payloads = learned_group(paths[start:start + batch_members], repeats=1,
                                            seed=sweep.seed, device=device)
            tasks = [p["config"]["task"] for p in payloads]
            group["member_parameters"] = {
                name: [float(t[name]) for t in tasks]
                for name in ("radius_um", "speed_bl_per_s", "flow_scale")}
            deploy_groups({"learned": group}, scene, config, device, folder, progress=False)
        policies.update(json.loads(summary_path.read_text())["policies"])
    return {"policies": policies}


def member_records(rows: list[dict[str, Any]], run: Path, deployment: dict[str, Any],
                   sweep: SweepConfig, particle_steps: int) -> list[dict[str, Any]]:
    """Per-member results: plan entry, cumulative reward, deployment metrics and counters."""
    from taichi_capillary.training import read_metrics

    table = read_metrics(run)
    policies = deployment["policies"]
    records = []
    for member, row in enumerate(rows):
        entry = policies[f"member_{member:03d}"]
        rewards = table["reward"][:, member]
        records.append({
            **row,
            "cumulative_reward": float(np.nansum(rewards)),
            "best_reward": float(np.nanmax(rewards)),
            "success": bool(entry["success"]),
            "robots_within_20um": float(entry["robots_within_20um"]),
            "equilibrium_distance_um": float(entry["equilibrium_distance_um"]),
            "time_to_equilibrium_s": float(entry["time_to_equilibrium_s"]),
            "counters": dict(entry.get("counters", {})),
            "particle_steps": particle_steps,
        })
    return records


def deployment_particle_steps(sweep: SweepConfig, geometry: Any) -> int:
    """Particle-steps (robots and RBCs) of one member's deployment: the denominator of the
    safety-counter rates."""
    from taichi_capillary.config import from_mapping
    from taichi_capillary.particles import SystemConfig

    system = from_mapping(SystemConfig, dict(sweep.task.system), n_robots=sweep.task.n_robots)
    lumen_um2 = float((np.asarray(geometry.mask) != 0).sum()) * geometry.dx_um ** 2
    particles = sweep.task.n_robots + system.resolved_rbc_count(lumen_um2)
    return int(round(sweep.deploy_duration_s / system.dt_s)) * particles
