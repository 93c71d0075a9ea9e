"""Chemical field f = 1/d_s: geodesic distances against exact ones in synthetic channels."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from taichi_capillary.analytic.geodesic import (
    Channel,
    Rectangle,
    l_bend_channel,
    rasterise_rectangles,
    rectangle_geodesic_um,
    straight_channel,
    straight_channel_distance_um,
    u_bend_channel,
)
from taichi_capillary.config import ConfigError
from taichi_capillary.field import (
    FieldConfig,
    SourcePlacementError,
    compute_field,
    fluid_components,
    load_field,
    save_field,
    upscale_mask,
)
from taichi_capillary.geometry import Geometry

DX_UM = 0.5          # coarse cell; rectangle edges lie on multiples of it
UPSCALE = 4


def _geometry(channel: Channel, dx_um: float = DX_UM) -> Geometry:
    nx, ny = round(channel.width_um / dx_um), round(channel.height_um / dx_um)
    return Geometry(rasterise_rectangles(channel.rectangles, nx, ny, dx_um), dx_um, "test")


def _fluid_points(field, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A reproducible random subset of fine fluid cells: (points [n, 2], j [n], i [n])."""
    j, i = np.nonzero(field.mask)
    pick = np.random.default_rng(seed).choice(j.size, size=min(count, j.size), replace=False)
    j, i = j[pick], i[pick]
    return np.stack([(i + 0.5) * field.dx_um, (j + 0.5) * field.dx_um], axis=1), j, i


def _field(channel: Channel, **overrides):
    config = FieldConfig(sources_um=(channel.source_um,), upscale=UPSCALE, **overrides)
    return compute_field(_geometry(channel), config)


# ------------------------------------------------------------------------------------------------
# The exact reference itself
# ------------------------------------------------------------------------------------------------


def test_exact_geodesic_reproduces_hand_computed_bend_lengths() -> None:
    # L: source (27, 37) -> inner corner (24, 16) -> (15, 13): sqrt(3² + 21²) + sqrt(9² + 3²).
    channel = l_bend_channel()
    distance, direction = rectangle_geodesic_um(channel.source_um, np.array([[15.0, 13.0]]),
                                                channel.rectangles, channel.height_um)
    assert distance[0] == pytest.approx(np.hypot(3, 21) + np.hypot(9, 3), rel=1e-12)
    np.testing.assert_allclose(direction[0], np.array([-9.0, -3.0]) / np.hypot(9, 3))
    # U: (17, 33) -> (34, 30) -> (34, 16) -> (17, 13): sqrt(17² + 3²) + 14 + sqrt(17² + 3²).
    channel = u_bend_channel()
    distance, _ = rectangle_geodesic_um(channel.source_um, np.array([[17.0, 13.0]]),
                                        channel.rectangles, channel.height_um)
    assert distance[0] == pytest.approx(2 * np.hypot(17, 3) + 14, rel=1e-12)
    # Straight, periodic: 50 µm up equals 10 µm down through the seam of a 60 µm domain.
    assert straight_channel_distance_um((10, 5), np.array([10.0, 55.0]), 60.0) == pytest.approx(10)


# ------------------------------------------------------------------------------------------------
# Accuracy of the fast-marching distance
# ------------------------------------------------------------------------------------------------


def test_straight_channel_distance_equals_distance_along_channel() -> None:
    channel = straight_channel()
    field = _field(channel)
    # Along the axis of the channel (the column of cells whose left edge is x = 10 µm).
    column = int(round(channel.source_um[0] / field.dx_um))
    y = (np.arange(field.ny) + 0.5) * field.dx_um
    along = np.stack([np.full(field.ny, (column + 0.5) * field.dx_um), y], axis=1)
    exact_along = straight_channel_distance_um(channel.source_um, along, channel.height_um)
    away = exact_along > 1.0
    error = np.abs(field.distance_um[:, column] - exact_along) / exact_along
    assert error[away].max() <= 0.005
    # And everywhere in the channel (every point sees the source in a straight channel).
    points, j, i = _fluid_points(field, 4000)
    exact = straight_channel_distance_um(channel.source_um, points, channel.height_um)
    away = exact > 1.0
    assert (np.abs(field.distance_um[j, i] - exact) / exact)[away].max() <= 0.005


