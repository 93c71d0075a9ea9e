"""Deployment: heuristic beats random, mismatched checkpoints are refused, outputs are complete."""

from __future__ import annotations

import json

import pytest
import torch

from rl import PopulationActorCritic
from taichi_capillary.config import ConfigError, to_dict
from taichi_capillary.deployment.policies import RandomPolicy, RunAndRotatePolicy
from taichi_capillary.deployment.runner import DeployConfig, check_transfer
from taichi_capillary.deployment.service import deploy_groups
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.geometry import mask_digest
from taichi_capillary.training import TrainConfig


@pytest.fixture(scope="module")
def heuristic_summary(default_scene, taichi_cpu, tmp_path_factory):
    out = tmp_path_factory.mktemp("deploy")
    config = DeployConfig(duration_s=240.0, repeats=2, record_every_s=2.0, seed=5)
    groups = {"random": {"policy": RandomPolicy(1), "names": ["random"]},
              "run-and-rotate": {"policy": RunAndRotatePolicy(), "names": ["run-and-rotate"]}}
    summary = deploy_groups(groups, default_scene, config, "cpu", out, progress=False)
    return out, summary


def test_run_and_rotate_beats_random_on_distance(heuristic_summary) -> None:
    _, summary = heuristic_summary
    heuristic = summary["groups"]["run-and-rotate"]["mean_equilibrium_distance_all_um"]
    random = summary["groups"]["random"]["mean_equilibrium_distance_all_um"]
    assert heuristic < random - 10.0


def test_outputs_hold_summary_series_and_estimator(heuristic_summary) -> None:
    import h5py

    out, _ = heuristic_summary
    saved = json.loads((out / "summary.json").read_text())
    for name in ("random", "run-and-rotate"):
        entry = saved["policies"][name]
        assert {"success", "robots_within_20um", "equilibrium_distance_um",
                "time_to_equilibrium_s"} <= set(entry)
    assert "median" in saved["estimator"]
    assert "at least half of the repeats" in saved["estimator"]
    with h5py.File(out / "deploy.h5", "r") as handle:
        series = handle["run-and-rotate/mean_distance_um"][...]
        assert series.shape == (121, 2)  # frames at 0, 2, ..., 240 s; two repeats
        assert handle["run-and-rotate/trajectory_um"].shape[2:] == (10, 2)
        assert "config" in handle.attrs


def test_plots_are_drawn(heuristic_summary) -> None:
    from taichi_capillary.plotting import plot_deployment

    out, _ = heuristic_summary
    paths = plot_deployment(out)
    assert all(p.exists() and p.stat().st_size > 10_000 for p in paths)


def _payload(geometry) -> dict:
    model = PopulationActorCritic(population=1, observation_dim=1, n_actions=4, seeds=[1])
    return {"state_dict": model.member_state_dict(0), "member": 0, "seed": 1,
            "config": to_dict(TrainConfig()), "geometry": "default",
            "geometry_hash": mask_digest(geometry)}


def test_mismatched_checkpoint_is_refused_unless_transfer(default_scene) -> None:
    payload = _payload(default_scene.geometry)
    matching = ChemotaxisConfig()
    check_transfer([payload], matching, default_scene.geometry, transfer=False)
    other = ChemotaxisConfig(radius_um=2.2)
    with pytest.raises(ConfigError, match="radius_um: trained 1.4, deploying 2.2.*--transfer"):
        check_transfer([payload], other, default_scene.geometry, transfer=False)
    check_transfer([payload], other, default_scene.geometry, transfer=True)
    payload["geometry_hash"] = "0" * 16
    with pytest.raises(ConfigError, match="geometry"):
        check_transfer([payload], matching, default_scene.geometry, transfer=False)


def test_deploy_command_explains_a_mismatch(default_scene, tmp_path, capsys) -> None:
    from taichi_capillary.cli import main

    path = tmp_path / "member.pt"
    torch.save(_payload(default_scene.geometry), path)
    code = main(["deploy", "--checkpoint", str(path), "--speed-bl", "4", "--duration-s", "2",
                 "--out", str(tmp_path / "out")])
    assert code == 2
    assert "speed_bl_per_s: trained 2.5, deploying 4.0" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
