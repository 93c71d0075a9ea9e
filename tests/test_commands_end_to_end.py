"""The commands chained as a user would: train -> deploy --run -> plot, and a tiny demo."""

from __future__ import annotations

import json

import pytest

from taichi_capillary.cli import main


@pytest.fixture
def flow_cache(default_scene, tmp_path, monkeypatch):
    """A flow cache that already holds the default bed's solve (no 10-second re-solve)."""
    from taichi_capillary.flow import save_flow
    from taichi_capillary.scene import cached_flow_path

    monkeypatch.setenv("TAICHI_CAPILLARY_CACHE", str(tmp_path / "cache"))
    save_flow(cached_flow_path(default_scene.geometry, 7.94), default_scene.flow)
    return tmp_path / "cache"


def test_train_deploy_and_plot_chain(flow_cache, tmp_path, capsys) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text("checkpoint_every_episodes = 1\n[task]\nn_robots = 3\n"
                      "decisions_per_episode = 4\nsystem = { rbc_count = 4 }\n")
    run = tmp_path / "run"
    assert main(["train", "--config", str(config), "--population", "2", "--episodes", "2",
                 "--no-progress", "--arch", "cpu", "--out", str(run)]) == 0
    assert (run / "COMPLETE").exists() and (run / "config.json").exists()
    out = tmp_path / "deployed"
    assert main(["deploy", "--run", str(run), "--duration-s", "4", "--no-progress",
                 "--arch", "cpu", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["policies"]) == {"member_000", "member_001"}
    assert [d["name"] for d in summary["deployed"]["learned"]] == ["member_000", "member_001"]
    assert summary["config"]["task"]["n_robots"] == 3  # taken from the checkpoints
    assert main(["plot", "deploy", str(out)]) == 0
    assert (out / "trajectories.png").exists() and (out / "distance.png").exists()
    assert "member_001" in capsys.readouterr().out


def test_demo_runs_and_reuses_completed_stages(flow_cache, tmp_path, capsys) -> None:
    out = tmp_path / "demo"
    arguments = ["demo", "--population", "2", "--episodes", "2", "--deploy-duration-s", "4",
                 "--no-progress", "--arch", "cpu", "--out", str(out)]
    assert main(arguments) == 0
    first = capsys.readouterr().out
    assert "learned policies" in first and "run-and-rotate" in first
    for name in ("flow_speed.png", "deploy/summary.json", "deploy/deploy.h5",
                 "deploy/trajectories.png", "train/COMPLETE"):
        assert (out / name).exists(), name
    assert main(arguments) == 0
    assert "reusing the completed deployment" in capsys.readouterr().out
