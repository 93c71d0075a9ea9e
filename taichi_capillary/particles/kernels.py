"""Taichi kernels of the particle engine: env-parallel loops over the per-particle physics.

Layout (chosen by measurement, see ``benchmarks/particles.py`` and the notes' particle-parallel
numbers): the outermost loop runs over environments in parallel and each environment's thread
integrates all of its particles for all ``n_steps`` in order. One launch per ``advance`` (a
per-step launch costs 0.1-0.2 ms here, a fifth of a 64-env step); no atomics; the work of an
environment never depends on the thread that runs it, so results are bit-identical for any
thread count. With thousands of environments the same layout fills a GPU. On the CPU each
environment spans 512 loop iterations (``runtime.env_loop_spread``), one task of Taichi's thread
pool, or all environments would run on one thread.

Per step and environment, four short loops: (1) WCA pair forces gathered from a Verlet list
(``neighbours``: all j != i within cutoff + skin, ascending j, so the summation order is the
same whatever the skin or the list's age); (2) the update: pair + cached wall force, swim force /
turning from the action, displacement cap, flow advection, the Philox noise drawn inline
(``particle_noise``), periodic wrap with an image counter for the unwrapped y; (3) the grid
lookup (signed distance, flow) at the new positions into a thread-local buffer, a short loop of
independent loads that the CPU overlaps across particles; (4) for the particles within reach of
a wall the fused lookup (distance, normal, flow, wall force) and the push-back when needed
(``look_up_and_push_back``), the results cached for the next step. Short loops over
thread-local buffers let the CPU overlap independent particles; one long loop body was
latency-bound (1.8x slower). Splitting the grid reads out of the last loop and drawing the noise
inline instead of through a buffer measured 1.16-1.18x (benchmarks/particles.py --baseline).
Placement at a reset is ``placement.place_kernel``.

All state arrays are ``[env, particle, ...]`` torch tensors passed as ndarrays (zero copy).
Positions and orientations are float64 (a float32 coordinate near 100 µm rounds every 0.6 nm
flow increment by up to 0.6 %, a systematic drift error); forces, noise and grids are float32.
Particle parameters ``[E, N, 4]``: (radius µm, D_t dt in µm^2/kT (displacement per kT/µm of force),
sqrt(2 D_t dt) µm, sqrt(2 D_r dt) rad). Environment parameters ``[E, 4]``: (swim step v dt µm,
turn step omega dt rad, flow step flow_scale v dt µm, unused). Counters ``[E, 4]`` int64:
(displacement caps, wall push-backs, neighbour-list builds, neighbour-list overflows).

The per-particle @ti.funcs here and in ``neighbours`` (noise, update, pair-force gather, list
reach test, wall lookup and push-back) are shared with the particle-parallel layout
(``parallel``), which runs them one thread per particle; sharing them left this layout's
results bit-identical and its speed unchanged (measured against the copies they replaced).
"""


import taichi as ti

from taichi_capillary.grid import minimum_image_within
from taichi_capillary.particles.arrays import (
    F32_2,
    F32_3,
    F64_2,
    F64_3,
    I32_1,
    I32_2,
    I32_3,
    I64_1,
    I64_2,
)
from taichi_capillary.particles.forces import wall_force_magnitude
from taichi_capillary.particles.neighbours import (
    accumulate_pair_forces,
    build_neighbour_list,
    displacement_sq,
    max_displacement_sq,
)
from taichi_capillary.particles.placement import place_kernel  # noqa: F401  (engine.py)
from taichi_capillary.particles.rng import (
    normal_pair,
    philox4x32,
    split_u64,
)
from taichi_capillary.particles.walls import (
    FAR_FROM_WALL_UM,
    sample_packed,
    sample_scalar,
    sample_wall_and_flow_within,
)

COUNTER_CAPS = 0
COUNTER_PUSHBACKS = 1
COUNTER_LIST_BUILDS = 2
COUNTER_LIST_OVERFLOWS = 3
N_COUNTERS = 4



