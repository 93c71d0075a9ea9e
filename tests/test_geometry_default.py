"""The built-in default bed meets the targets of docs/model.md#geometry; the generator reproduces
it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from taichi_capillary.bedgen import BedConfig, generate_default_bed, rasterise
from taichi_capillary.config import ConfigError, from_mapping
from taichi_capillary.geometry import (
    DEFAULT_DX_UM,
    Geometry,
    clean_mask,
    default_geometry,
    percolating_fluid,
    periodic_components,
    resolve_geometry,
    vessel_runs,
    vessel_width_percentiles,
    vessels_crossing,
)

SOURCE_UM = (119.0, 175.0)


@pytest.fixture(scope="module")
def bed() -> Geometry:
    return default_geometry()


def test_generator_reproduces_the_shipped_png(bed: Geometry) -> None:
    """Pixel-exact here. A tolerance of 0.01 % (23 cells) covers one thing only: numpy's SIMD
    sin/cos may differ in the last ulp between CPUs, which can flip a cell whose centre lies
    within an ulp of a vessel edge. Random streams are fixed by the PCG64 seed."""
    generated = generate_default_bed()
    assert generated.shape == bed.mask.shape and generated.dtype == np.uint8
    differing = int((generated != bed.mask).sum())
    assert differing <= 1e-4 * generated.size, f"{differing} cells differ from the shipped PNG"


def test_default_bed_size_and_cell_size(bed: Geometry) -> None:
    assert (bed.nx, bed.ny) == (504, 464)
    assert bed.dx_um == pytest.approx(200 / 504) and bed.width_um == pytest.approx(200.0)
    assert resolve_geometry(None).mask.tolist() == bed.mask.tolist()
    assert resolve_geometry("default", width_um=200.0).dx_um == pytest.approx(DEFAULT_DX_UM)


def test_default_bed_is_one_periodic_component_and_already_clean(bed: Geometry) -> None:
    assert periodic_components(bed).max() == 1
    assert percolating_fluid(bed).sum() == bed.mask.sum()
    cleaned, report = clean_mask(bed.mask)
    assert not report.changed and np.array_equal(cleaned, bed.mask)


def test_default_bed_fluid_fraction_is_between_0_10_and_0_25(bed: Geometry) -> None:
    assert 0.10 <= bed.fluid_fraction <= 0.25


def test_default_bed_has_four_vessels_crossing_y_90_um(bed: Geometry) -> None:
    assert vessels_crossing(bed, 90.0) == 4
    # They are the parallel capillaries: each run is about one capillary diameter wide.
    widths = [right - left for left, right in vessel_runs(bed, 90.0)]
    assert all(5.0 <= width <= 10.0 for width in widths), widths


def test_default_bed_vessel_widths_lie_within_5_and_10_um(bed: Geometry) -> None:
    p5, p50, p95 = vessel_width_percentiles(bed, (5, 50, 95))
    assert 5.0 <= p5 <= p50 <= p95 <= 10.0, (p5, p50, p95)


def test_default_bed_is_exactly_periodic_with_feeder_and_drainer_at_119_um(bed: Geometry) -> None:
    assert np.array_equal(bed.mask[0], bed.mask[-1])
    for y_um in (0.1, bed.height_um - 0.1):  # drainer (bottom row) and feeder (top row)
        (left, right), = vessel_runs(bed, y_um)
        assert 0.5 * (left + right) == pytest.approx(119.0, abs=bed.dx_um)
        assert right - left == pytest.approx(10.0, abs=2 * bed.dx_um)


def test_source_point_is_well_inside_the_feeder_lumen(bed: Geometry) -> None:
    i, j = (int(c / bed.dx_um) for c in SOURCE_UM)
    assert bed.mask[j, i] == 1
    wall_distance_um = ndimage.distance_transform_edt(bed.mask)[j, i] * bed.dx_um
    assert wall_distance_um >= 4.0  # the feeder radius is 5 µm


def test_peak_to_mean_speed_with_the_default_solver_is_between_3_and_4(default_flow) -> None:
    fluid = default_flow.mask > 0
    speed = np.linalg.norm(default_flow.velocity, axis=-1)[fluid]
    assert speed.mean() == pytest.approx(1.0, rel=1e-6)  # the solver's normalisation
    assert 3.0 <= speed.max() / speed.mean() <= 4.0


def test_generator_is_deterministic_and_seed_dependent() -> None:
    config = BedConfig(seed=11)
    first = generate_default_bed(config)
    assert np.array_equal(first, generate_default_bed(config))
    assert not np.array_equal(first, generate_default_bed(BedConfig(seed=12)))


def test_other_seeds_keep_the_bed_properties() -> None:
    for seed in (2, 3):
        geometry = Geometry(generate_default_bed(BedConfig(seed=seed)), DEFAULT_DX_UM)
        assert periodic_components(geometry).max() == 1
        assert np.array_equal(geometry.mask[0], geometry.mask[-1])
        assert vessels_crossing(geometry, 90.0) == 4


def test_murray_cube_law_diameters() -> None:
    config = BedConfig()
    d0, d1, d2 = (config.diameter_um(g) for g in range(3))
    assert (d0, d1, d2) == pytest.approx((10.0, 7.937, 6.300), abs=1e-3)
    assert d0**3 == pytest.approx(2 * d1**3) and d1**3 == pytest.approx(2 * d2**3)


def test_rasterised_straight_vessel_is_the_exact_strip_and_wraps_the_seam() -> None:
    """Cells whose centre lies within d/2 of a vertical centreline, counted independently."""
    config = BedConfig(width_px=64, height_px=32, width_um=64 * 0.5, inlet_x_um=16.0,
                       feeder_length_um=2.0, tree_depth_um=6.0, margin_um=2.0)
    x_um, diameter = 13.3, 5.1
    depth = np.linspace(-40.0, 10.0, 201)  # starts above the top edge: wraps to the bottom
    image = rasterise([(np.stack([np.full_like(depth, x_um), depth], axis=1), diameter)], config)
    centres = (np.arange(64) + 0.5) * 0.5
    expected = np.abs(centres - x_um) <= diameter / 2
    assert all(np.array_equal(row, expected) for row in image)  # 50 µm > height: every row


def test_bed_config_rejects_bad_values_and_unknown_keys() -> None:
    with pytest.raises(ConfigError, match="generations"):
        BedConfig(generations=0)
    with pytest.raises(ConfigError, match="inlet_x_um"):
        BedConfig(inlet_x_um=250.0)
    with pytest.raises(ConfigError, match="valid keys"):
        from_mapping(BedConfig, {"sead": 3})