@pytest.mark.parametrize("builder", [l_bend_channel, u_bend_channel], ids=["L", "U"])
def test_bent_channel_distance_matches_exact_geodesic(builder) -> None:
    channel = builder()
    field = _field(channel)
    points, j, i = _fluid_points(field, 2500, seed=1)
    exact, _ = rectangle_geodesic_um(channel.source_um, points, channel.rectangles,
                                     channel.height_um)
    away = exact > 1.0
    assert np.isfinite(field.distance_um[j, i]).all()
    assert (np.abs(field.distance_um[j, i] - exact) / exact)[away].max() <= 0.01


@pytest.mark.parametrize("builder", [l_bend_channel, u_bend_channel], ids=["L", "U"])
def test_gradient_direction_follows_the_channel(builder) -> None:
    channel = builder()
    field = _field(channel)
    h = field.dx_um
    points, j, i = _fluid_points(field, 1500, seed=2)
    exact, direction = rectangle_geodesic_um(channel.source_um, points, channel.rectangles,
                                             channel.height_um)
    # Where the exact distance has a kink inside the ±h stencil (the cut locus where two routes
    # meet), the gradient is undefined: keep points whose exact central difference matches the
    # exact direction.
    exact_difference = []
    for step in (np.array([h, 0.0]), np.array([0.0, h])):
        plus, _ = rectangle_geodesic_um(channel.source_um, points + step, channel.rectangles,
                                        channel.height_um)
        minus, _ = rectangle_geodesic_um(channel.source_um, points - step, channel.rectangles,
                                         channel.height_um)
        exact_difference.append((plus - minus) / (2 * h))
    smooth = np.all(np.abs(np.stack(exact_difference, axis=1) - direction) < 0.01, axis=1)
    distance = field.distance_um.astype(np.float64)
    inner = (i > 0) & (i < field.nx - 1)
    i_left, i_right = np.clip(i - 1, 0, field.nx - 1), np.clip(i + 1, 0, field.nx - 1)
    gradient_x = (distance[j, i_right] - distance[j, i_left]) / (2 * h)
    gradient_y = (distance[(j + 1) % field.ny, i] - distance[(j - 1) % field.ny, i]) / (2 * h)
    corners = np.asarray(channel.bend_corners_um)
    corner_gap = np.linalg.norm(points[:, None, :] - corners[None], axis=2).min(axis=1)
    use = (smooth & inner & np.isfinite(gradient_x) & np.isfinite(gradient_y)
           & (exact > 1.0) & (corner_gap > 2.5))
    assert use.sum() > 500
    cosine = ((gradient_x[use] * direction[use, 0] + gradient_y[use] * direction[use, 1])
              / np.hypot(gradient_x[use], gradient_y[use]))
    angle_deg = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
    assert angle_deg.max() <= 5.0


# ------------------------------------------------------------------------------------------------
# Periodicity, walls, superposition, floor
# ------------------------------------------------------------------------------------------------


def test_point_below_bottom_edge_is_near_a_source_above_it_through_the_seam() -> None:
    channel = Channel((Rectangle(6.0, 0.0, 14.0, 60.0),), 20.0, 60.0, source_um=(10.0, 1.0))
    geometry = _geometry(channel)
    periodic = compute_field(geometry, FieldConfig(sources_um=(channel.source_um,)))
    # A point just below the bottom edge is the top of the domain: ~2 µm away through the seam.
    top, column = periodic.ny - 8, int(round(10.0 / periodic.dx_um))
    point = np.array([(column + 0.5) * periodic.dx_um, (top + 0.5) * periodic.dx_um])
    through_seam = straight_channel_distance_um(channel.source_um, point, channel.height_um)
    assert through_seam < 2.0
    assert periodic.distance_um[top, column] == pytest.approx(through_seam, rel=0.01)
    isolated = compute_field(geometry, FieldConfig(sources_um=(channel.source_um,),
                                                   periodic_y=False))
    assert isolated.distance_um[top, column] > 50.0
    # d is 1-Lipschitz, so across the seam neighbouring rows differ by at most one cell...
    fluid = periodic.mask[0] > 0
    seam_jump = np.abs(periodic.distance_um[0, fluid] - periodic.distance_um[-1, fluid])
    assert seam_jump.max() <= periodic.dx_um * 1.01
    # ...and sampled f is continuous across the seam.
    x = np.linspace(7.0, 13.0, 25)
    below, above = periodic.sample(x, -1e-4), periodic.sample(x, 1e-4)
    np.testing.assert_allclose(below, above, rtol=1e-3)


