"""Glue between the ``deploy``/``demo`` commands and the deployment runner."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
from typing import Any

from taichi_capillary.config import ConfigError, from_mapping
from taichi_capillary.deployment.metrics import MetricsConfig
from taichi_capillary.deployment.policies import (
    LearnedPolicy,
    RandomPolicy,
    RunAndRotatePolicy,
    load_checkpoints,
)
from taichi_capillary.deployment.runner import (
    DeployConfig,
    check_transfer,
    deploy_policy,
    write_outputs,
)
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.scene import Scene, SceneConfig


def engine_factory(scene: Scene, device: str):
    from taichi_capillary.training import make_engine

    return lambda task, n_envs: make_engine(scene, task, n_envs, device)


def run_checkpoints(run: Path) -> list[Path]:
    paths = sorted((Path(run) / "checkpoints").glob("member_*.pt"))
    if not paths:
        raise FileNotFoundError(f"{run} has no checkpoints/member_*.pt: is it a training run "
                                f"folder, and has it finished at least one episode?")
    return paths


def learned_group(paths: list[Path], repeats: int, seed: int, device: str,
                  ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The "learned" deployment group of member checkpoints, and their payloads."""
    model, payloads = load_checkpoints(paths)
    names = [f"member_{int(p['member']):03d}" for p in payloads]
    provenance = [{"name": name, "path": str(path), "episode": payload.get("episode"),
                   "reward": payload.get("reward"), "code_version": payload.get("code_version")}
                  for name, path, payload in zip(names, paths, payloads, strict=True)]
    policy = LearnedPolicy(model, repeats, seed, names,
                           member_seeds=[int(p["seed"]) for p in payloads],
                           normalisers=[p.get("observation_normaliser") for p in payloads],
                           device=device)
    group = {"policy": policy, "names": names, "provenance": provenance}
    return group, payloads


def baseline_groups(seed: int, device: str) -> dict[str, dict[str, Any]]:
    """The two reference policies: uniform random actions, and run-and-rotate."""
    return {"random": {"policy": RandomPolicy(seed, device=device), "names": ["random"]},
            "run-and-rotate": {"policy": RunAndRotatePolicy(), "names": ["run-and-rotate"]}}


def deploy_groups(groups: dict[str, dict[str, Any]], scene: Scene, config: DeployConfig,
                  device: str, out: Path, progress: bool = True) -> dict[str, Any]:
    """Deploy each group ({"policy", "names"}, optionally "member_parameters": per-member
    robots, see ``deploy_policy``) and write the outputs."""
    factory = engine_factory(scene, device)
    results = {}
    for group, spec in groups.items():
        results[group] = deploy_policy(spec["policy"], group, len(spec["names"]), scene, config,
                                       factory, progress=progress,
                                       member_parameters=spec.get("member_parameters"))
    return write_outputs(out, results, config, scene, groups)


def deploy_from_arguments(args: argparse.Namespace) -> dict[str, Any]:
    from taichi_capillary.field import SourcePlacementError
    from taichi_capillary.runtime import init_taichi, resolve_arch, torch_device
    from taichi_capillary.scene import build_scene, scene_geometry

    payloads, learned = [], None
    device = "cuda" if resolve_arch(args.arch) == "cuda" else "cpu"
    if args.run is not None or args.checkpoint is not None:
        paths = run_checkpoints(args.run) if args.run is not None else [args.checkpoint]
        learned, payloads = learned_group(paths, args.repeats, args.seed, device)
    trained = payloads[0]["config"] if payloads else None
    task_values = dict(trained["task"]) if trained else {}
    task_values.update({k: v for k, v in {"radius_um": args.radius_um,
                                          "speed_bl_per_s": args.speed_bl,
                                          "n_robots": args.robots}.items() if v is not None})
    task = from_mapping(ChemotaxisConfig, task_values)
    scene_values = dict(trained["scene"]) if trained else {}
    if args.geometry is not None:
        scene_values["geometry"] = args.geometry
    if args.flow is not None:
        scene_values["flow"] = args.flow
    if args.source:
        scene_values["sources_um"] = tuple(tuple(s) for s in args.source)
    if getattr(args, "allow_unconverged_flow", False):
        scene_values["allow_unconverged_flow"] = True
    scene_config = from_mapping(SceneConfig, scene_values)
    metrics = MetricsConfig(required_robots=math.ceil(0.8 * task.n_robots))
    config = DeployConfig(duration_s=args.duration_s, repeats=args.repeats,
                          record_every_s=args.record_every_s, seed=args.seed, task=task,
                          metrics=metrics)
    if payloads:
        check_transfer(payloads, task, scene_geometry(scene_config), args.transfer,
                       sources_um=scene_config.sources_um)
    init_taichi(args.arch, threads=args.threads)
    try:
        scene = build_scene(scene_config, arch=args.arch, progress=not args.no_progress)
    except SourcePlacementError as error:
        origin = "--source" if args.source else (
            "the checkpoint's training scene" if payloads else "the default (119, 175) um")
        raise ConfigError(f"{error}. The source(s) came from {origin}; give the sources of "
                          "this bed with --source X,Y (um, origin at the bottom-left, y up), "
                          "once per source") from None
    if learned is not None:
        groups = {"learned": learned}
    else:
        groups = {args.policy: baseline_groups(args.seed, torch_device())[args.policy]}
    return deploy_groups(groups, scene, config, torch_device(), Path(args.out),
                         progress=not args.no_progress)


def replace_task(config: DeployConfig, **changes: Any) -> DeployConfig:
    return dataclasses.replace(config, task=dataclasses.replace(config.task, **changes))