@ti.func
def wrap(value, period):
    """Wrap into [0, period); returns (wrapped value, image shift in periods: -1, 0, +1)."""
    wrapped = value
    shift = 0
    if wrapped >= period:
        wrapped -= period
        shift = 1
    elif wrapped < 0.0:
        wrapped += period
        shift = -1
        if wrapped >= period:  # a tiny negative value rounds up to the period itself
            wrapped = 0.0
    return wrapped, shift


@ti.func
def wall_and_flow_at(x, y, radius, grid: F32_3, normal: F32_3, inv_dx, periodic_x, has_walls,
                     epsilon, extrapolation):
    """Signed distance d, normal (n_x, n_y), wall force (f_x, f_y) and flow (u_x, u_y) at (x, y)
    for a particle of the given radius: ``(d, n_x, n_y, f_x, f_y, u_x, u_y)``.

    The normal is looked up only within reach of the wall force (d < radius; the push-back
    threshold is a fraction of it) and is (0, 0) elsewhere, where nothing uses it.
    """
    reach = ti.select(has_walls != 0, radius, -FAR_FROM_WALL_UM)
    d, nx, ny, ux, uy = sample_wall_and_flow_within(grid, normal, ti.cast(x, ti.f32),
                                                    ti.cast(y, ti.f32), inv_dx, periodic_x,
                                                    reach)
    fx = 0.0
    fy = 0.0
    if d < reach:
        push = wall_force_magnitude(d, radius, epsilon, extrapolation)
        fx = push * nx
        fy = push * ny
    return d, nx, ny, fx, fy, ux, uy


@ti.func
def look_up_and_push_back(x, y, radius, d, ux, uy, grid: F32_3, normal: F32_3, inv_dx, height,
                          periodic_x, has_walls, epsilon, extrapolation, pushback_fraction):
    """A particle of ``radius`` just moved to (x, y), where the packed grid gave distance d and
    flow (u_x, u_y): within reach of a wall (d < radius) the full lookup, and below the
    push-back threshold (d < ``pushback_fraction`` radius) the fallback, the centre moved back
    out along the normal (y wrapped) and looked up again. Returns ``(x, y, crossed, pushed,
    f_x, f_y, u_x, u_y)``: the position, its image shift in y, 1 when pushed back, and the wall
    force and flow there (cached for the next step). No memory access beyond the grids; both
    layouts run it per particle after the update."""
    nx = 0.0
    ny = 0.0
    fx = 0.0
    fy = 0.0
    crossed = 0
    pushed = 0
    if has_walls != 0 and d < radius:  # within reach of the wall: the full lookup
        d, nx, ny, fx, fy, ux, uy = wall_and_flow_at(x, y, radius, grid, normal, inv_dx,
                                                     periodic_x, has_walls, epsilon,
                                                     extrapolation)
    if has_walls != 0 and d < pushback_fraction * radius:
        out = pushback_fraction * radius - d
        x += out * nx
        y += out * ny
        y, crossed = wrap(y, height)
        d, nx, ny, fx, fy, ux, uy = wall_and_flow_at(x, y, radius, grid, normal, inv_dx,
                                                     periodic_x, has_walls, epsilon,
                                                     extrapolation)
        pushed = 1
    return x, y, crossed, pushed, fx, fy, ux, uy


@ti.func
def refresh_lookup(e, i, grid: F32_3, normal: F32_3, position: F64_3, params: F32_3,
                   lookup: F32_3, inv_dx, periodic_x, has_grid, has_walls, epsilon,
                   extrapolation):
    """``lookup[e, i]`` = (wall force x, y; flow u_x, u_y) at the particle's current position
    (zeros without a grid: the open box)."""
    if has_grid != 0:
        d, nx, ny, fx, fy, ux, uy = wall_and_flow_at(
            position[e, i, 0], position[e, i, 1], params[e, i, 0], grid, normal, inv_dx,
            periodic_x, has_walls, epsilon, extrapolation)
        lookup[e, i, 0] = fx
        lookup[e, i, 1] = fy
        lookup[e, i, 2] = ux
        lookup[e, i, 3] = uy
    else:
        for c in ti.static(range(4)):
            lookup[e, i, c] = 0.0