def test_point_behind_a_wall_gets_the_long_way_round() -> None:
    channel = u_bend_channel()
    field = _field(channel)
    target = np.array([[17.0625, 13.0625]])                         # a fine cell centre
    straight_line = float(np.linalg.norm(target[0] - channel.source_um))
    exact, _ = rectangle_geodesic_um(channel.source_um, target, channel.rectangles,
                                     channel.height_um)
    i, j = (target[0] / field.dx_um).astype(int)
    assert straight_line < 21.0 and exact[0] > 48.0
    assert field.distance_um[j, i] == pytest.approx(exact[0], rel=0.01)


def test_two_sources_superpose_as_the_sum_of_single_source_fields() -> None:
    geometry = _geometry(u_bend_channel())
    sources = ((17.0, 33.0), (7.0, 45.0))
    both = compute_field(geometry, FieldConfig(sources_um=sources))
    singles = [compute_field(geometry, FieldConfig(sources_um=(s,))) for s in sources]
    np.testing.assert_allclose(both.concentration,
                               singles[0].concentration + singles[1].concentration, rtol=1e-6)
    nearest = compute_field(geometry, FieldConfig(sources_um=sources, combine="nearest"))
    closest = np.minimum(singles[0].distance_um, singles[1].distance_um)
    np.testing.assert_allclose(nearest.distance_um, closest)
    fluid = nearest.mask > 0
    np.testing.assert_allclose(nearest.concentration[fluid], 1.0 / closest[fluid], rtol=1e-6)
    # Switching a source off gives back the other source's field.
    np.testing.assert_allclose(both.concentration_for([False, True]), singles[1].concentration,
                               rtol=1e-6)


def test_concentration_is_inverse_floored_distance_and_zero_in_walls() -> None:
    channel = straight_channel()
    field = _field(channel, floor_cells=2.0)
    fluid = field.mask > 0
    assert field.floor_um == pytest.approx(2.0 * DX_UM / UPSCALE)
    assert field.distance_um[fluid].min() == pytest.approx(field.floor_um)
    np.testing.assert_allclose(field.concentration[fluid], 1.0 / field.distance_um[fluid],
                               rtol=1e-6)
    assert field.concentration.max() == pytest.approx(1.0 / field.floor_um, rel=1e-6)
    assert np.all(field.concentration[~fluid] == 0.0)
    assert np.all(np.isinf(field.distance_um[~fluid]))


def test_unreachable_fluid_gets_zero_concentration() -> None:
    channel = Channel((Rectangle(6.0, 0.0, 14.0, 60.0), Rectangle(16.0, 20.0, 19.0, 30.0)),
                      20.0, 60.0, source_um=(10.0, 20.0))
    field = _field(channel)
    pocket = np.zeros_like(field.mask, dtype=bool)
    rows = slice(int(20 / field.dx_um), int(30 / field.dx_um))
    pocket[rows, int(16 / field.dx_um):int(19 / field.dx_um)] = True
    assert field.mask[pocket].all()
    assert np.all(field.concentration[pocket] == 0.0)
    assert np.all(np.isinf(field.distance_um[pocket]))
    assert np.all(field.concentration[(field.mask > 0) & ~pocket] > 0.0)


def test_filled_concentration_keeps_fluid_and_copies_it_into_walls() -> None:
    field = _field(straight_channel())
    filled = field.concentration_filled()
    fluid = field.mask > 0
    np.testing.assert_array_equal(filled[fluid], field.concentration[fluid])
    left_wall = int(round(6.0 / field.dx_um)) - 1        # the wall column next to x = 6 µm
    np.testing.assert_array_equal(filled[:, left_wall], field.concentration[:, left_wall + 1])


def test_fluid_components_join_across_the_seam_and_find_the_spanning_network() -> None:
    mask = np.zeros((20, 12), dtype=np.uint8)
    mask[:, 1:3] = 1          # spans bottom to top: the network
    mask[:4, 6:8] = 1         # touches the bottom only ...
    mask[15:, 6:8] = 1        # ... and the top only: one component through the seam, not spanning
    mask[8:11, 10:12] = 1     # an interior pocket
    labels, percolating = fluid_components(mask)
    assert labels[0, 6] == labels[-1, 6] != labels[0, 1]
    assert percolating[labels[5, 1]]
    assert not percolating[labels[0, 6]] and not percolating[labels[9, 10]]
    assert len(np.unique(labels[mask > 0])) == 3
    separate, _ = fluid_components(mask, periodic_y=False)
    assert separate[0, 6] != separate[-1, 6]


