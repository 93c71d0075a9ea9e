"""Unblocking time step and debris: a plug pressed by robots integrates without displacement
caps at the unblocking dt (and does not at the engine's 2 ms, so the check can fail), and
blockage particles carried out through the outflow leave the system."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from test_unblocking import _channel_mask, _tiny


def test_a_plug_pressed_by_robots_integrates_without_caps_at_the_unblocking_dt(
        taichi_cpu) -> None:
    from taichi_capillary.applications.pressed_plug import PressedPlugConfig, pressed_plug
    from taichi_capillary.applications.unblocking import UnblockingConfig

    dt = UnblockingConfig().dt_s
    fine = pressed_plug(PressedPlugConfig(dt_s=dt, duration_s=1.0, n_robots=6))
    coarse = pressed_plug(PressedPlugConfig(dt_s=0.002, duration_s=1.0, n_robots=6))
    assert fine["plug_particles"] >= 8 and fine["steps"] == round(1.0 / dt)
    assert fine["caps"] == 0
    # at 2 ms the bonded plug is beyond the Euler step's stability: the cap binds often
    assert coarse["caps_per_particle_step"] > 0.01
    # the pressed plug is bound (each particle holds about 2 bonds of 76.94 kT at least)
    assert fine["bond_energy_kt_per_particle"] < -76.94
    # pressed: bonded neighbours sit inside the LJ minimum 2a = 2.4 um
    assert fine["bond_distance_um"] < 2.4


@pytest.fixture(scope="module")
def channel_image(tmp_path_factory) -> str:
    from PIL import Image

    path = tmp_path_factory.mktemp("geometry") / "channel.png"  # 47.6 um tall
    Image.fromarray((_channel_mask(ny=120)[::-1] * 255).astype(np.uint8)).save(path)
    return str(path)


def _carried_off(channel_image: str, out, removal: bool) -> dict:
    from taichi_capillary.applications.unblocking import run_unblocking

    # the site at y = 12 um of a 47.6 um periodic channel: every point between the site and the
    # outflow at y = 0 lies within the clearance radius of 16 um, so with the particles carried
    # down, the site clears only by their removal; no tethers, so the fixed flow carries the
    # plug off by itself
    config = _tiny(channel_image, n_robots=1, flow_mode="fixed", max_duration_s=60.0,
                   record_every_s=1.0, outflow_removal=removal,
                   blockage={"clearance_radius_um": 16.0, "rows": 3,
                             "tether_stiffness_kt_per_um2": 0.0})
    path = run_unblocking(config, out, progress=False)
    return json.loads(path.read_text())["arrangements"]["horizontal"]


def test_blockage_carried_out_through_the_outflow_leaves_the_system(
        taichi_cpu, channel_image, tmp_path) -> None:
    result = _carried_off(channel_image, tmp_path / "removed", True)
    n = result["blockage_particles"]
    assert result["cleared"] and result["blockage_removed_at_outflow"] == n
    exits = result["blockage_exit_times_s"]
    assert all(t is not None and 0.0 <= t <= result["clearance_times_s"][0] for t in exits)
    # nothing left in the bed: the restored flow is the free flow
    assert result["restored_leak"]["total"] == pytest.approx(1.0, abs=1e-6)
    assert result["caps_per_particle_step"] == 0.0 and result["dt_s"] == 0.0005
    with h5py.File(tmp_path / "removed" / "horizontal.h5", "r") as handle:
        frames = handle["blockage_um"][()]
        times = handle["time_s"][()]
        exit_time = handle["blockage_exit_time_s"][()]
    assert np.isfinite(frames[0]).all() and np.isnan(frames[-1]).all()
    # a particle's position is recorded until it leaves, and NaN after
    for k, t in enumerate(exit_time):
        assert np.isfinite(frames[times < t - 1e-9, k]).all()
        assert np.isnan(frames[times >= t - 1e-9, k]).all()
    # without removal the same plug re-enters through the feeder and stays in the bed
    kept = _carried_off(channel_image, tmp_path / "periodic", False)
    assert kept["blockage_removed_at_outflow"] == 0
    assert all(t is None for t in kept["blockage_exit_times_s"])
    with h5py.File(tmp_path / "periodic" / "horizontal.h5", "r") as handle:
        assert np.isfinite(handle["blockage_um"][()]).all()
        assert handle["blockage_final_um"][()][:, 1].min() > 12.0  # came round through the top