@ti.func
def particle_noise(i, n_single, step_lo, step_hi, key0, key1):
    """The standard normals (x, y, theta) of particle ``i`` of an env at one step.

    Particles ``i < n_single`` (the robots, or all when passive rotation is on) take one Philox
    call each: counter (step, i, 0) under the env's own seed as key (so an env's noise does not
    depend on its index in the batch), words 0-1 -> (x, y), words 2-3 -> theta. The passive
    particles need two normals only, so one call serves the pair of ranks 2k, 2k+1 (rank =
    i - n_single): counter (step, 2^31 | k, 0), words 0-1 for the even rank, 2-3 for the odd
    (both compute the call; theta is then unused). ``reference.reference_noise`` is the twin.
    """
    counter = ti.cast(i, ti.u32)
    rank = i - n_single
    if i >= n_single:
        counter = ti.u32(0x80000000) | ti.cast(rank >> 1, ti.u32)
    w0, w1, w2, w3 = philox4x32(step_lo, step_hi, counter, 0, key0, key1)
    odd = i >= n_single and (rank & 1) == 1
    gx, gy = normal_pair(ti.select(odd, w2, w0), ti.select(odd, w3, w1))
    g_theta, g_unused = normal_pair(w2, w3)
    return gx, gy, g_theta


@ti.func
def euler_maruyama_step(
    x, y, theta, radius, mobility_dt, noise_t, noise_r, force_x, force_y, flow_x, flow_y,
    is_robot, action, swim_step, turn_step, flow_step, rotate, cap_fraction, gx, gy, g_theta,
):
    """Per-particle physics of one step (no memory access).

    dr = mobility dt (F_pairs + F_wall) + [swim e(theta) dt] capped at cap_fraction * radius,
    + flow_step u(r) + sqrt(2 D_t dt) (gx, gy); dtheta = turn + sqrt(2 D_r dt) g_theta
    (only when ``rotate``). Returns (x, y, theta, capped) with x, y not yet wrapped.
    """
    step_x = mobility_dt * force_x
    step_y = mobility_dt * force_y
    turn = 0.0
    if is_robot:
        if action == 0:
            step_x += ti.cast(swim_step * ti.cos(theta), ti.f32)  # float64 trig: theta is
            step_y += ti.cast(swim_step * ti.sin(theta), ti.f32)  # not wrapped
        elif action == 1:
            turn = turn_step
        elif action == 2:
            turn = -turn_step
    cap = cap_fraction * radius
    size2 = step_x * step_x + step_y * step_y
    capped = 0
    if size2 > cap * cap:
        shrink = cap / ti.sqrt(size2)
        step_x *= shrink
        step_y *= shrink
        capped = 1
    new_x = x + step_x + flow_step * flow_x + noise_t * gx
    new_y = y + step_y + flow_step * flow_y + noise_t * gy
    new_theta = theta
    if rotate:
        new_theta = theta + turn + noise_r * g_theta
    return new_x, new_y, new_theta, capped



@ti.func
def tether_force(e, i, x, y, anchor: F64_3, tethered: I32_2, stiffness, reach, width, height,
                 periodic_x):
    """The tether of particle i of env e to ``anchor[e, i]``: (fx, fy) = -k (r - r0) in kT/µm
    (minimum image in y, and in x where ``periodic_x``) while ``tethered[e, i]`` and
    |r - r0| <= reach; a tether found stretched beyond reach breaks for good
    (``tethered[e, i]`` = 0) and gives no force.
    Shared by both layouts (``particles.forces.tether_force_numpy`` is its NumPy twin)."""
    fx = ti.cast(0.0, ti.f32)
    fy = ti.cast(0.0, ti.f32)
    if tethered[e, i] != 0:
        dx = ti.cast(minimum_image_within(x - anchor[e, i, 0], width, periodic_x), ti.f32)
        dy = ti.cast(minimum_image_within(y - anchor[e, i, 1], height, 1), ti.f32)
        if dx * dx + dy * dy > reach * reach:
            tethered[e, i] = 0
        else:
            fx = -stiffness * dx
            fy = -stiffness * dy
    return fx, fy


