"""Deployment scores against the sources of the field the robots sense, on any bed."""

from __future__ import annotations

import dataclasses
import json

import h5py
import numpy as np
import pytest
import torch
from PIL import Image

from rl import PopulationActorCritic
from taichi_capillary.cli import main
from taichi_capillary.config import to_dict
from taichi_capillary.deployment.policies import RunAndRotatePolicy
from taichi_capillary.deployment.runner import DeployConfig
from taichi_capillary.deployment.service import deploy_groups
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.field import FieldConfig, compute_field
from taichi_capillary.geometry import mask_digest
from taichi_capillary.scene import SceneConfig
from taichi_capillary.training import TrainConfig

LEFT_VESSEL_UM = (36.3, 60.0)
"""A point in the left vessel of the built-in bed (far from the training source)."""
RIGHT_VESSEL_UM = (168.0, 60.0)
"""A point in the right vessel of the built-in bed."""


def _scene_with_sources(scene, sources):
    """The built-in bed with the chemical field of other sources (coarse grid: fast)."""
    config = dataclasses.replace(scene.config, sources_um=tuple(sources), upscale=1)
    field = compute_field(scene.geometry, FieldConfig(sources_um=tuple(sources), upscale=1))
    return dataclasses.replace(scene, field=field, config=config)


def _nearest_distance(positions: np.ndarray, sources, height_um: float) -> np.ndarray:
    best = np.full(positions.shape[:-1], np.inf)
    for x_um, y_um in sources:
        dy = positions[..., 1] - y_um
        dy = dy - height_um * np.round(dy / height_um)
        best = np.minimum(best, np.hypot(positions[..., 0] - x_um, dy))
    return best


def _deploy(scene, out):
    task = ChemotaxisConfig(n_robots=3, system={"rbc_count": 0})
    config = DeployConfig(duration_s=1.0, record_every_s=0.5, seed=2, task=task)
    groups = {"run-and-rotate": {"policy": RunAndRotatePolicy(), "names": ["run-and-rotate"]}}
    return deploy_groups(groups, scene, config, "cpu", out, progress=False)


@pytest.mark.parametrize("sources", [(LEFT_VESSEL_UM,), (LEFT_VESSEL_UM, RIGHT_VESSEL_UM)],
                         ids=["moved", "two"])
def test_deployment_distances_are_to_the_nearest_source_of_the_field(
        default_scene, taichi_cpu, tmp_path, sources) -> None:
    scene = _scene_with_sources(default_scene, sources)
    summary = _deploy(scene, tmp_path)
    with h5py.File(tmp_path / "deploy.h5", "r") as handle:
        distance = handle["run-and-rotate/distance_um"][...]      # [frame, env, robot]
        trajectory = handle["run-and-rotate/trajectory_um"][...]  # [frame, env, robot, 2]
        stored_sources = handle.attrs.get("sources_um")
    expected = _nearest_distance(trajectory.astype(float), sources, scene.geometry.height_um)
    np.testing.assert_allclose(distance, expected, atol=1e-3)
    np.testing.assert_allclose(stored_sources, sources)
    assert summary["sources_um"] == [list(s) for s in sources]
    assert "nearest source" in summary["estimator"]


# -- deploying on another bed ------------------------------------------------------------------


@pytest.fixture
def image_bed(tmp_path, monkeypatch):
    """A 60 x 100 px image (24 x 40 µm) with one vertical vessel at x = 6-18 µm."""
    monkeypatch.setenv("TAICHI_CAPILLARY_CACHE", str(tmp_path / "cache"))
    image = np.zeros((100, 60), dtype=np.uint8)
    image[:, 15:45] = 255
    path = tmp_path / "bed.png"
    Image.fromarray(image).save(path)
    return path


def _deploy_arguments(image, out, *extra: str) -> list[str]:
    return ["deploy", "--geometry", str(image), "--robots", "2", "--duration-s", "1",
            "--record-every-s", "0.5", "--no-progress", "--arch", "cpu", "--out", str(out),
            *extra]


def test_deploy_on_an_image_bed_computes_field_and_scores_for_the_given_sources(
        image_bed, tmp_path, taichi_cpu, monkeypatch) -> None:
    import taichi_capillary.field as field_module

    computed = []
    original = field_module.compute_field

    def recording_compute_field(geometry, config, *args, **kwargs):
        computed.append(config.sources_um)
        return original(geometry, config, *args, **kwargs)

    monkeypatch.setattr(field_module, "compute_field", recording_compute_field)
    out = tmp_path / "out"
    sources = [(12.0, 10.0), (12.0, 30.0)]
    code = main(_deploy_arguments(image_bed, out, "--policy", "run-and-rotate",
                                  "--source", "12,10", "--source", "12.0,30"))
    assert code == 0
    assert computed == [tuple(sources)]
    assert len(list((tmp_path / "cache").glob("flow-*.h5"))) == 1  # this bed's flow was solved
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sources_um"] == [list(s) for s in sources]
    assert summary["scene"]["sources_um"] == [list(s) for s in sources]
    assert summary["geometry"] == str(image_bed)
    with h5py.File(out / "deploy.h5", "r") as handle:
        np.testing.assert_allclose(handle.attrs["sources_um"], sources)
        distance = handle["run-and-rotate/distance_um"][...]
        trajectory = handle["run-and-rotate/trajectory_um"][...]
        height = handle["mask"].shape[0] * float(handle.attrs["dx_um"])
    np.testing.assert_allclose(distance, _nearest_distance(trajectory.astype(float), sources,
                                                           height), atol=1e-3)


