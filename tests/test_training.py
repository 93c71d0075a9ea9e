"""Population training: resumable with a continuous history, best-reward checkpoints, config."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from training_helpers import metric_rows, small_train_config

from taichi_capillary.config import ConfigError
from taichi_capillary.training import TrainConfig, Trainer, read_metrics


def _config(**changes) -> TrainConfig:
    return small_train_config(**changes)


_rows = metric_rows


@pytest.fixture(scope="module")
def uninterrupted(default_scene, taichi_cpu, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("train") / "full"
    Trainer(_config(), out, default_scene).train(progress=False)
    return out


class _Killed(Exception):
    pass


def test_killed_training_resumes_with_the_same_history(uninterrupted, default_scene,
                                                       tmp_path) -> None:
    out = tmp_path / "resumed"
    trainer = Trainer(_config(), out, default_scene)
    run_episode = trainer.run_episode

    def dying_run_episode():
        if trainer.episode == 3:  # killed during episode 3
            raise _Killed
        return run_episode()

    trainer.run_episode = dying_run_episode
    with pytest.raises(_Killed):
        trainer.train(progress=False)
    # The resume state is from episode 2 (checkpoint every 2), so episode 2's metrics rows are
    # written but not covered by it; a torn half-written row is dropped too.
    assert len(_rows(out)) == 3 * 2
    with (out / "metrics.csv").open("a") as handle:
        handle.write("3,0,1.5")
    resumed = Trainer(_config(), out, default_scene)
    resumed.train(progress=False)
    assert resumed.episode == 5
    assert _rows(out) == _rows(uninterrupted)
    assert (out / "COMPLETE").exists()
    for member in range(2):
        saved = torch.load(out / "checkpoints" / f"member_{member:03d}.pt", weights_only=False)
        reference = torch.load(uninterrupted / "checkpoints" / f"member_{member:03d}.pt",
                               weights_only=False)
        assert saved["episode"] == reference["episode"]
        for key, value in reference["state_dict"].items():
            assert torch.equal(saved["state_dict"][key], value)


def test_population_member_equals_a_separate_run_with_its_seed(uninterrupted, default_scene,
                                                               tmp_path) -> None:
    # Member 1 of the population of 2, trained alone (first_member = 1, population = 1).
    out = tmp_path / "alone"
    Trainer(_config(population=1, first_member=1), out, default_scene).train(progress=False)
    together = read_metrics(uninterrupted)
    alone = read_metrics(out)
    np.testing.assert_allclose(alone["reward"][:, 0], together["reward"][:, 1], rtol=1e-4)
    np.testing.assert_allclose(alone["entropy"][:, 0], together["entropy"][:, 1], rtol=1e-4)


def test_best_checkpoint_holds_the_best_episode_of_each_member(uninterrupted) -> None:
    table = read_metrics(uninterrupted)
    for member in range(2):
        payload = torch.load(uninterrupted / "checkpoints" / f"member_{member:03d}.pt",
                             weights_only=False)
        rewards = table["reward"][:, member]
        assert payload["reward"] == pytest.approx(rewards.max())
        assert payload["episode"] == int(rewards.argmax())
        assert payload["config"]["task"]["radius_um"] == 1.4


def test_a_different_configuration_is_refused_in_the_same_folder(uninterrupted,
                                                                 default_scene) -> None:
    with pytest.raises(ConfigError, match="different configuration"):
        Trainer(_config(seed=4), uninterrupted, default_scene).train(progress=False)


def test_config_file_and_flags_combine_and_unknown_keys_fail(tmp_path) -> None:
    from taichi_capillary.cli import build_parser
    from taichi_capillary.commands.train import resolve_config

    path = tmp_path / "run.toml"
    path.write_text('episodes = 7\n[task]\nradius_um = 2.2\n[ppo]\nlearning_rate = 0.001\n')
    args = build_parser().parse_args(["train", "--config", str(path), "--speed-bl", "3",
                                      "--out", str(tmp_path / "r")])
    config = resolve_config(args)
    assert (config.episodes, config.task.radius_um, config.task.speed_bl_per_s,
            config.ppo.epochs, config.ppo.minibatches, config.ppo.learning_rate) == (
                7, 2.2, 3.0, 4, 4, 0.001)
    path.write_text('[task]\nradius = 2.2\n')
    with pytest.raises(ConfigError, match="radius_um"):
        resolve_config(args)