@ti.func
def move_particle(e, i, x, y, theta, params: F32_3, actions: I32_2, n_robots, n_single,
                  step_lo, step_hi, key0, key1, force_x, force_y, flow_x, flow_y, swim_step,
                  turn_step, flow_step, cap_fraction):
    """One step of particle ``i`` of env ``e`` from (x, y, theta): its action (robots), its
    noise and the Euler-Maruyama update under the total force and the flow; returns
    (x, y, theta, capped) unwrapped. Shared by both layouts."""
    action = 3
    if i < n_robots:
        action = actions[e, i]
    gx, gy, g_theta = particle_noise(i, n_single, step_lo, step_hi, key0, key1)
    return euler_maruyama_step(
        x, y, theta, params[e, i, 0], params[e, i, 1], params[e, i, 2], params[e, i, 3],
        force_x, force_y, flow_x, flow_y, i < n_robots, action, swim_step, turn_step,
        flow_step, i < n_single, cap_fraction, gx, gy, g_theta)


@ti.func
def advance_environment(
    e, position: F64_3, orientation: F64_2, image: I32_2, y_unwrapped: F64_2,
    params: F32_3, env_params: F32_2, actions: I32_2, seed: I64_1, step: I64_1,
    counters: I64_2, grid: F32_3, normal: F32_3, neighbours: I32_3, neighbour_count: I32_2,
    reference: F64_3, lookup: F32_3, cache_valid: I32_1,
    n_steps, n_robots, width, height, inv_dx, periodic_x, has_walls, has_grid, epsilon,
    extrapolation, cap_fraction, pushback_fraction, skin, rotate_passive,
    capacity: ti.template(), bonds: ti.template(), first_bonded, bond_cutoff_sigma, bond_epsilon,
    sense: ti.template(), field: F32_2, field_inv_dx, sensed: F32_2, tethers: ti.template(),
    anchor: F64_3, tethered: I32_2, tether_stiffness, tether_reach,
):
    """All ``n_steps`` steps of environment ``e`` (the body of ``advance_kernel``)."""
    n = position.shape[1]
    key0, key1 = split_u64(seed[e])
    first_step = step[e]
    swim_step = env_params[e, 0]
    turn_step = env_params[e, 1]
    flow_step = env_params[e, 2]
    if cache_valid[e] == 0:
        # after a reset or an external change of positions; otherwise the lookups carried
        # over from the last step are reused (recomputing them here could differ in the last
        # bit under fast math, and results must not depend on how steps are split)
        for i in range(n):
            refresh_lookup(e, i, grid, normal, position, params, lookup, inv_dx, periodic_x,
                           has_grid, has_walls, epsilon, extrapolation)
        cache_valid[e] = 1
    cached = ti.Vector.zero(ti.f32, 4 * capacity)
    counts = ti.Vector.zero(ti.i32, capacity)
    for i in range(n):
        for c in ti.static(range(4)):
            cached[4 * i + c] = lookup[e, i, c]
    if (neighbour_count[e, 0] < 0 or 4.0 * max_displacement_sq(
            e, position, reference, width, height, periodic_x) > skin * skin):
        counters[e, 3] += build_neighbour_list(e, position, params, neighbours,
                                               neighbour_count, reference, skin, width,
                                               height, periodic_x, counts, bonds,
                                               first_bonded, bond_cutoff_sigma)
        counters[e, 2] += 1
    caps = 0
    pushbacks = 0
    n_single = n_robots
    if rotate_passive != 0:
        n_single = n
    pair = ti.Vector.zero(ti.f32, 2 * capacity)
    sampled = ti.Vector.zero(ti.f32, 3 * capacity)
    for s in range(n_steps):
        step_lo, step_hi = split_u64(first_step + s)
        accumulate_pair_forces(e, position, params, neighbours, neighbour_count, pair,
                               width, height, periodic_x, epsilon, extrapolation, bonds,
                               first_bonded, bond_cutoff_sigma, bond_epsilon)
        for i in range(n):
            force_x = pair[2 * i] + cached[4 * i]
            force_y = pair[2 * i + 1] + cached[4 * i + 1]
            if ti.static(tethers):
                tx, ty = tether_force(e, i, position[e, i, 0], position[e, i, 1], anchor,
                                      tethered, tether_stiffness, tether_reach, width, height,
                                      periodic_x)
                force_x += tx
                force_y += ty
            x, y, theta, capped = move_particle(
                e, i, position[e, i, 0], position[e, i, 1], orientation[e, i], params, actions,
                n_robots, n_single, step_lo, step_hi, key0, key1, force_x, force_y,
                cached[4 * i + 2], cached[4 * i + 3], swim_step, turn_step, flow_step,
                cap_fraction)
            caps += capped
            y, crossed = wrap(y, height)
            if periodic_x != 0:
                x, crossed_x = wrap(x, width)
            position[e, i, 0] = x
            position[e, i, 1] = y
            orientation[e, i] = theta
            if crossed != 0:
                image[e, i] += crossed
        largest = ti.cast(0.0, ti.f64)
        if has_grid != 0:
            # a short loop of independent grid reads (distance and flow at the new positions):
            # the CPU overlaps many particles' loads here, which the long loop below cannot
            for i in range(n):
                d0, ux0, uy0 = sample_packed(grid, ti.cast(position[e, i, 0], ti.f32),
                                             ti.cast(position[e, i, 1], ti.f32), inv_dx,
                                             periodic_x)
                sampled[3 * i] = d0
                sampled[3 * i + 1] = ux0
                sampled[3 * i + 2] = uy0
        for i in range(n):
            x = position[e, i, 0]
            y = position[e, i, 1]
            if has_grid != 0:
                x, y, crossed, pushed, fx, fy, ux, uy = look_up_and_push_back(
                    x, y, params[e, i, 0], sampled[3 * i], sampled[3 * i + 1],
                    sampled[3 * i + 2], grid, normal, inv_dx, height, periodic_x, has_walls,
                    epsilon, extrapolation, pushback_fraction)
                if pushed != 0:  # the fallback moved the centre: store it, and count it
                    image[e, i] += crossed
                    position[e, i, 0] = x
                    position[e, i, 1] = y
                    pushbacks += 1
                cached[4 * i] = fx
                cached[4 * i + 1] = fy
                cached[4 * i + 2] = ux
                cached[4 * i + 3] = uy
            largest = ti.max(largest, displacement_sq(e, i, x, y, reference, width, height,
                                                      periodic_x))
        if 4.0 * largest > skin * skin:
            counters[e, 3] += build_neighbour_list(e, position, params, neighbours,
                                                   neighbour_count, reference, skin, width,
                                                   height, periodic_x, counts, bonds,
                                                   first_bonded, bond_cutoff_sigma)
            counters[e, 2] += 1
    for i in range(n):
        for c in ti.static(range(4)):
            lookup[e, i, c] = cached[4 * i + c]
    counters[e, 0] += caps
    counters[e, 1] += pushbacks
    step[e] = first_step + n_steps
    for i in range(n):
        y_unwrapped[e, i] = ti.cast(image[e, i], ti.f64) * height + position[e, i, 1]
    if ti.static(sense):
        for r in range(n_robots):  # as sample_robots_kernel, without a launch of its own
            sensed[e, r] = sample_scalar(field, ti.cast(position[e, r, 0], ti.f32),
                                         ti.cast(position[e, r, 1], ti.f32), field_inv_dx,
                                         periodic_x)


