"""An unconverged flow is refused by default; allowed on request it is warned about, recorded."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_capillary.config import ConfigError, from_mapping
from taichi_capillary.flow import FlowField, save_flow
from taichi_capillary.scene import SceneConfig, build_scene, describe


def _channel_flow(converged: bool) -> FlowField:
    """A synthetic plug flow in a straight vertical channel (10 x 40 px of 0.5 µm)."""
    mask = np.zeros((40, 10), dtype=np.uint8)
    mask[:, 2:8] = 1
    velocity = np.zeros((40, 10, 2))
    velocity[..., 1] = -mask
    return FlowField(mask=mask, velocity=velocity, velocity_lattice=velocity * 1e-3,
                     flux_per_row=np.full(40, -6e-3), dx_um=0.5, viscosity_lu=0.2,
                     force_lu=5e-6, depth_lu=None, converged=converged, steps=1234,
                     residual=3e-4, peak_to_mean=1.0, mean_speed_lu=1e-3)


def _scene_config(tmp_path, converged: bool, **changes) -> SceneConfig:
    path = tmp_path / "flow.h5"
    save_flow(path, _channel_flow(converged))
    return SceneConfig(flow=str(path), sources_um=((2.5, 10.0),), upscale=1, **changes)


def test_unconverged_flow_is_refused_unless_allowed(tmp_path) -> None:
    config = _scene_config(tmp_path, converged=False)
    with pytest.raises(ConfigError, match=r"not converge.*1234 .*allow_unconverged_flow"):
        build_scene(config, progress=False)


def test_allowed_unconverged_flow_warns_and_is_recorded(tmp_path) -> None:
    config = _scene_config(tmp_path, converged=False, allow_unconverged_flow=True)
    with pytest.warns(UserWarning, match="not converge"):
        scene = build_scene(config, progress=False)
    info = describe(scene)
    assert info["flow_converged"] is False
    assert any("not converge" in note for note in info["warnings"])
    assert info["scene"]["allow_unconverged_flow"] is True


def test_converged_flow_builds_without_warning(tmp_path, recwarn) -> None:
    scene = build_scene(_scene_config(tmp_path, converged=True), progress=False)
    assert describe(scene)["flow_converged"] is True and describe(scene)["warnings"] == []
    assert not [w for w in recwarn if "converge" in str(w.message)]


def test_allow_unconverged_flow_is_a_scene_option_off_by_default() -> None:
    assert from_mapping(SceneConfig, {"allow_unconverged_flow": True}).allow_unconverged_flow
    assert SceneConfig().allow_unconverged_flow is False


def test_training_on_an_allowed_unconverged_flow_records_it_in_the_run_folder(tmp_path) -> None:
    import json

    from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
    from taichi_capillary.training import TrainConfig, Trainer

    config = _scene_config(tmp_path, converged=False, allow_unconverged_flow=True)
    with pytest.warns(UserWarning, match="not converge"):
        scene = build_scene(config, progress=False)
    task = ChemotaxisConfig(n_robots=1, radius_um=0.5, decisions_per_episode=4,
                            system={"rbc_count": 0})
    train = TrainConfig(population=1, episodes=1, task=task, scene=config, hidden=(8,))
    Trainer(train, tmp_path / "run", scene).train(progress=False)
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    assert record["scene"]["flow_converged"] is False
    assert any("not converge" in note for note in record["scene"]["warnings"])
