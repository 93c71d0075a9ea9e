"""The blocking sweep: configuration, settled frames, outputs, resuming (a small network)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from taichi_capillary.config import ConfigError


def small_network_flow(folder):
    """flow.h5 of two vertical vessels 6 µm wide joined by two cross links (48 µm high)."""
    from taichi_capillary.flow import save_flow, solve_flow
    from taichi_capillary.geometry import Geometry

    mask = np.zeros((64, 32), dtype=np.uint8)
    mask[:, 3:11] = 1
    mask[:, 19:27] = 1
    mask[4:8, 3:27] = 1
    mask[40:46, 3:27] = 1
    flow = solve_flow(Geometry(mask, 0.75, "two-vessels"), precision="f64")
    path = folder / "flow.h5"
    save_flow(path, flow)
    return path


def tiny_config(flow_path, **overrides):
    from taichi_capillary.applications.blocking import blocking_preset

    values = {"flow": str(flow_path), "source_y_um": 15.0, "robot_counts": (0, 2, 4),
              "radii_um": (1.5, 2.4), "repeats": 2, "duration_s": 4.0, "record_every_s": 1.0,
              "leak_frames": 2, "leak": {"cut_y_um": 15.0, "flux_tolerance": 1e-4}}
    values.update(overrides)
    return blocking_preset("tiny", **values)


@pytest.fixture(scope="module")
def sweep(taichi_cpu, tmp_path_factory):
    from taichi_capillary.applications.blocking import run_blocking

    folder = tmp_path_factory.mktemp("blocking")
    config = tiny_config(small_network_flow(folder))
    path = run_blocking(config, folder / "out", progress=False)
    return config, folder / "out", json.loads(path.read_text())


def test_blocking_config_rejects_unknown_keys_bad_counts_and_a_learned_policy_without_checkpoint():
    from taichi_capillary.applications.blocking import BlockingConfig, blocking_preset

    with pytest.raises(ConfigError, match="unknown key"):
        blocking_preset("tiny", robot_number=3)
    with pytest.raises(ConfigError, match="increasing"):
        BlockingConfig(robot_counts=(4, 2))
    with pytest.raises(ConfigError, match="checkpoint"):
        BlockingConfig(policy="learned")
    with pytest.raises(ConfigError, match="unknown blocking preset"):
        blocking_preset("huge")
    assert blocking_preset("quick", repeats=None).repeats == 3  # unset flags keep the preset


def test_settled_frames_are_evenly_spaced_in_the_settled_part_and_end_with_the_last():
    from taichi_capillary.applications.blocking import BlockingConfig, settled_frames

    config = BlockingConfig(duration_s=100.0, record_every_s=10.0, settle_fraction=0.5,
                            leak_frames=3)
    time_s = np.arange(11) * 10.0
    assert settled_frames(time_s, config).tolist() == [5, 7, 10]  # 7.5 rounded to even
    one = BlockingConfig(duration_s=100.0, record_every_s=10.0, leak_frames=1)
    assert settled_frames(time_s, one).tolist() == [10]


def test_blocking_sweep_tabulates_the_settled_leak_per_count_and_radius(sweep):
    import h5py

    config, out, report = sweep
    assert report["policy"] == "run-and-rotate (heuristic)"
    assert len(report["table"]) == len(config.robot_counts) * len(config.radii_um)
    assert report["sources_um"] == [[5.25, 15.375], [17.25, 15.375]]
    assert report["branches_x_range_um"] == [[2.25, 8.25], [14.25, 20.25]]
    free = [row for row in report["table"] if row["robots"] == 0]
    assert all(row["total"] == 1.0 and row["branches"] == [1.0, 1.0] for row in free)
    with h5py.File(out / "blocking.h5", "r") as handle:
        total = handle["settled_total"][()]
        branches = handle["settled_branches"][()]
        assert total.shape == (3, 2, 2) and branches.shape == (3, 2, 2, 2)
        assert handle["final_positions_um/n_0004"].shape == (2, 2, 4, 2)
        assert "code_version" in handle.attrs and handle.attrs["seed"] == config.seed
    assert np.all(total <= 1.0 + 2e-4) and np.all(total >= 0.0)
    part = json.loads((out / "parts" / "n_0004" / "leak.json").read_text())
    assert part["time_s"] == [2.0, 4.0]  # the settled half, two frames, ending with the last
    for row in report["table"]:  # the table is the mean over repeats of the frame means
        n_index = config.robot_counts.index(row["robots"])
        r_index = config.radii_um.index(row["radius_um"])
        assert row["total"] == pytest.approx(total[n_index, r_index].mean())


def test_blocking_sweep_skips_complete_parts_and_refuses_another_config(sweep, monkeypatch):
    from taichi_capillary.applications import blocking

    config, out, report = sweep

    def fail(*args, **kwargs):
        raise AssertionError("a complete part was deployed again")

    monkeypatch.setattr(blocking, "_deploy_part", fail)
    again = json.loads(blocking.run_blocking(config, out, progress=False).read_text())
    assert again["table"] == report["table"]
    with pytest.raises(ConfigError, match="another configuration"):
        blocking.run_blocking(tiny_config(config.flow, repeats=3), out, progress=False)
