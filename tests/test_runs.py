"""The run folder: its layout, markers and clear errors."""

from __future__ import annotations

import json

import pytest

from taichi_capillary.runs import RunFolder


def test_run_folder_layout_matches_what_training_writes(tmp_path) -> None:
    run = RunFolder(tmp_path / "run")
    assert run.config_path == tmp_path / "run" / "config.json"
    assert run.state_path == tmp_path / "run" / "state" / "train_state.pt"
    assert run.member_checkpoint(7) == tmp_path / "run" / "checkpoints" / "member_007.pt"
    assert run.child("train").metrics_path == tmp_path / "run" / "train" / "metrics.csv"
    assert not (tmp_path / "run").exists()  # nothing is created by looking


def test_checkpoints_are_listed_in_member_order_and_missing_ones_are_an_error(tmp_path) -> None:
    run = RunFolder(tmp_path)
    with pytest.raises(FileNotFoundError, match="no checkpoints/member_"):
        run.require_checkpoints()
    for member in (10, 2, 0):
        run.member_checkpoint(member).parent.mkdir(parents=True, exist_ok=True)
        run.member_checkpoint(member).write_bytes(b"")
    assert [p.name for p in run.require_checkpoints()] == [
        "member_000.pt", "member_002.pt", "member_010.pt"]


def test_complete_marker_and_json_round_trip(tmp_path) -> None:
    run = RunFolder(tmp_path / "shard")
    assert run.read_config() is None and not run.is_complete
    run.write_json(RunFolder.CONFIG, {"config": {"seed": 3}})
    assert run.read_config() == {"config": {"seed": 3}}
    assert json.loads(run.config_path.read_text()) == {"config": {"seed": 3}}
    with pytest.raises(FileNotFoundError, match="result.json does not exist"):
        run.read_json(RunFolder.RESULT)
    run.mark_complete("4 members")
    assert run.is_complete and run.complete_path.read_text() == "4 members\n"
    assert not list(run.path.glob(".*.tmp"))  # atomic writes leave no temporary files


def test_a_trained_run_is_a_run_folder(tmp_path, default_scene) -> None:
    # The trainer writes through the same type that deployment and sweeps read.
    from training_helpers import small_train_config

    from taichi_capillary.training import Trainer

    config = small_train_config(episodes=1)
    Trainer(config, tmp_path, default_scene).train(progress=False)
    run = RunFolder(tmp_path)
    assert run.is_complete
    assert run.read_config()["member_seeds"] == config.member_seeds()
    assert len(run.require_checkpoints()) == config.population
    assert run.state_path.is_file() and run.metrics_path.is_file()
