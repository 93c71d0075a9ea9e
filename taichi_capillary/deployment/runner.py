"""Deployment runs: a policy acts for a long time without learning (SPEC section 7)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from taichi_capillary.config import ConfigError, require, to_dict
from taichi_capillary.deployment.metrics import MetricsConfig, deployment_metrics
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig, ChemotaxisEnv, env_seeds
from taichi_capillary.geometry import mask_digest
from taichi_capillary.io import atomic_h5, code_version, write_json
from taichi_capillary.scene import Scene


@dataclass(frozen=True)
class DeployConfig:
    """A deployment: which robots, for how long, what is recorded."""

    duration_s: float = 7200.0
    """Simulated time (paper: two hours)."""
    repeats: int = 1
    """Independent deployments (seeds) per policy."""
    record_every_s: float = 1.0
    """Interval of the recorded robot-source distances."""
    trajectory_envs: int = 2
    """Environments per policy whose robot trajectories are stored."""
    seed: int = 0
    """Seed of the deployment environments and of the policies' action sampling."""
    task: ChemotaxisConfig = field(default_factory=ChemotaxisConfig)
    """Robots and observation (reset rules are switched off during deployment)."""
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    """Estimators of the summary metrics."""

    def __post_init__(self) -> None:
        require(self.duration_s > 0, "duration_s must be positive")
        require(self.repeats >= 1, "repeats must be at least 1")
        require(self.record_every_s > 0, "record_every_s must be positive")
        ratio = self.record_every_s / self.task.decision_interval_s
        require(abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1,
                f"record_every_s ({self.record_every_s}) must be a whole multiple of the decision "
                f"interval ({self.task.decision_interval_s} s)")
        decisions = self.duration_s / self.task.decision_interval_s
        require(abs(decisions - round(decisions)) < 1e-6,
                f"duration_s ({self.duration_s}) must be a whole multiple of the decision "
                f"interval ({self.task.decision_interval_s} s)")
        require(self.duration_s >= 2 * self.record_every_s,
                f"duration_s ({self.duration_s}) must cover at least two recording intervals "
                f"(record_every_s = {self.record_every_s})")


def check_transfer(payloads: list[dict[str, Any]], task: ChemotaxisConfig, geometry: Any,
                   transfer: bool) -> None:
    """Refuse checkpoints trained for other robots or another geometry unless ``transfer``."""
    if transfer:
        return
    geometry_hash = mask_digest(geometry)
    for payload in payloads:
        trained = payload["config"]["task"]
        problems = []
        for key in ("radius_um", "speed_bl_per_s", "n_robots", "flow_scale"):
            if not np.isclose(float(trained[key]), float(getattr(task, key))):
                problems.append(f"{key}: trained {trained[key]}, deploying {getattr(task, key)}")
        if payload.get("geometry_hash") not in (None, geometry_hash):
            problems.append(f"geometry: trained on {payload.get('geometry')!r} "
                            f"(hash {payload.get('geometry_hash')}), deploying on "
                            f"{geometry.name!r} (hash {geometry_hash})")
        if problems:
            raise ConfigError(
                f"checkpoint of member {payload.get('member')} does not match this deployment ("
                + "; ".join(problems) + "). Pass --transfer to deploy it anyway (model transfer)")


def deploy_policy(policy: Any, name: str, members: int, scene: Scene, config: DeployConfig,
                  engine_factory: Any, progress: bool = True) -> dict[str, Any]:
    """Run ``policy`` on ``members × repeats`` environments and return series and metrics."""
    from tqdm import tqdm

    task = config.task.without_resets()
    n_envs = members * config.repeats
    env = ChemotaxisEnv(engine_factory(task, n_envs), task, scene.geometry.height_um)
    # Every member and every policy deployed with this config starts from the same R systems,
    # so that policies are compared on the same starts (paired comparison).
    env.set_parameters(seeds=env_seeds(config.seed, config.repeats).repeat(members))
    observation, _ = env.reset()
    decisions = int(round(config.duration_s / task.decision_interval_s))
    every = int(round(config.record_every_s / task.decision_interval_s))
    traj_envs = min(config.trajectory_envs, n_envs)
    times, distances, trajectories = [0.0], [env.robot_distance_um().cpu().numpy()], []
    trajectories.append(_robot_positions(env, traj_envs))
    for step in tqdm(range(1, decisions + 1), disable=not progress, desc=f"deploy {name}",
                     unit="decision", dynamic_ncols=True, mininterval=1.0):
        observation, *_ = env.step(policy(observation))
        if step % every == 0:
            times.append(step * task.decision_interval_s)
            distances.append(env.robot_distance_um().cpu().numpy())
            trajectories.append(_robot_positions(env, traj_envs))
    time_s = np.asarray(times)
    distance = np.stack(distances)  # [frame, env, robot]
    per_env = [deployment_metrics(time_s, distance[:, e], config.metrics) for e in range(n_envs)]
    return {"time_s": time_s, "distance_um": distance, "trajectory_um": np.stack(trajectories),
            "metrics": per_env, "counters": _counters(env)}