def test_upscale_mask_is_nearest_neighbour() -> None:
    mask = np.array([[1, 0], [0, 1]], dtype=np.uint8)
    fine = upscale_mask(mask, 3)
    assert fine.shape == (6, 6)
    np.testing.assert_array_equal(fine[::3, ::3], mask)
    np.testing.assert_array_equal(fine, np.kron(mask, np.ones((3, 3), dtype=np.uint8)))


# ------------------------------------------------------------------------------------------------
# Errors
# ------------------------------------------------------------------------------------------------


def test_source_in_a_wall_is_an_error_that_says_where_the_fluid_is() -> None:
    geometry = _geometry(straight_channel())
    message = r"inside a wall.*nearest fluid \(cell centre\) is 1\.2\d µm"
    with pytest.raises(SourcePlacementError, match=message):
        compute_field(geometry, FieldConfig(sources_um=((15.0, 20.0),)))


def test_source_outside_the_domain_is_an_error() -> None:
    geometry = _geometry(straight_channel())
    for source in ((10.0, -0.5), (10.0, 60.0), (-1.0, 20.0), (25.0, 20.0)):
        with pytest.raises(SourcePlacementError, match="outside the domain"):
            compute_field(geometry, FieldConfig(sources_um=(source,)))


def test_source_in_an_isolated_pocket_is_an_error() -> None:
    channel = Channel((Rectangle(6.0, 0.0, 14.0, 60.0), Rectangle(16.0, 20.0, 19.0, 30.0)),
                      20.0, 60.0, source_um=(17.5, 25.0))
    message = r"isolated fluid pocket.*nearest network fluid \(cell centre\) is 3\.7\d µm"
    with pytest.raises(SourcePlacementError, match=message):
        _field(channel)


def test_geometry_without_a_spanning_vessel_is_an_error() -> None:
    channel = Channel((Rectangle(6.0, 10.0, 14.0, 50.0),), 20.0, 60.0, source_um=(10.0, 20.0))
    with pytest.raises(SourcePlacementError, match="no fluid component that spans"):
        _field(channel)


def test_field_config_rejects_bad_values_and_unknown_keys() -> None:
    with pytest.raises(ConfigError, match="unknown key"):
        FieldConfig.from_dict({"sources": [[1, 2]]})
    with pytest.raises(ConfigError, match="combine"):
        FieldConfig(combine="max")
    with pytest.raises(ConfigError, match="upscale"):
        FieldConfig(upscale=0)
    with pytest.raises(ConfigError, match="at least one"):
        FieldConfig(sources_um=())
    with pytest.raises(ConfigError, match="pair"):
        FieldConfig(sources_um=((1.0, 2.0, 3.0),))
    config = FieldConfig.from_dict({"sources_um": [[1, 2], [3, 4.5]], "upscale": 2})
    assert config.sources_um == ((1.0, 2.0), (3.0, 4.5))


# ------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------


def test_saved_field_loads_back_identically_with_its_configuration(tmp_path) -> None:
    geometry = _geometry(u_bend_channel())
    config = FieldConfig(sources_um=((17.0, 33.0), (7.0, 45.0)), upscale=2)
    field = compute_field(geometry, config)
    path = tmp_path / "field.h5"
    save_field(path, field, config, extra_config={"geometry": "test"})
    loaded = load_field(path)
    for name in ("distance_um", "concentration", "mask", "distance_per_source_um"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(field, name))
    assert loaded.dx_um == field.dx_um and loaded.upscale == 2
    assert loaded.sources_um == config.sources_um and loaded.combine == "sum"
    with h5py.File(path) as handle:
        stored = json.loads(handle.attrs["config"])
        assert stored["sources_um"] == [[17.0, 33.0], [7.0, 45.0]]
        assert stored["geometry"] == "test"
        assert "code_version" in handle.attrs
    with pytest.raises(FileNotFoundError, match="capillary field"):
        load_field(tmp_path / "missing.h5")
