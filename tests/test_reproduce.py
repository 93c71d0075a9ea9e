"""``capillary reproduce``: every stage at the tiny scale, a report whose numbers are those of
the outputs, complete stages reused, failing stages reported while the others run."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from taichi_capillary.config import ConfigError
from taichi_capillary.reproduce import ReproduceConfig, reproduce
from taichi_capillary.reproduce.runner import (
    MARKER,
    choose_showcase_checkpoint,
    choose_transfer_checkpoint,
    figure_current,
    sweep_members,
)

FIGURES = ("fig1_system.png", "fig2_phase_diagram.png", "fig2_transfer.png", "fig2_peclet.png",
           "fig3_strategies.png", "movie.gif")
"""What the tiny reproduction draws (fig4 needs the applications, skipped here: they have
their own tests)."""
_TINY: dict[str, Path] = {}


def tiny_reproduction_folder(tmp_path_factory) -> Path:
    """One tiny reproduction per test session (shared with test_figures.py)."""
    if "out" not in _TINY:
        out = tmp_path_factory.mktemp("reproduce") / "tiny"
        reproduce(ReproduceConfig(preset="tiny", threads=1, skip=("blocking", "unblocking")),
                  out, progress=False)
        _TINY["out"] = out
    return _TINY["out"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return tiny_reproduction_folder(tmp_path_factory)


def test_tiny_reproduction_runs_every_stage_and_draws_every_figure(tiny) -> None:
    record = json.loads((tiny / "reproduce.json").read_text())
    steps = record["steps"]
    for stage in ("phase_diagram", "transfer", "strategies", "deployment"):
        assert steps[stage]["status"] == "done", steps[stage]
        assert (tiny / stage / MARKER).exists()
    assert steps["blocking"]["status"] == steps["unblocking"]["status"] == "skipped"
    assert steps["fig4_applications.png"]["status"] == "missing inputs"
    for figure in FIGURES:
        assert steps[figure]["status"] == "done", steps[figure]
        assert (tiny / "figures" / figure).stat().st_size > 5_000
    with h5py.File(tiny / "deployment" / "deploy.h5", "r") as handle:
        group = handle["learned"]
        assert group["rbc_position_um"].shape[0] == len(group["particle_time_s"]) == 5


def test_report_numbers_are_those_of_the_outputs(tiny) -> None:
    report = (tiny / "report.md").read_text()
    with h5py.File(tiny / "phase_diagram" / "phase_diagram.h5", "r") as handle:
        successes, members = handle["successes"][...], handle["members"][...]
        radius = handle["radius_um"][...]
    assert f"{int(successes.sum())}/{int(members.sum())} trained members succeed" in report
    assert (f"smallest robots (a = {radius[0]:g} µm), all speeds: "
            f"{int(successes[0].sum())}/{int(members[0].sum())} succeed") in report
    strategies = json.loads((tiny / "strategies" / "summary.json").read_text())
    assert f"{strategies['policies']} policies, k = {strategies['k']}" in report
    summary = json.loads((tiny / "deployment" / "summary.json").read_text())
    entry = next(iter(summary["policies"].values()))
    assert f"equilibrium distance {entry['equilibrium_distance_um']:.1f} µm" in report
    # every drawn figure is linked in both twins, and each section quotes the paper
    images = re.findall(r"!\[[^\]]*\]\(figures/([^)]+)\)", report)
    assert sorted(images) == sorted(FIGURES)
    html = (tiny / "report.html").read_text()
    assert sorted(re.findall(r'<img src="figures/([^"]+)"', html)) == sorted(FIGURES)
    assert report.count("**Paper:**") == html.count("<strong>Paper:</strong>") == 7
    assert "fig4_applications.png was not drawn" in report
    assert "blocking skipped" in report
    # the commands and the code version that made each figure
    record = json.loads((tiny / "reproduce.json").read_text())
    assert record["steps"]["phase_diagram"]["command"] in report
    assert record["code_version"] in html


def test_a_second_run_reuses_what_is_complete(tiny, tmp_path) -> None:
    import shutil

    copy = tmp_path / "again"
    shutil.copytree(tiny, copy)
    shutil.rmtree(copy / "strategies")  # lost: redone; the rest is complete
    (copy / "figures" / "fig3_strategies.png").unlink()
    started = time.time()
    record = reproduce(ReproduceConfig(preset="tiny", threads=1, skip=("blocking",
                                                                       "unblocking")),
                       copy, progress=False)
    steps = record["steps"]
    assert steps["strategies"]["status"] == "done"
    for stage in ("phase_diagram", "transfer", "deployment"):
        assert steps[stage]["status"] == "complete"
        assert steps[stage]["seconds"] is not None  # the time of the run that made it
    assert steps["fig3_strategies.png"]["status"] == "done"
    assert steps["fig2_phase_diagram.png"]["status"] == "complete"
    assert (copy / "figures" / "fig2_phase_diagram.png").stat().st_mtime < started
    # figures kept from the first run are still shown in the report
    report = (copy / "report.md").read_text()
    assert sorted(re.findall(r"!\[[^\]]*\]\(figures/([^)]+)\)", report)) == sorted(FIGURES)


def test_reused_folders_are_read_in_place_and_failures_are_reported(tiny, tmp_path) -> None:
    out, broken = tmp_path / "reusing", tmp_path / "not-a-transfer"
    broken.mkdir()
    record = reproduce(ReproduceConfig(
        preset="tiny", threads=1, skip=("deployment", "blocking", "unblocking"),
        reuse={"phase_diagram": str(tiny / "phase_diagram"), "transfer": str(broken),
               "strategies": str(tiny / "strategies")}), out, progress=False)
    steps = record["steps"]
    assert {steps[s]["status"] for s in ("phase_diagram", "transfer", "strategies")} == {
        "reused"}
    assert not (out / "phase_diagram").exists() and not any(broken.iterdir())
    # the transfer figure fails on the empty folder; the others are still drawn
    assert steps["fig2_transfer.png"]["status"] == "failed"
    assert "does not exist" in steps["fig2_transfer.png"]["message"]
    for figure in ("fig2_phase_diagram.png", "fig2_peclet.png", "fig3_strategies.png"):
        assert steps[figure]["status"] == "done"
    assert steps["fig1_system.png"]["status"] == "missing inputs"
    report = (out / "report.md").read_text()
    assert "fig2_transfer.png was not drawn" in report
    assert "could not be read" in report  # the transfer numbers
    assert "deployment skipped" in report
    assert f"existing folder {tiny / 'phase_diagram'}" in report


def test_checkpoints_are_chosen_from_the_members(tiny) -> None:
    members = sweep_members(tiny / "phase_diagram")
    assert len(members) == 4 and all(Path(m["checkpoint"]).exists() for m in members)
    transfer = choose_transfer_checkpoint(tiny / "phase_diagram")
    showcase = choose_showcase_checkpoint(tiny / "phase_diagram")
    by_path = {m["checkpoint"]: m for m in members}
    succeeded = [m for m in members if m["success"]]
    pool = succeeded or members
    # nearest the paper's training point (1.4 um, 2.5 bl/s) among the successful ones
    distances = [abs(m["radius_um"] - 1.4) / 1.4 + abs(m["speed_bl_per_s"] - 2.5) / 2.5
                 for m in pool]
    assert by_path[transfer]["radius_um"] == pool[int(np.argmin(distances))]["radius_um"]
    # smallest equilibrium distance of the arrived robots; members without arrivals (NaN)
    # compare by their all-robot distance
    def distance(m):
        value = m["equilibrium_distance_um"]
        return value if np.isfinite(value) else m["equilibrium_distance_all_um"]

    assert distance(by_path[showcase]) == min(distance(m) for m in pool)


def test_figure_is_current_only_when_newer_than_its_inputs(tmp_path) -> None:
    folder = tmp_path / "stage"
    folder.mkdir()
    (folder / "summary.json").write_text("{}")
    figure = tmp_path / "figure.png"
    assert not figure_current(figure, [folder])
    figure.write_bytes(b"png")
    assert figure_current(figure, [folder])
    later = figure.stat().st_mtime + 10
    import os

    os.utime(folder / "summary.json", (later, later))
    assert not figure_current(figure, [folder])


def test_bad_reproduce_settings_say_what_is_wrong(tmp_path) -> None:
    with pytest.raises(ConfigError, match="preset"):
        ReproduceConfig(preset="huge")
    with pytest.raises(ConfigError, match="unknown stage"):
        ReproduceConfig(skip=("training",))
    with pytest.raises(ConfigError, match="no such folder"):
        ReproduceConfig(reuse={"phase_diagram": str(tmp_path / "absent")})


def test_command_line_parses_reuse_and_rejects_malformed_pairs(tmp_path) -> None:
    result = subprocess.run([sys.executable, "-m", "taichi_capillary.cli", "reproduce",
                             "--preset", "tiny", "--reuse", "phase_diagram", "--out",
                             str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "STAGE=FOLDER" in result.stderr


def test_the_runner_and_the_report_share_one_figure_to_stage_table(tmp_path) -> None:
    from taichi_capillary.reproduce.report import FIGURE_STAGES, SECTIONS
    from taichi_capillary.reproduce.runner import FIGURES, STAGES, figure_commands

    folders = {stage: tmp_path / stage for stage in STAGES}
    commands = figure_commands(ReproduceConfig(), folders, tmp_path / "figures", set(STAGES))
    assert [name for name, _, _ in commands] == [section[0] for section in SECTIONS]
    assert len(commands) == FIGURES == len(FIGURE_STAGES)
    for name, needs, _ in commands:
        assert tuple(needs) == FIGURE_STAGES[name]
        assert set(needs) <= set(STAGES)
