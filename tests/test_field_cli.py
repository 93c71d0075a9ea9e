"""``capillary field`` and ``capillary peclet`` on a synthetic flow file."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from taichi_capillary.analytic.geodesic import rasterise_rectangles, straight_channel
from taichi_capillary.cli import main
from taichi_capillary.field import FieldConfig, compute_field, load_field
from taichi_capillary.geometry import Geometry

DX_UM = 0.5


@pytest.fixture()
def flow_file(tmp_path):
    """A flow.h5 of the straight 8-µm channel with a uniform downward flow (peak/mean 1)."""
    from taichi_capillary.flow import FlowField, save_flow

    channel = straight_channel()
    mask = rasterise_rectangles(channel.rectangles, round(channel.width_um / DX_UM),
                                round(channel.height_um / DX_UM), DX_UM)
    velocity = np.zeros((*mask.shape, 2))
    velocity[..., 1] = -mask
    flow = FlowField(mask=mask, velocity=velocity, velocity_lattice=velocity * 1e-3,
                     flux_per_row=np.full(mask.shape[0], -1e-3 * mask[0].sum()), dx_um=DX_UM,
                     viscosity_lu=0.2, force_lu=5e-6, depth_lu=None, converged=True, steps=100,
                     residual=0.0, peak_to_mean=1.0, mean_speed_lu=1e-3)
    path = tmp_path / "flow.h5"
    save_flow(path, flow, {"test": True})
    return path, mask


def test_field_command_writes_the_field_of_the_flow_geometry(flow_file, tmp_path, capsys) -> None:
    path, mask = flow_file
    out, png = tmp_path / "field.h5", tmp_path / "field.png"
    code = main(["field", "--flow", str(path), "--source", "10,20", "--source", "10, 45",
                 "--upscale", "2", "--out", str(out), "--plot", str(png)])
    assert code == 0
    assert "wrote" in capsys.readouterr().out
    expected = compute_field(Geometry(mask, DX_UM, "x"),
                             FieldConfig(sources_um=((10.0, 20.0), (10.0, 45.0)), upscale=2))
    loaded = load_field(out)
    np.testing.assert_array_equal(loaded.concentration, expected.concentration)
    with h5py.File(out) as handle:
        assert handle["distance_um"].shape == (2 * mask.shape[0], 2 * mask.shape[1])
        assert handle.attrs["dx_um"] == pytest.approx(DX_UM / 2)
        assert handle.attrs["upscale"] == 2
        np.testing.assert_array_equal(handle.attrs["sources_um"], [[10, 20], [10, 45]])
        config = json.loads(handle.attrs["config"])
        assert config["flow"] == str(path) and config["combine"] == "sum"
    assert png.stat().st_size > 1000


def test_field_command_reports_a_source_in_a_wall(flow_file, tmp_path, capsys) -> None:
    path, _ = flow_file
    code = main(["field", "--flow", str(path), "--source", "2,20", "--out",
                 str(tmp_path / "f.h5")])
    assert code == 2
    assert "inside a wall" in capsys.readouterr().err
    assert not (tmp_path / "f.h5").exists()


def test_field_command_rejects_a_malformed_source(flow_file, tmp_path) -> None:
    path, _ = flow_file
    with pytest.raises(SystemExit):
        main(["field", "--flow", str(path), "--source", "10;20", "--out", str(tmp_path / "f.h5")])


def test_peclet_command_prints_robot_and_chemical_numbers(flow_file, capsys) -> None:
    path, _ = flow_file
    assert main(["peclet", "--radius-um", "1.4", "--speed-bl", "2.5", "--flow", str(path)]) == 0
    text = capsys.readouterr().out
    water = next(line for line in text.splitlines() if line.startswith("water    1.40    2.50"))
    # Pe_t = 7 · 2.8 / 0.18233 = 107.5; Pe_r = 2.5 / 0.069767 = 35.83;
    # Pe_c = (0.1 · 7 µm/s) · 8 µm / 7.7e-10 m²/s = 7.27e-3 (peak/mean 1: the same).
    fields = water.split()
    assert float(fields[6]) == pytest.approx(107.5, rel=2e-3)
    assert float(fields[7]) == pytest.approx(35.8, rel=2e-3)
    assert float(fields[8]) == pytest.approx(7.27e-3, rel=2e-3)
    assert "hydraulic width 8.00 µm" in text
    assert "plasma" in text and "Pe = 1 speeds" in text
