"""Overlap-free random placement of the particles at a reset (``place_kernel``).

``engine.py`` calls it as ``kernels.place_kernel`` (re-exported there).
"""

import taichi as ti

from taichi_capillary.grid import minimum_image_within
from taichi_capillary.particles.arrays import F32_3, F64_2, F64_3, I32_1, I32_2, I64_1
from taichi_capillary.particles.rng import STREAM_PLACEMENT, philox4x32, split_u64, uniform_open
from taichi_capillary.particles.walls import sample_packed

_TWO_PI = 6.283185307179586


@ti.func
def overlaps_any(position: F64_3, params: F32_3, e, first, last, x, y, radius, width,
                 height, periodic_x):
    """1 when a disc of ``radius`` at (x, y) overlaps particle j of env e for some j in
    [first, last) (minimum image), else 0."""
    found = 0
    for j in range(first, last):
        dx = minimum_image_within(position[e, j, 0] - x, width, periodic_x)
        dy = minimum_image_within(position[e, j, 1] - y, height, 1)
        reach = radius + params[e, j, 0]
        if dx * dx + dy * dy < reach * reach:
            found = 1
            break
    return found


@ti.kernel
def place_kernel(
    position: F64_3, orientation: F64_2, image: I32_2, y_unwrapped: F64_2, params: F32_3,
    env_mask: I32_1, seed: I64_1, reset_count: I64_1, failures: I32_1, grid: F32_3,
    neighbour_count: I32_2, cache_valid: I32_1, n_robots: ti.i32, width: ti.f64,
    height: ti.f64, inv_dx: ti.f32,
    periodic_x: ti.i32, has_walls: ti.i32, robot_y_min: ti.f64, robot_y_max: ti.f64,
    max_attempts: ti.i32, block: ti.template(), spread: ti.template(), first_fixed: ti.i32,
):
    """Overlap-free random placement (rejection sampling) of the selected environments.

    A candidate is accepted when its centre is at least its radius from the wall and at least
    a_i + a_j from every particle placed before it. Robots (particles < n_robots) are drawn in
    y in [robot_y_min, robot_y_max]; RBCs anywhere. Orientations are uniform in [0, 2 pi).
    The draws are Philox words keyed by (seed, placement stream) with counter
    (attempt, reset count, particle, 0): an env's start depends on its seed, not its index.
    ``failures[e]`` counts particles that found no spot. ``block``, ``spread``: as in
    ``advance_kernel``. Particles ``>= first_fixed`` (n: none) keep the positions the caller
    wrote (the blockages' fixed start) and the others are placed clear of them too.
    """
    ti.loop_config(block_dim=block, block_dim_adaptive=False)
    for task in range(position.shape[0] * spread):
        e = task // spread
        if task % spread == 0 and env_mask[e] != 0:
            n = position.shape[1]
            key0, key1 = split_u64(seed[e])
            key1 = key1 ^ ti.u32(STREAM_PLACEMENT)
            episode, _ = split_u64(reset_count[e])
            missing = 0
            for i in range(first_fixed):
                radius = params[e, i, 0]
                y_low = ti.cast(0.0, ti.f64)
                y_span = height
                if i < n_robots:
                    y_low = robot_y_min
                    y_span = robot_y_max - robot_y_min
                placed = 0
                attempt = 0
                while placed == 0 and attempt < max_attempts:
                    w0, w1, w2, w3 = philox4x32(attempt, episode, i, 0, key0, key1)
                    x = width * ti.cast(uniform_open(w0), ti.f64)
                    y = y_low + y_span * ti.cast(uniform_open(w1), ti.f64)
                    if y >= height:
                        y -= height
                    ok = 1
                    if has_walls != 0:
                        d, ux, uy = sample_packed(grid, ti.cast(x, ti.f32), ti.cast(y, ti.f32),
                                                  inv_dx, periodic_x)
                        if d < radius:
                            ok = 0
                    if ok != 0:
                        ok = 1 - overlaps_any(position, params, e, 0, i, x, y, radius, width,
                                              height, periodic_x)
                    if ok != 0:
                        ok = 1 - overlaps_any(position, params, e, first_fixed, n, x, y, radius,
                                              width, height, periodic_x)
                    if ok != 0:
                        position[e, i, 0] = x
                        position[e, i, 1] = y
                        orientation[e, i] = _TWO_PI * ti.cast(uniform_open(w2), ti.f64)
                        placed = 1
                    attempt += 1
                if placed == 0:
                    missing += 1
                    position[e, i, 0] = -1.0e6  # parked far outside: reported as a failure
                    position[e, i, 1] = 0.0
                image[e, i] = 0
                y_unwrapped[e, i] = position[e, i, 1]
            for i in range(first_fixed, n):
                image[e, i] = 0
                y_unwrapped[e, i] = position[e, i, 1]
            failures[e] = missing
            reset_count[e] += 1
            neighbour_count[e, 0] = -1  # the Verlet list must be rebuilt
            cache_valid[e] = 0  # and the wall / flow lookups refreshed
