"""Phase-diagram sweeps: plan, seeds, shards, executors, results, transfer, figures."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from taichi_capillary.config import ConfigError
from taichi_capillary.sweeps import ExecutorConfig, collect, run_shards, sweep_config
from taichi_capillary.sweeps.results import tabulate, wilson_interval
from taichi_capillary.sweeps.shard import shard_folder

ROOT = Path(__file__).resolve().parent.parent


def _tiny(**overrides):
    return sweep_config("tiny", **overrides)


def _member_results(out: Path) -> list[dict]:
    records = []
    for path in sorted((out / "shards").glob("shard_*/result.json")):
        records.extend(json.loads(path.read_text())["members"])
    return sorted(records, key=lambda r: (r["point"], r["replicate"]))


def test_paper_preset_is_the_spec_grid() -> None:
    paper = sweep_config("paper")
    assert paper.radii_um == (0.5, 0.9, 1.4, 1.8, 2.2, 2.6, 3.0)
    assert paper.speeds_bl_per_s == (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
    assert (paper.members_per_point, paper.episodes, paper.deploy_duration_s) == (
        30, 10000, 7200.0)
    assert len(paper.members()) == 1680
    assert paper.task.n_robots == 10


def test_member_seeds_depend_on_point_and_replicate_only() -> None:
    sweep = sweep_config("quick")
    seeds = [m["seed"] for m in sweep.members()]
    assert len(set(seeds)) == len(seeds)
    # Another grid and another shard size: the shared members keep their seeds.
    other = sweep_config("quick", radii_um=(3.0, 1.4), members_per_shard=5)
    mine = {(m["radius_um"], m["speed_bl_per_s"], m["replicate"]): m["seed"]
            for m in sweep.members()}
    for m in other.members():
        assert m["seed"] == mine[(m["radius_um"], m["speed_bl_per_s"], m["replicate"])]
    assert sweep_config("quick", seed=1).members()[0]["seed"] != seeds[0]


def test_shards_cover_every_member_once() -> None:
    sweep = sweep_config("quick", members_per_shard=7)
    shards = sweep.shards()
    assert all(len(s) <= 7 for s in shards)
    flat = [(m["point"], m["replicate"]) for s in shards for m in s]
    assert sorted(flat) == sorted((m["point"], m["replicate"]) for m in sweep.members())
    assert len(shards) == math.ceil(len(sweep.members()) / 7)


def test_bad_sweep_settings_say_what_is_wrong() -> None:
    with pytest.raises(ConfigError, match="preset"):
        sweep_config("huge")
    with pytest.raises(ConfigError, match="radii_um"):
        sweep_config("tiny", radii_um=(1.0, 1.0))
    with pytest.raises(ConfigError, match="unknown key"):
        sweep_config("tiny", {"radius": 3})
    with pytest.raises(ConfigError, match="the sweep sets them"):
        sweep_config("tiny", {"train": {"episodes": 3}})
    with pytest.raises(ConfigError, match="unknown key"):
        sweep_config("tiny", {"train": {"ppo": {"epoch": 3}}})


def test_local_workers_default_to_one_one_thread_shard_per_core(monkeypatch) -> None:
    monkeypatch.setattr("taichi_capillary.sweeps.executors.usable_cores", lambda: 8)
    automatic = ExecutorConfig()
    assert automatic.local_workers() == 8 and automatic.shard_threads() == 1
    # fewer pending shards than cores: one process per shard, the cores split between them
    assert automatic.local_workers(pending=3) == 3 and automatic.shard_threads(3) == 2
    assert automatic.local_workers(pending=1) == 1 and automatic.shard_threads(1) == 8
    fixed = ExecutorConfig(workers=2)
    assert fixed.local_workers(pending=5) == 2 and fixed.shard_threads(5) == 4
    assert ExecutorConfig(workers=2, threads=3).shard_threads(5) == 3
    assert ExecutorConfig(arch="cuda").local_workers(pending=5) == 1  # one GPU
    with pytest.raises(ConfigError, match="workers >= 1"):
        ExecutorConfig(workers=0)


@pytest.mark.parametrize(("successes", "trials", "low", "high"), [
    (0, 10, 0.0, 0.2775), (10, 10, 0.7225, 1.0), (5, 10, 0.2366, 0.7634),
    (3, 30, 0.0346, 0.2562)])
def test_wilson_interval_matches_tabulated_values(successes, trials, low, high) -> None:
    # Values of the Wilson score interval at z = 1.96 (e.g. Newcombe 1998, Table I method 3;
    # 5/10: 0.2366-0.7634, 0/10: 0-0.2775).
    got = wilson_interval(successes, trials)
    assert got == pytest.approx((low, high), abs=5e-4)


def _record(point, radius, speed, replicate, success, **extra):
    return {"point": point, "radius_um": radius, "speed_bl_per_s": speed,
            "replicate": replicate, "seed": 7, "estimator_version": 2, "success": success,
            "success_sustained": False, "cumulative_reward": 10.0 * replicate,
            "equilibrium_distance_um": 5.0 + replicate,
            "equilibrium_distance_all_um": 30.0 + replicate,
            "time_to_equilibrium_s": [1.0, float("nan"), 3.0][replicate],
            "robots_within_20um": 8.0, "particle_steps": 1000, "robot_steps": 100,
            "counters": {"wall_pushbacks": point, "displacement_caps": 0,
                         "robot_wall_pushbacks": 0, "robot_displacement_caps": point},
            **extra}


def test_point_statistics_from_member_records() -> None:
    sweep = sweep_config("tiny", members_per_point=3)
    records = []
    for point, (radius, speed) in enumerate(sweep.points):
        for replicate in range(3):
            records.append(_record(point, radius, speed, replicate, replicate < point + 1))
    table = tabulate(records, sweep)
    np.testing.assert_array_equal(table["successes"][:, 0], [1, 2])
    np.testing.assert_allclose(table["success_probability"][:, 0], [1 / 3, 2 / 3])
    np.testing.assert_array_equal(table["sustained_successes"][:, 0], [0, 0])
    np.testing.assert_allclose(table["cumulative_reward"][:, 0], [10.0, 10.0])
    # over the successful members only: replicate 0 at point 0, replicates 0 and 1 at point 1
    np.testing.assert_allclose(table["equilibrium_distance_um"][:, 0], [5.0, 5.5])
    np.testing.assert_array_equal(table["successful_members"][:, 0], [1, 2])
    np.testing.assert_allclose(table["time_to_equilibrium_s"][:, 0], [1.0, 1.0])
    np.testing.assert_array_equal(table["settled_members"][:, 0], [1, 1])
    np.testing.assert_allclose(table["equilibrium_distance_all_um"][:, 0], [31.0, 31.0])
    # the flag is per robot-step: 3 robot caps in 300 robot-steps at point 1 (the 3 push-backs
    # of all particles do not count)
    np.testing.assert_allclose(table["robot_step_rate"][:, 0], [0.0, 3 / 300])
    np.testing.assert_array_equal(table["flagged"][:, 0], [False, True])
    assert table["ci_low"][0, 0] == pytest.approx(wilson_interval(1, 3)[0])
    assert list(table["interval"][:, 0]) == ["wilson", "wilson"]
    # Pe_t = v 2a / D_t with D_t = kT / (6 pi mu a), v = n 2a
    kt = 1.380649e-23 * 310.15
    radius, speed = sweep.radii_um[1], sweep.speeds_bl_per_s[0]
    d_t = kt / (6 * math.pi * 0.89e-3 * radius * 1e-6) * 1e12
    assert table["pe_t_water"][1, 0] == pytest.approx(speed * (2 * radius) ** 2 / d_t)


@pytest.fixture(scope="module")
def tiny_local(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "local"
    subprocess.run([sys.executable, str(ROOT / "sweeps" / "phase_diagram.py"), "--preset",
                    "tiny", "--threads", "1", "--no-progress", "--out", str(out)],
                   check=True, timeout=600)
    return out


def test_version_one_records_keep_loading_and_say_their_estimator() -> None:
    sweep = sweep_config("tiny", members_per_point=3)
    records = []
    for point, (radius, speed) in enumerate(sweep.points):
        for replicate in range(3):
            record = _record(point, radius, speed, replicate, replicate < point + 1)
            for key in ("estimator_version", "success_sustained", "equilibrium_distance_all_um",
                        "robot_steps"):
                record.pop(key)
            record["counters"] = {"wall_pushbacks": point, "displacement_caps": 0}
            records.append(record)
    table = tabulate(records, sweep)
    # version 1's success was the sustained rule, its distance the all-robot mean
    np.testing.assert_array_equal(table["sustained_successes"][:, 0], [1, 2])
    assert np.isnan(table["success_probability"]).all()
    np.testing.assert_allclose(table["equilibrium_distance_all_um"][:, 0], [6.0, 6.0])
    assert list(table["interval"][:, 0]) == ["wilson-conditional-on-one-shared-start"] * 2
    np.testing.assert_array_equal(table["estimator_version"][:, 0], [1, 1])
    # the safety rate falls back to all particle-steps: 3 push-backs in 3000 at point 1
    np.testing.assert_allclose(table["robot_step_rate"][:, 0], [0.0, 3 / 3000])


def test_run_and_rotate_rows_sit_beside_the_learned_ones(tmp_path) -> None:
    from taichi_capillary.sweeps.results import write_summary_csv

    sweep = sweep_config("tiny", members_per_point=3)
    records = []
    for point, (radius, speed) in enumerate(sweep.points):
        for replicate in range(3):
            heuristic = _record(point, radius, speed, replicate, True)
            records.append(_record(point, radius, speed, replicate, False,
                                   heuristic={"run-and-rotate": heuristic}))
    table = tabulate(records, sweep)
    np.testing.assert_array_equal(table["successes"][:, 0], [0, 0])
    np.testing.assert_array_equal(table["heuristic_successes"][:, 0], [3, 3])
    assert np.isnan(table["heuristic_cumulative_reward"]).all()
    write_summary_csv(tmp_path / "summary.csv", table)
    with (tmp_path / "summary.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [r["policy"] for r in rows] == ["learned"] * 2 + ["run-and-rotate"] * 2
    assert [int(r["successes"]) for r in rows] == [0, 0, 3, 3]


def test_tiny_sweep_writes_the_phase_diagram(tiny_local) -> None:
    sweep = sweep_config("tiny")
    with (tiny_local / "summary.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [r["policy"] for r in rows] == ["learned"] * len(sweep.points) + [
        "run-and-rotate"] * len(sweep.points)
    rows = rows[:len(sweep.points)]
    assert {float(r["radius_um"]) for r in rows} == set(sweep.radii_um)
    records = _member_results(tiny_local)
    assert len(records) == len(sweep.members())
    for record, member in zip(records, sweep.members(), strict=True):
        assert record["seed"] == member["seed"]
        run = shard_folder(tiny_local, record["point"]) / "train"
        metrics = list(csv.DictReader((run / "metrics.csv").open()))
        assert float(metrics[0]["radius_um"]) == member["radius_um"]
        assert record["cumulative_reward"] == pytest.approx(
            sum(float(m["reward"]) for m in metrics))
    import h5py

    with h5py.File(tiny_local / "phase_diagram.h5", "r") as handle:
        assert handle["member_success"].shape == (2, 1, 1)
        assert "config" in handle.attrs


def test_a_complete_shard_is_skipped_and_a_lost_one_redone(tiny_local, tmp_path) -> None:
    import shutil

    out = tmp_path / "again"
    shutil.copytree(tiny_local, out)
    before = _member_results(out)
    shutil.rmtree(shard_folder(out, 1))
    # in this process: 2 threads like the session's Taichi (the local sweep ran with 1)
    ran = run_shards(_tiny(), out, ExecutorConfig(workers=1, threads=2), progress=False)
    assert ran == [1]
    assert _member_results(out) == before
    assert run_shards(_tiny(), out, ExecutorConfig(workers=1, threads=2), progress=False) == []
    collect(out)
    with pytest.raises(ConfigError, match="different sweep"):
        run_shards(_tiny(seed=3), out, ExecutorConfig(workers=1, threads=2), progress=False)


def test_deployment_batches_do_not_change_member_results(taichi_cpu, default_scene,
                                                         tmp_path) -> None:
    from taichi_capillary.sweeps.shard import deploy_members

    sweep = _tiny(members_per_shard=2)
    out = tmp_path / "sweep"
    run_shards(sweep, out, ExecutorConfig(workers=1, threads=2), progress=False)
    folder = shard_folder(out, 0)
    together = deploy_members(sweep, folder / "train", tmp_path / "together", default_scene,
                              "cpu", batch_members=2)
    # separate engines, one member each (by default unfinished batches share one engine)
    alone = deploy_members(sweep, folder / "train", tmp_path / "alone", default_scene, "cpu",
                           batch_members=1, engine_members=1)
    assert len(list((tmp_path / "alone").glob("batch_*"))) == 2
    assert together["policies"] == alone["policies"]
    assert together["policies"]["member_000"]["radius_um"] == sweep.radii_um[0]
    assert together["policies"]["member_001"]["radius_um"] == sweep.radii_um[1]


def test_ray_and_submitit_give_the_same_members_as_local(tiny_local, tmp_path) -> None:
    # ray and submitit come with the test extra (the sweeps extra): missing, this must fail
    ray_out, slurm_out = tmp_path / "ray", tmp_path / "slurm"
    run_shards(_tiny(), ray_out, ExecutorConfig(executor="ray", threads=1), progress=False)
    run_shards(_tiny(), slurm_out, ExecutorConfig(executor="slurm", threads=1,
                                                  slurm_cluster="local"), progress=False)
    local = _member_results(tiny_local)
    assert _member_results(ray_out) == local
    assert _member_results(slurm_out) == local


def test_transfer_deploys_one_policy_at_every_point(tiny_local, tmp_path) -> None:
    from taichi_capillary.sweeps.transfer import run_transfer

    checkpoint = shard_folder(tiny_local, 0) / "train" / "checkpoints" / "member_000.pt"
    sweep = _tiny(speeds_bl_per_s=(1.0, 2.5))
    table = run_transfer(checkpoint, sweep, tmp_path / "transfer", deployments=2,
                         threads=2, progress=False)
    assert table["members"].shape == (2, 2)
    np.testing.assert_array_equal(table["members"], 2)
    assert np.all(np.isnan(table["cumulative_reward"]))
    # all-robot distances (the tiny policy need not succeed anywhere, and the equilibrium
    # distance proper is over successful members only)
    assert np.all(np.isfinite(table["equilibrium_distance_all_um"]))
    # Distances differ between points: the robots really changed size and speed.
    assert len(np.unique(np.round(table["member_equilibrium_distance_all_um"], 6))) > 1
    again = run_transfer(checkpoint, sweep, tmp_path / "transfer", deployments=2, threads=2,
                         progress=False)
    np.testing.assert_array_equal(again["member_equilibrium_distance_all_um"],
                                  table["member_equilibrium_distance_all_um"])


def test_phase_diagram_figures_draw(tiny_local, tmp_path) -> None:
    from PIL import Image

    for script in ("fig2_phase_diagram.py", "fig2_peclet.py"):
        out = tmp_path / f"{script}.png"
        subprocess.run([sys.executable, str(ROOT / "figures" / script), str(tiny_local),
                        "--out", str(out)], check=True, timeout=120)
        with Image.open(out) as image:
            assert image.size[0] > 600 and image.size[1] > 300


def test_paper_points_sit_beside_ours_and_say_whether_they_agree() -> None:
    from taichi_capillary.reproduce.paper_points import comparison_markdown, comparison_rows

    sweep = sweep_config("paper-slice", members_per_point=3)
    records = [_record(p, r, v, k, k < (3 if v == 2.5 else 1))
               for p, (r, v) in enumerate(sweep.points) for k in range(3)]
    rows = comparison_rows(tabulate(records, sweep))
    assert [(row["radius_um"], row["speed_bl_per_s"]) for row in rows] == [(1.4, 2.5),
                                                                          (1.4, 5.0)]
    best, fast = rows
    assert best["successes"] == 3 and best["success"] == 1.0
    # 3/3: Wilson [0.44, 1] holds the paper's 80 %; the fast point has no stated number
    assert best["agrees"] is True and fast["agrees"] is None
    assert fast["success"] == pytest.approx(1 / 3)
    text = comparison_markdown(rows)
    assert "| (1.4, 2.5) | 80%" in text and "1/3 = 33%" in text


def test_a_small_sweep_is_spread_over_every_local_worker(tmp_path) -> None:
    from taichi_capillary.sweeps.executors import balance_shards, prepare_folder

    sweep = sweep_config("quick", radii_um=(0.5, 1.4), speeds_bl_per_s=(0.5, 2.5),
                         members_per_point=4)  # 16 members: one shard of 24
    assert len(sweep.shards()) == 1
    two = ExecutorConfig(workers=2)
    balanced = balance_shards(sweep, tmp_path / "new", two)
    assert balanced.members_per_shard == 8 and len(balanced.shards()) == 2
    # the members and their seeds are the same, only grouped differently
    assert balanced.members() == sweep.members()
    assert balance_shards(sweep, tmp_path / "new", ExecutorConfig(workers=1)) == sweep
    assert balance_shards(sweep, tmp_path / "new", ExecutorConfig(workers=2, arch="cuda")) \
        == sweep
    # a folder holding a sweep keeps its split, whatever this machine has
    prepare_folder(sweep, tmp_path / "old")
    assert balance_shards(sweep, tmp_path / "old", two).members_per_shard == 24


def test_a_folder_of_an_older_version_continues_unless_a_value_changed(tmp_path) -> None:
    from taichi_capillary.sweeps.executors import prepare_folder

    sweep = _tiny()
    prepare_folder(sweep, tmp_path)
    path = tmp_path / "sweep.json"
    saved = json.loads(path.read_text())
    del saved["config"]["flag_counter_rate"]  # a key added after the folder was written
    del saved["config"]["scene"]["depth_um"]
    path.write_text(json.dumps(saved))
    prepare_folder(sweep, tmp_path)  # same sweep: the missing keys have their defaults
    with pytest.raises(ConfigError, match="different sweep"):
        prepare_folder(_tiny(flag_counter_rate=0.5), tmp_path)


def test_a_bad_setting_in_a_sweep_script_is_one_line_not_a_traceback(tmp_path) -> None:
    result = subprocess.run([sys.executable, str(ROOT / "sweeps" / "phase_diagram.py"),
                             "--radii=-1,2", "--out", str(tmp_path / "out")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    assert "error: radii_um must be positive" in result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("script", ["phase_diagram", "transfer", "blocking", "unblocking"])
def test_sweep_scripts_share_the_cli_flags(script) -> None:
    result = subprocess.run([sys.executable, str(ROOT / "sweeps" / f"{script}.py"), "--help"],
                            capture_output=True, text=True, timeout=120, check=True)
    text = " ".join(result.stdout.split())
    assert "--arch {auto,cpu,cuda}" in text and "default: auto" in text
    assert "--threads" in text and "--no-progress" in text
    if script != "phase_diagram":
        assert "--checkpoint CHECKPOINT" in text