def _robot_positions(env: ChemotaxisEnv, n: int) -> np.ndarray:
    """Robot positions [n envs, robots, 2] with y unwrapped."""
    return env.engine.position_unwrapped_um()[:n, : env.n_robots].cpu().numpy()


def _counters(env: ChemotaxisEnv) -> dict[str, Any]:
    counters = getattr(env.engine, "counters", {})
    counters = counters() if callable(counters) else counters
    return {k: (v.sum().item() if torch.is_tensor(v) else v) for k, v in dict(counters).items()}


def summarise(per_env: list[dict[str, Any]], repeats: int) -> list[dict[str, Any]]:
    """Per-member summaries: repeat metrics plus the success fraction over repeats."""
    summaries = []
    for member in range(len(per_env) // repeats):
        block = per_env[member * repeats:(member + 1) * repeats]
        entry = dict(block[0]) if repeats == 1 else {
            "success": bool(np.mean([b["success"] for b in block]) >= 0.5),
            "robots_within_20um": float(np.median([b["robots_within_20um"] for b in block])),
            "equilibrium_distance_um": float(np.median(
                [b["equilibrium_distance_um"] for b in block])),
            "time_to_equilibrium_s": float(np.nanmedian(
                [b["time_to_equilibrium_s"] for b in block])),
            "repeats": block}
        entry["success_fraction"] = float(np.mean([b["success"] for b in block]))
        summaries.append(entry)
    return summaries


def write_outputs(out: Path, results: dict[str, dict[str, Any]], config: DeployConfig,
                  scene: Scene, sources: dict[str, Any]) -> dict[str, Any]:
    """``summary.json`` and ``deploy.h5`` (atomic) for a set of deployed policies."""
    out = Path(out)
    summary: dict[str, Any] = {
        "estimator": config.metrics.describe(),
        "config": to_dict(config),
        "scene": to_dict(scene.config),
        "code_version": code_version(),
        "deployed": {group: sources[group].get("provenance", sources[group]["names"])
                     for group in results},
        "geometry": scene.geometry.name,
        "source_um": list(config.task.source_um),
        "policies": {},
    }
    for group, result in results.items():
        members = summarise(result["metrics"], config.repeats)
        names = sources[group]["names"]
        for name, entry in zip(names, members, strict=True):
            summary["policies"][name] = {**entry, "group": group}
        summary.setdefault("groups", {})[group] = {
            "members": len(names),
            "success_fraction": float(np.mean([m["success_fraction"] for m in members])),
            "mean_equilibrium_distance_um": float(np.mean(
                [m["equilibrium_distance_um"] for m in members])),
            "safety_counters": result["counters"],
        }
    out.mkdir(parents=True, exist_ok=True)
    speed = np.linalg.norm(scene.flow.velocity, axis=-1)
    with atomic_h5(out / "deploy.h5", summary["config"], seed=config.seed) as handle:
        handle.create_dataset("mask", data=scene.geometry.mask.astype(np.uint8))
        handle.create_dataset("flow_speed", data=speed.astype(np.float32))
        handle.attrs["dx_um"] = scene.geometry.dx_um
        handle.attrs["source_um"] = list(config.task.source_um)
        handle.attrs["estimator"] = summary["estimator"]
        for group, result in results.items():
            g = handle.create_group(group)
            g.attrs["names"] = list(sources[group]["names"])
            g.create_dataset("time_s", data=result["time_s"])
            g.create_dataset("mean_distance_um", data=result["distance_um"].mean(axis=2))
            g.create_dataset("distance_um", data=result["distance_um"].astype(np.float32),
                             compression="gzip")
            g.create_dataset("trajectory_um", data=result["trajectory_um"].astype(np.float32),
                             compression="gzip")
    write_json(out / "summary.json", summary)
    return summary
