"""The composed flow: default-bed conservation, flow.h5 round trip, the commands."""

from __future__ import annotations

import numpy as np
import pytest


def _resolve_geometry():
    from taichi_capillary.geometry import resolve_geometry  # a rename must fail, not skip

    return resolve_geometry


def _channel_geometry(width: int = 6, rows: int = 5):
    from taichi_capillary.geometry import Geometry

    mask = np.zeros((rows, width + 4), dtype=np.uint8)
    mask[:, 2:2 + width] = 1
    return Geometry(mask, 0.5, "channel")


def test_default_bed_flux_is_equal_through_every_row(taichi_cpu):
    from taichi_capillary import lbm_validation

    geometry = _resolve_geometry()(None)
    result = lbm_validation.network_flux_case(geometry.mask, "default bed", depth_lu=20.0,
                                              tolerance=1e-7)
    assert result.error <= lbm_validation.FLUX_BOUND, result


def test_default_flow_is_the_slab_solve_of_the_lattice_library_normalised_to_mean_speed_one(
        default_flow):
    """The composed flow against the lattice library solved here with the settings written out
    independently (depth 7.94 µm -> h = 7.94 / dx lattice units, nu = 0.2, g = 5e-6): a wrong
    unit conversion or setting in ``solve_flow`` fails; then the normalisation by the mean
    fluid speed of that independent field."""
    import lbm

    fluid = default_flow.mask != 0
    assert default_flow.converged
    config = lbm.SolverConfig(viscosity_lu=0.2, force_lu=5e-6,
                              depth_lu=7.94 / float(default_flow.dx_um), tolerance=1e-6)
    independent = lbm.solve_steady(default_flow.mask.astype(np.uint8), config)
    scale = np.abs(independent.velocity).max()
    np.testing.assert_allclose(default_flow.velocity_lattice, independent.velocity,
                               rtol=0, atol=1e-9 * scale)
    mean_speed = np.linalg.norm(independent.velocity, axis=-1)[fluid].mean()
    assert default_flow.mean_speed_lu == pytest.approx(mean_speed, rel=1e-9)
    np.testing.assert_allclose(default_flow.velocity, independent.velocity / mean_speed,
                               rtol=0, atol=1e-9 * scale / mean_speed)
    assert np.all(default_flow.velocity[~fluid] == 0)
    assert default_flow.peak_to_mean == pytest.approx(
        np.linalg.norm(independent.velocity, axis=-1).max() / mean_speed, rel=1e-9)


def test_default_flow_runs_downwards_with_link_flux_matching_cell_velocities(default_flow):
    # Two independent measures of the mean flux: links across the cuts, and cell-centre u_y.
    link_flux = default_flow.flux_per_row.mean()
    cell_flux = default_flow.velocity_lattice[..., 1].sum() / default_flow.ny
    assert link_flux < 0
    assert cell_flux == pytest.approx(link_flux, rel=1e-2)


def test_flow_file_round_trip_keeps_fields_and_attributes(taichi_cpu, tmp_path):
    import h5py

    from taichi_capillary.flow import load_flow, save_flow, solve_flow

    flow = solve_flow(_channel_geometry(), depth_um=4.0, tolerance=1e-9)
    path = tmp_path / "flow.h5"
    save_flow(path, flow)
    loaded = load_flow(path)
    for name in ("mask", "velocity", "velocity_lattice", "flux_per_row", "history"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(flow, name))
    for name in ("dx_um", "viscosity_lu", "force_lu", "depth_lu", "converged", "steps",
                 "residual", "peak_to_mean", "mean_speed_lu"):
        assert getattr(loaded, name) == getattr(flow, name), name
    assert loaded.depth_lu == pytest.approx(4.0 / 0.5)
    with h5py.File(path) as handle:
        assert "config" in handle.attrs and "code_version" in handle.attrs
        assert handle["mask"].dtype == np.uint8 and handle["velocity"].shape == (5, 10, 2)
    assert [p.name for p in tmp_path.iterdir()] == ["flow.h5"]  # no temporary left behind


def test_pure_2d_flow_records_no_depth(taichi_cpu, tmp_path):
    from taichi_capillary.flow import load_flow, save_flow, solve_flow

    flow = solve_flow(_channel_geometry(), depth_um=None, tolerance=1e-9)
    save_flow(tmp_path / "flow.h5", flow)
    assert flow.depth_lu is None and load_flow(tmp_path / "flow.h5").depth_lu is None


def test_load_flow_rejects_a_file_that_is_not_a_flow(tmp_path):
    import h5py

    from taichi_capillary.flow import load_flow

    with h5py.File(tmp_path / "other.h5", "w") as handle:
        handle["mask"] = np.ones((2, 2))
    with pytest.raises(ValueError, match="not a flow file"):
        load_flow(tmp_path / "other.h5")
    with pytest.raises(FileNotFoundError, match="capillary lbm solve"):
        load_flow(tmp_path / "missing.h5")


def test_lbm_solve_command_runs_exactly_the_requested_steps(taichi_cpu, tmp_path):
    from PIL import Image

    from taichi_capillary.cli import main
    from taichi_capillary.flow import load_flow

    _resolve_geometry()
    image = np.zeros((16, 12), dtype=np.uint8)
    image[:, 4:8] = 255  # a straight vertical vessel, periodic top to bottom
    Image.fromarray(image).save(tmp_path / "vessel.png")
    out = tmp_path / "flow.h5"
    code = main(["lbm", "solve", "--geometry", str(tmp_path / "vessel.png"), "--width-um", "12",
                 "--max-steps", "150", "--tol", "0", "--arch", "cpu", "--no-progress",
                 "--out", str(out)])
    assert code == 0
    flow = load_flow(out)
    assert flow.steps == 150 and not flow.converged
    assert flow.velocity_lattice[..., 1].min() < 0  # flowing along -y


def test_validate_lbm_quick_passes(taichi_cpu, capsys):
    from taichi_capillary.cli import main

    assert main(["validate", "lbm", "--quick", "--no-network", "--arch", "cpu"]) == 0
    output = capsys.readouterr().out
    assert "FAIL" not in output and "Poiseuille" in output and "Brinkman" in output


def test_depth_option_rejects_nonsense():
    import argparse

    from taichi_capillary.commands.lbm import _depth

    assert _depth("none") is None and _depth("7.94") == pytest.approx(7.94)
    with pytest.raises(argparse.ArgumentTypeError, match="positive"):
        _depth("-3")


@pytest.mark.slow
def test_default_bed_f32_matches_f64(taichi_cpu, default_flow):
    from taichi_capillary.flow import solve_flow

    single = solve_flow(_resolve_geometry()(None), precision="f32")
    scale = np.abs(default_flow.velocity_lattice).max()
    difference = np.abs(single.velocity_lattice - default_flow.velocity_lattice).max()
    assert difference / scale < 1e-4


def _cuda_available() -> bool:
    from taichi_capillary.runtime import cuda_available

    return cuda_available()


@pytest.mark.skipif(not _cuda_available(), reason="needs a CUDA GPU")
def test_validate_lbm_passes_on_cuda():
    import subprocess
    import sys

    # A separate process: this session's Taichi runs on the CPU.
    completed = subprocess.run(
        [sys.executable, "-m", "taichi_capillary.cli", "validate", "lbm", "--quick",
         "--no-network", "--arch", "cuda"], capture_output=True, text=True, timeout=600,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
