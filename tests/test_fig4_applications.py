"""Figure 4 draws from tiny blocking outputs, with and without the unblocking outputs."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def _figure_module():
    spec = importlib.util.spec_from_file_location(
        "fig4_applications", ROOT / "figures" / "fig4_applications.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def blocking_dir(taichi_cpu, tmp_path_factory):
    from test_blocking import small_network_flow, tiny_config

    from taichi_capillary.applications.blocking import run_blocking

    folder = tmp_path_factory.mktemp("fig4")
    config = tiny_config(small_network_flow(folder), robot_counts=(0, 3), repeats=1,
                         leak_frames=1)
    run_blocking(config, folder / "blocking", progress=False)
    return folder / "blocking"


def _unblocking_dir(folder: Path, blocking_dir: Path) -> Path:
    """Outputs in the layout the unblocking sweep writes (values made up for the drawing)."""
    import h5py

    with h5py.File(blocking_dir / "blocking.h5", "r") as handle:
        mask, speed, dx = handle["mask"][()], handle["flow_speed"][()], handle.attrs["dx_um"]
    leak = {"total": 1.0, "branches": [{"x_range_um": [2.25, 8.25], "leak": 1.0}]}
    arrangements = {}
    for index, name in enumerate(("vertical", "horizontal")):
        arrangements[name] = {"free_leak": leak, "blocked_leak": {**leak, "total": 0.2},
                              "restored_leak": {**leak, "total": 0.9}, "cleared": index == 0,
                              "clearance_times_s": [3.0], "sites_um": [[5.0, 20.0]]}
        with h5py.File(folder / f"{name}.h5", "w") as handle:
            handle["mask"] = mask
            handle["flow_speed"] = speed
            handle["blockage_initial_um"] = np.array([[5.0, 20.0], [6.0, 21.0]])
            handle["robot_initial_um"] = np.array([[5.0, 40.0]])
            handle["blockage_final_um"] = np.array([[5.0, 10.0], [6.0, 5.0]])
            handle.attrs["dx_um"] = dx
            handle.attrs["sources_um"] = np.array([[5.0, 20.0]])
    (folder / "unblocking.json").write_text(json.dumps(
        {"arrangements": arrangements, "config": {}, "code_version": "test"}))
    return folder


def _texts(ax) -> list[str]:
    return [t.get_text() for t in ax.texts]


def test_figure_draws_blocking_panels_and_says_not_run_without_unblocking(blocking_dir,
                                                                          tmp_path):
    fig4 = _figure_module()
    panels = fig4.draw(fig4.read_blocking(blocking_dir), fig4.read_unblocking(None),
                       tmp_path / "fig4.png")
    assert (tmp_path / "fig4.png").stat().st_size > 10_000
    a, b, c, d, e, f = panels
    assert a.get_title().startswith("a) blocking: 3 robots")
    assert len(a.collections) >= 1  # the robots' discs
    radius_lines = [bars for bars in b.containers if bars.get_label().startswith("a = ")]
    assert len(radius_lines) == 2
    data_line = radius_lines[0].lines[0]
    assert np.allclose(data_line.get_xdata(), [0, 3])
    assert data_line.get_ydata()[0] == 1.0  # no robots: the healthy flow
    assert len([bars for bars in c.containers if bars.get_label().startswith("x = ")]) == 2
    for ax in (d, e, f):
        assert "not run" in _texts(ax)


def test_figure_draws_unblocking_set_ups_and_leak_bars(blocking_dir, tmp_path):
    fig4 = _figure_module()
    unblocking = _unblocking_dir(tmp_path, blocking_dir)
    assert fig4.main([str(blocking_dir), str(unblocking), "--out",
                      str(tmp_path / "fig4.png")]) == 0
    panels = fig4.draw(fig4.read_blocking(blocking_dir), fig4.read_unblocking(unblocking),
                       tmp_path / "again.png")
    d, e, f = panels[3:]
    for ax in (d, e, f):
        assert "not run" not in _texts(ax)
    assert len(d.collections) == 2  # initial and final blockage discs
    heights = sorted(round(p.get_height(), 3) for p in f.patches)
    assert heights == [0.2, 0.2, 0.9, 0.9, 1.0, 1.0]  # free, blocked, restored per arrangement
    assert [t.get_text() for t in f.get_xticklabels()] == ["vertical\n(cleared)",
                                                           "horizontal\n(not cleared)"]
