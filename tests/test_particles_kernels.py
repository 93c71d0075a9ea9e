"""Per-kernel checks of the particle engine against NumPy twins and closed forms."""


import numpy as np
import pytest
import taichi as ti
import torch

from taichi_capillary.particles import forces, rng, walls
from taichi_capillary.sampling import bilinear_periodic_y_numpy

# ----------------------------------------------------------------------------------------------
# Random numbers
# ----------------------------------------------------------------------------------------------

KNOWN_ANSWERS = [  # Random123 philox4x32-10 known-answer vectors
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]


@ti.kernel
def _philox_kernel(counter: ti.types.ndarray(dtype=ti.u32, ndim=2),
                   key: ti.types.ndarray(dtype=ti.u32, ndim=2),
                   out: ti.types.ndarray(dtype=ti.u32, ndim=2)):
    for p in range(counter.shape[0]):
        a, b, c, d = rng.philox4x32(counter[p, 0], counter[p, 1], counter[p, 2], counter[p, 3],
                                    key[p, 0], key[p, 1])
        out[p, 0] = a
        out[p, 1] = b
        out[p, 2] = c
        out[p, 3] = d


@ti.kernel
def _normal_kernel(words: ti.types.ndarray(dtype=ti.u32, ndim=2),
                   out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    for p in range(words.shape[0]):
        z0, z1 = rng.normal_pair(words[p, 0], words[p, 1])
        out[p, 0] = z0
        out[p, 1] = z1


def test_numpy_philox_reproduces_published_known_answers():
    for counter, key, expected in KNOWN_ANSWERS:
        assert tuple(int(v) for v in rng.philox4x32_numpy(counter, key)) == expected


def test_taichi_philox_is_bit_identical_to_numpy_twin(taichi_cpu):
    generator = np.random.default_rng(1)
    counter = generator.integers(0, 2**32, size=(4096, 4), dtype=np.uint64).astype(np.uint32)
    key = generator.integers(0, 2**32, size=(4096, 2), dtype=np.uint64).astype(np.uint32)
    counter[: len(KNOWN_ANSWERS)] = [c for c, _, _ in KNOWN_ANSWERS]
    key[: len(KNOWN_ANSWERS)] = [k for _, k, _ in KNOWN_ANSWERS]
    out = np.zeros_like(counter)
    _philox_kernel(counter, key, out)
    np.testing.assert_array_equal(out, rng.philox4x32_numpy(counter, key))


def test_taichi_normals_match_libm_box_muller_and_have_unit_moments(taichi_cpu):
    count = 400_000
    counter = np.stack([np.arange(count), np.zeros(count), np.full(count, 7), np.zeros(count)],
                       -1).astype(np.uint32)
    words = np.ascontiguousarray(rng.philox4x32_numpy(counter, [11, 12])[:, :2])
    words[:4] = [[0, 0], [0xFFFFFFFF, 0xFFFFFFFF], [0x80000000, 0x20000000], [5, 0xE0000000]]
    out = np.zeros((count, 2), dtype=np.float32)
    _normal_kernel(words, out)
    z0, z1 = rng.normal_pair_numpy(words[:, 0], words[:, 1])
    # the polynomial log / sincos agree with libm to float32 rounding, even in the tails
    assert np.abs(out[:, 0] - z0).max() < 5e-6 and np.abs(out[:, 1] - z1).max() < 5e-6
    samples = out.astype(np.float64).ravel()
    n = samples.size
    assert abs(samples.mean()) < 4 / np.sqrt(n)
    assert abs(samples.var() - 1) < 4 * np.sqrt(2 / n)
    assert abs((samples**4).mean() - 3) < 4 * np.sqrt(96 / n)
    assert abs(np.corrcoef(out[:, 0], out[:, 1])[0, 1]) < 4 / np.sqrt(count)


# ----------------------------------------------------------------------------------------------
# WCA forces
# ----------------------------------------------------------------------------------------------


def test_pair_force_is_minus_derivative_of_wca_potential(taichi_cpu):
    cutoff = 1.4 + 1.5
    sigma = cutoff * 2 ** (-1 / 6)
    r = np.linspace(0.85 * sigma, cutoff * 0.999, 200)
    angle = np.linspace(0, 2 * np.pi, r.size)
    dx = (r * np.cos(angle)).astype(np.float32)
    dy = (r * np.sin(angle)).astype(np.float32)
    out = np.zeros((r.size, 2), dtype=np.float32)
    forces.evaluate_pair_force(dx, dy, cutoff, 1.0, 0.8, out)
    h = 1e-6
    derivative = (forces.wca_potential_numpy(r + h, cutoff)
                  - forces.wca_potential_numpy(r - h, cutoff)) / (2 * h)
    # (dx, dy) points from i to j: the force on i is +V'(r) along it (repulsion pushes i away)
    expected = np.stack([derivative * dx / r, derivative * dy / r], -1)
    np.testing.assert_allclose(out, expected, rtol=2e-4, atol=1e-4 * np.abs(expected).max())
    assert np.all(out[:, 0] * dx <= 0) and np.all(out[:, 1] * dy <= 0)


def test_pair_force_vanishes_at_and_beyond_cutoff_and_is_capped_below_extrapolation(taichi_cpu):
    cutoff = 3.0
    sigma = cutoff * 2 ** (-1 / 6)
    r = np.array([cutoff, cutoff * 1.0001, 4.0, 10.0, 0.5 * sigma, 0.2 * sigma, 0.8 * sigma],
                 dtype=np.float32)
    out = np.zeros((r.size, 2), dtype=np.float32)
    forces.evaluate_pair_force(r, np.zeros_like(r), cutoff, 1.0, 0.8, out)
    assert np.all(out[:4] == 0)
    held = forces.wca_force_magnitude_numpy(0.8 * sigma, cutoff)
    np.testing.assert_allclose(-out[4:, 0], held, rtol=1e-5)
    assert np.all(out[:, 1] == 0)


def test_wall_force_is_minus_derivative_and_zero_beyond_radius(taichi_cpu):
    radius = 1.5
    sigma = radius * 2 ** (-1 / 6)
    distance = np.concatenate([np.linspace(0.85 * sigma, 0.999 * radius, 100),
                               [radius, 2.0, 5.0, -0.3, 0.0, 0.5 * sigma]]).astype(np.float32)
    out = np.zeros(distance.size, dtype=np.float32)
    forces.evaluate_wall_force(distance, radius, 1.0, 0.8, out)
    d = distance[:100].astype(np.float64)
    h = 1e-6
    derivative = (forces.wca_potential_numpy(d + h, radius)
                  - forces.wca_potential_numpy(d - h, radius)) / (2 * h)
    np.testing.assert_allclose(out[:100], -derivative, rtol=2e-4)
    assert np.all(out[100:103] == 0)
    held = forces.wca_force_magnitude_numpy(0.8 * sigma, radius)
    np.testing.assert_allclose(out[103:], held, rtol=1e-5)  # on/behind the wall: still pushes out


def test_held_force_and_its_inverse_match_the_kernels_at_the_default_fraction(taichi_cpu):
    from taichi_capillary.particles import SystemConfig

    fraction = SystemConfig().force_extrapolation_fraction
    cutoffs = np.array([6.0, 4.5, 3.0, 1.0])
    held = forces.held_force_numpy(cutoffs, 1.0, fraction)
    sigma = cutoffs * 2 ** (-1 / 6)
    np.testing.assert_allclose(held * sigma, 24 / fraction * (2 * fraction**-12 - fraction**-6))
    for cutoff, value in zip(cutoffs, held, strict=True):
        pair = np.zeros((2, 2), dtype=np.float32)
        r = (np.array([0.5, 0.99 * fraction]) * cutoff * 2 ** (-1 / 6)).astype(np.float32)
        forces.evaluate_pair_force(r, np.zeros_like(r), cutoff, 1.0, fraction, pair)
        np.testing.assert_allclose(-pair[:, 0], value, rtol=1e-5)
        wall = np.zeros(2, dtype=np.float32)
        forces.evaluate_wall_force(np.array([-0.2, 0.0], dtype=np.float32), cutoff, 1.0,
                                   fraction, wall)
        np.testing.assert_allclose(wall, forces.held_force_numpy(cutoff, 1.0, fraction),
                                   rtol=1e-5)
    # the inverse: the fraction of sigma at which the WCA force equals a given force
    x = forces.fraction_for_force_numpy(held, cutoffs, 1.0)
    np.testing.assert_allclose(x, fraction, rtol=1e-9)
    x = forces.fraction_for_force_numpy(352.6, 6.0, 1.0)
    assert forces.wca_force_magnitude_numpy(x * 6.0 * 2 ** (-1 / 6), 6.0) == pytest.approx(352.6)


# ----------------------------------------------------------------------------------------------
# Walls and grid lookups
# ----------------------------------------------------------------------------------------------


def _channel_mask(ny=40, nx=30, left=6, right=24):
    mask = np.zeros((ny, nx), dtype=np.uint8)
    mask[:, left:right] = 1
    return mask


def test_signed_distance_of_straight_channel_is_distance_to_wall_surface():
    dx = 0.4
    mask = _channel_mask()
    sdf = walls.signed_distance_um(mask, dx)
    x = (np.arange(mask.shape[1]) + 0.5) * dx
    left, right = 6 * dx, 24 * dx
    expected = np.where(mask[0] == 1, np.minimum(x - left, right - x),
                        -np.minimum(np.abs(x - left), np.abs(x - right)))
    np.testing.assert_allclose(sdf, np.broadcast_to(expected, sdf.shape), atol=1e-12)
    normal = walls.wall_normal(sdf, dx, smoothing_px=1.0)
    fluid = mask == 1
    centre_cols = slice(8, 13)  # left half, away from the centre line: normal = +x
    np.testing.assert_allclose(normal[:, centre_cols, 0], 1.0, atol=1e-6)
    np.testing.assert_allclose(normal[fluid][:, 1], 0.0, atol=1e-9)


def test_domain_edges_count_as_walls():
    mask = np.ones((20, 10), dtype=np.uint8)
    sdf = walls.signed_distance_um(mask, 1.0)
    np.testing.assert_allclose(sdf[0], np.minimum(np.arange(10) + 0.5, 9.5 - np.arange(10)))


def test_signed_distance_is_periodic_in_y():
    mask = np.zeros((50, 30), dtype=np.uint8)
    mask[:, 10:20] = 1
    mask[:3, 20:25] = 1  # a pocket touching the bottom row continues at the top
    mask[-3:, 20:25] = 1
    sdf = walls.signed_distance_um(mask, 1.0)
    np.testing.assert_allclose(sdf[0], sdf[-1])


@ti.kernel
def _lookup_kernel(grid: ti.types.ndarray(dtype=ti.f32, ndim=3),
                   normal: ti.types.ndarray(dtype=ti.f32, ndim=3),
                   points: ti.types.ndarray(dtype=ti.f32, ndim=2), inv_dx: ti.f32,
                   periodic_x: ti.i32, reach: ti.f32, out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    for p in range(points.shape[0]):
        d, nx, ny, ux, uy = walls.sample_wall_and_flow_within(
            grid, normal, points[p, 0], points[p, 1], inv_dx, periodic_x, reach)
        out[p, 0] = d
        out[p, 1] = ux
        out[p, 2] = uy
        out[p, 3] = nx
        out[p, 4] = ny


@pytest.mark.parametrize("periodic_x", [0, 1])
def test_fused_lookup_matches_the_shared_numpy_twin(taichi_cpu, periodic_x):
    generator = np.random.default_rng(3)
    ny, nx, dx = 23, 17, 0.5
    grid = generator.normal(size=(ny, nx, 4)).astype(np.float32)
    normal = generator.normal(size=(ny, nx, 2)).astype(np.float32)
    points = np.stack([generator.uniform(0, nx * dx, 3000), generator.uniform(0, ny * dx, 3000)],
                      -1).astype(np.float32)
    points[:4] = [[0.0, 0.0], [nx * dx - 1e-4, ny * dx - 1e-4], [0.1, 11.4], [8.4, 0.05]]
    out = np.zeros((points.shape[0], 5), dtype=np.float32)
    _lookup_kernel(grid, normal, points, 1 / dx, periodic_x, 3.0e38, out)  # normal everywhere
    expected = walls.sample_grid_numpy(grid[..., :3], points[:, 0], points[:, 1], dx,
                                       bool(periodic_x))
    np.testing.assert_allclose(out[:, :3], expected, atol=2e-5)
    expected_normal = walls.sample_normal_numpy(normal, points[:, 0], points[:, 1], dx,
                                                bool(periodic_x))
    np.testing.assert_allclose(out[:, 3:], expected_normal, atol=2e-5)
    assert walls.sample_grid_numpy is bilinear_periodic_y_numpy  # one sampler, one twin


def test_lookup_within_reach_reads_the_normal_only_near_walls(taichi_cpu):
    generator = np.random.default_rng(4)
    ny, nx, dx, reach = 23, 17, 0.5, 0.3
    grid = generator.normal(size=(ny, nx, 4)).astype(np.float32)
    normal = generator.normal(size=(ny, nx, 2)).astype(np.float32)
    points = np.stack([generator.uniform(0, nx * dx, 3000), generator.uniform(0, ny * dx, 3000)],
                      -1).astype(np.float32)
    out = np.zeros((points.shape[0], 5), dtype=np.float32)
    _lookup_kernel(grid, normal, points, 1 / dx, 0, reach, out)
    expected = walls.sample_grid_numpy(grid[..., :3], points[:, 0], points[:, 1], dx, False)
    np.testing.assert_allclose(out[:, :3], expected, atol=2e-5)
    near = out[:, 0] < reach
    assert 0.2 < near.mean() < 0.8  # both cases are exercised
    expected_normal = walls.sample_normal_numpy(normal, points[:, 0], points[:, 1], dx, False)
    np.testing.assert_allclose(out[near, 3:], expected_normal[near], atol=2e-5)
    assert np.all(out[~near, 3:] == 0.0)


def test_bilinear_lookup_is_exact_for_linear_field_including_periodic_seam():
    ny, nx, dx = 10, 8, 1.0
    x = (np.arange(nx) + 0.5) * dx
    grid = np.broadcast_to(2.0 * x, (ny, nx))
    px = np.linspace(0.5, nx - 0.5, 50)
    np.testing.assert_allclose(walls.sample_grid_numpy(grid, px, 3.3, dx, False), 2 * px)
    # periodic y: halfway between the top row centre and the bottom row centre
    column = np.broadcast_to(np.arange(ny, dtype=float)[:, None], (ny, nx))
    assert walls.sample_grid_numpy(column, 2.0, 0.0, dx, False) == pytest.approx(0.5 * (ny - 1))


def test_torch_tensors_are_shared_zero_copy_by_kernels(taichi_cpu):
    words = np.zeros((8, 2), dtype=np.uint32)
    out = torch.zeros((8, 2), dtype=torch.float32)
    pointer = out.data_ptr()
    _normal_kernel(words, out)
    assert out.data_ptr() == pointer and torch.all(out != 0)


def _bifurcation_mask() -> np.ndarray:
    """A channel split by a divider (its top is a bifurcation apex, convex wall corners) with a
    bump from the left wall (concave fluid corners where it meets the wall)."""
    mask = np.zeros((60, 50), dtype=np.uint8)
    mask[:, 5:45] = 1
    mask[0:30, 20:30] = 0  # divider: apex at y = 12 µm, x = 8 .. 12 µm
    mask[40:50, 5:12] = 0  # bump: concave fluid corners at (2, 16) and (2, 20) µm
    return mask


@pytest.mark.parametrize("smoothing_px, shortest", [(0.0, 0.9), (1.0, 0.97)])
def test_interpolated_wall_normal_has_unit_length_at_corners_and_apex(taichi_cpu, smoothing_px,
                                                                       shortest):
    dx, reach = 0.4, 1.5
    mask = _bifurcation_mask()
    sdf = walls.signed_distance_um(mask, dx)
    normal = walls.wall_normal(sdf, dx, smoothing_px=smoothing_px).astype(np.float32)
    grid = walls.packed_grids(sdf, None, mask.shape)
    generator = np.random.default_rng(5)
    corners = np.array([[8.0, 12.0], [12.0, 12.0], [2.0, 16.0], [2.0, 20.0], [4.8, 16.0],
                        [4.8, 20.0]])
    points = (corners[:, None, :] + generator.uniform(-1.5, 1.5, size=(6, 500, 2))).reshape(-1, 2)
    points = points.astype(np.float32)
    out = np.zeros((points.shape[0], 5), dtype=np.float32)
    _lookup_kernel(grid, normal, points, 1 / dx, 0, reach, out)
    near = (out[:, 0] < reach) & (out[:, 0] > -reach)
    raw = walls.sample_grid_numpy(normal, points[:, 0], points[:, 1], dx, False)
    raw_length = np.linalg.norm(raw, axis=-1)
    assert near.sum() > 1000
    print(f"shortest bilinear normal {raw_length[near].min():.3f}")
    assert raw_length[near].min() < shortest  # plain bilinear interpolation shortens it here
    length = np.linalg.norm(out[near, 3:], axis=-1)
    np.testing.assert_allclose(length, 1.0, atol=2e-6)
    # the NumPy twin (used by the reference step) renormalises the same way
    twin = walls.sample_normal_numpy(normal, points[:, 0], points[:, 1], dx, False)
    np.testing.assert_allclose(out[near, 3:], twin[near], atol=2e-6)
    np.testing.assert_allclose(twin[near], raw[near] / raw_length[near, None], atol=1e-12)