@ti.kernel
def advance_kernel(
    position: F64_3, orientation: F64_2, image: I32_2, y_unwrapped: F64_2,
    params: F32_3, env_params: F32_2, actions: I32_2, seed: I64_1, step: I64_1,
    counters: I64_2, grid: F32_3, normal: F32_3, neighbours: I32_3, neighbour_count: I32_2,
    reference: F64_3, anchor: F64_3, lookup: F32_3, cache_valid: I32_1,
    n_steps: ti.i32, n_robots: ti.i32, width: ti.f64, height: ti.f64, inv_dx: ti.f32,
    periodic_x: ti.i32, has_walls: ti.i32, has_grid: ti.i32, epsilon: ti.f32,
    extrapolation: ti.f32, cap_fraction: ti.f32, pushback_fraction: ti.f32, skin: ti.f32,
    rotate_passive: ti.i32, capacity: ti.template(), block: ti.template(),
    spread: ti.template(), bonds: ti.template(), first_bonded: ti.i32,
    bond_cutoff_sigma: ti.f32, bond_epsilon: ti.f32, sense: ti.template(), field: F32_2,
    field_inv_dx: ti.f32, sensed: F32_2, tethers: ti.template(), tethered: I32_2,
    tether_stiffness: ti.f32, tether_reach: ti.f32,
):
    """Advance every environment by ``n_steps`` Euler–Maruyama steps (one launch).

    ``capacity`` (compile-time) bounds the particles per env; ``block`` is the number of envs
    per thread block on a GPU (32). ``spread`` (compile-time) is the number of loop iterations
    per environment: Taichi's CPU backend hands a parallel loop to its threads in chunks of
    512 iterations (measured with 1.7.4; ``loop_config(block_dim=...)`` does not change it), so
    a loop over 64 environments ran on one thread; with ``spread`` = 512 on the CPU every chunk
    holds one environment (the other iterations do nothing). 1 on a GPU. Each step runs four
    short loops over the env's particles: noise, pair forces, the update, and the lookups at the new
    positions. Per-step intermediates (noise, forces, cached wall force and flow) live in
    thread-local buffers: short loops over local data let the CPU overlap independent
    particles, where one long loop body with global stores is latency-bound (measured 1.7x).
    The cached lookups are kept in ``lookup`` between calls, so results do not depend on how
    the steps are split into calls.
    ``bonds`` (compile-time) switches the blockage bonds on: pairs of particles >=
    ``first_bonded`` interact by the Lennard-Jones bond (cutoff ``bond_cutoff_sigma`` sigma,
    depth ``bond_epsilon`` kT); without blockages the kernel compiles exactly as before.
    ``sense`` (compile-time): afterwards sample the chemical ``field`` at the robots into
    ``sensed [E, n_robots]`` (what ``sample_robots_kernel`` computes), saving a launch per
    decision.
    ``tethers`` (compile-time) switches the tethers on (``tether_force``: particle i held to
    ``anchor[e, i]`` while ``tethered[e, i]``, stiffness ``tether_stiffness`` kT/µm², breaking
    beyond ``tether_reach`` µm); without them the kernel compiles exactly as before.
    """
    ti.loop_config(block_dim=block, block_dim_adaptive=False)
    for task in range(position.shape[0] * spread):
        if task % spread == 0:
            advance_environment(
                task // spread, position, orientation, image, y_unwrapped, params, env_params,
                actions, seed, step, counters, grid, normal, neighbours, neighbour_count,
                reference, lookup, cache_valid, n_steps, n_robots, width, height, inv_dx,
                periodic_x, has_walls, has_grid, epsilon, extrapolation, cap_fraction,
                pushback_fraction, skin, rotate_passive, capacity, bonds, first_bonded,
                bond_cutoff_sigma, bond_epsilon, sense, field, field_inv_dx, sensed, tethers,
                anchor, tethered, tether_stiffness, tether_reach)


@ti.kernel
def sample_robots_kernel(
    position: F64_3, field: F32_2, inv_dx: ti.f32, periodic_x: ti.i32, n_robots: ti.i32,
    out: F32_2,
):
    """``out[e, r]`` = the scalar grid ``field`` (bilinear) at the position of robot r of env e."""
    for e, r in ti.ndrange(position.shape[0], n_robots):
        out[e, r] = sample_scalar(field, ti.cast(position[e, r, 0], ti.f32),
                                  ti.cast(position[e, r, 1], ti.f32), inv_dx,
                                  periodic_x)