def test_deploy_refuses_a_source_inside_a_wall_before_solving(image_bed, tmp_path,
                                                                capsys) -> None:
    out = tmp_path / "out"
    code = main(_deploy_arguments(image_bed, out, "--policy", "random", "--source", "2,20"))
    assert code == 2
    error = capsys.readouterr().err
    assert "inside a wall" in error and "nearest fluid" in error and "--source" in error
    assert not (out / "summary.json").exists()
    assert not list((tmp_path / "cache").glob("flow-*.h5"))  # refused before the flow solve


@pytest.mark.parametrize("bad", ["12", "12,x", "1,2,3"])
def test_deploy_source_must_be_two_numbers(image_bed, tmp_path, capsys, bad) -> None:
    with pytest.raises(SystemExit):
        main(_deploy_arguments(image_bed, tmp_path / "out", "--policy", "random",
                               "--source", bad))
    assert "X,Y" in capsys.readouterr().err


# -- old checkpoints ------------------------------------------------------------------------------


def _legacy_payload(scene, source_um) -> dict:
    """A checkpoint as written before the source moved to the scene (task.source_um)."""
    model = PopulationActorCritic(population=1, observation_dim=1, n_actions=4, seeds=[1])
    config = to_dict(TrainConfig(task=ChemotaxisConfig(n_robots=2, system={"rbc_count": 0})))
    config["task"]["source_um"] = list(source_um)
    return {"state_dict": model.member_state_dict(0), "member": 0, "seed": 1,
            "config": config, "geometry": "default", "geometry_hash": mask_digest(scene.geometry)}


@pytest.fixture
def default_flow_cache(default_scene, tmp_path, monkeypatch):
    from taichi_capillary.flow import save_flow
    from taichi_capillary.scene import cached_flow_path

    monkeypatch.setenv("TAICHI_CAPILLARY_CACHE", str(tmp_path / "cache"))
    save_flow(cached_flow_path(default_scene.geometry, SceneConfig().depth_um),
              default_scene.flow)


def test_old_checkpoint_with_task_source_um_deploys_and_a_disagreement_is_reported(
        default_scene, default_flow_cache, taichi_cpu, tmp_path) -> None:
    arguments = ["--duration-s", "1", "--record-every-s", "0.5", "--no-progress", "--arch",
                 "cpu"]
    agreeing = tmp_path / "agreeing.pt"
    torch.save(_legacy_payload(default_scene, (119.0, 175.0)), agreeing)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an agreeing legacy key is dropped silently
        assert main(["deploy", "--checkpoint", str(agreeing), *arguments,
                     "--out", str(tmp_path / "a")]) == 0
    disagreeing = tmp_path / "disagreeing.pt"
    torch.save(_legacy_payload(default_scene, (40.0, 60.0)), disagreeing)
    with pytest.warns(UserWarning, match=r"task.source_um.*\(40.0, 60.0\).*119.0, 175.0"):
        assert main(["deploy", "--checkpoint", str(disagreeing), *arguments,
                     "--out", str(tmp_path / "b")]) == 0
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["sources_um"] == [[119.0, 175.0]]
    assert "source_um" not in summary["config"]["task"]


def test_checkpoint_deployed_for_other_sources_needs_transfer(default_scene, default_flow_cache,
                                                              taichi_cpu, tmp_path,
                                                              capsys) -> None:
    path = tmp_path / "member.pt"
    torch.save(_legacy_payload(default_scene, (119.0, 175.0)), path)
    arguments = ["deploy", "--checkpoint", str(path), "--source", "36.3,60", "--duration-s",
                 "1", "--record-every-s", "0.5", "--no-progress", "--arch", "cpu"]
    assert main([*arguments, "--out", str(tmp_path / "refused")]) == 2
    assert "sources" in capsys.readouterr().err
    assert main([*arguments, "--transfer", "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["sources_um"] == [[36.3, 60.0]]


def test_trained_checkpoint_deploys_on_another_bed_only_with_transfer(
        image_bed, default_scene, taichi_cpu, tmp_path, capsys) -> None:
    path = tmp_path / "member.pt"
    torch.save(_legacy_payload(default_scene, (119.0, 175.0)), path)
    arguments = _deploy_arguments(image_bed, tmp_path / "refused", "--checkpoint", str(path),
                                  "--source", "12,20")
    assert main(arguments) == 2
    assert "geometry" in capsys.readouterr().err
    out = tmp_path / "transferred"
    assert main(_deploy_arguments(image_bed, out, "--checkpoint", str(path), "--source",
                                  "12,20", "--transfer")) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["geometry"] == str(image_bed) and summary["sources_um"] == [[12.0, 20.0]]
    with h5py.File(out / "deploy.h5", "r") as handle:
        distance = handle["learned/distance_um"][...]
        trajectory = handle["learned/trajectory_um"][...]
        height = handle["mask"].shape[0] * float(handle.attrs["dx_um"])
    np.testing.assert_allclose(distance, _nearest_distance(trajectory.astype(float),
                                                           [(12.0, 20.0)], height), atol=1e-3)
