"""Verlet lists and the pair forces gathered from them, for both engine layouts.

A particle's list holds every j != i within a_i + a_j + skin (two blockages: their bond cutoff
+ skin) in ascending j, and is rebuilt when some particle of the env has moved more than
skin / 2 since the last build. The pair forces of particle i are a pure gather over its list
(all j when the list overflowed its capacity), in ascending j: the sum visits i's partners
within the cutoff in the same order whatever the list holds beyond them, so the result does not
depend on when the list was built (with Taichi's default fast math the compiler may still
contract the sum differently for lists of different lengths, so runs with another skin or
capacity agree to ~1e-7 µm, and bit for bit with ``fast_math=False``:
tests/test_particles_neighbours.py). The same gather sums the stiffness of i's contacts for
the sub-step rule (``kernels.substep_count``), and a sub-stepping particle gathers again at
each sub-step's position (:func:`gather_pair_force_at`) from partners held at the step's start.

The per-pair and per-particle pieces are shared by the two layouts, so both test and sum the
same expressions: :func:`in_list_reach` (one pair, by both list builders),
:func:`gather_pair_force` (one particle: looped over i by :func:`accumulate_pair_forces` in the
environment layout, one thread's share in ``parallel``) and :func:`displacement_sq`. The
environment layout (``kernels.advance_environment``) builds an env's lists in one loop
(:func:`build_neighbour_list`: each pair tested once, entered in both lists); the particle
layout (``parallel``) has each particle build its own (:func:`build_own_list`: each pair tested
twice, as (min, max) both times, so the lists are equal).
"""

import taichi as ti

from taichi_capillary.grid import minimum_image_within
from taichi_capillary.particles.arrays import F32_3, F64_3, I32_2, I32_3
from taichi_capillary.particles.forces import (
    SIGMA_OVER_CUTOFF,
    bond_force,
    pair_force,
    wca_stiffness,
)


@ti.func
def displacement_sq(e, i, x, y, reference: F64_3, width, height, periodic_x):
    """Squared minimum-image displacement (µm^2) of particle i of env e, now at (x, y), from its
    position at the last list build."""
    dx = minimum_image_within(x - reference[e, i, 0], width, periodic_x)
    dy = minimum_image_within(y - reference[e, i, 1], height, 1)
    return dx * dx + dy * dy


@ti.func
def in_list_reach(x_lo, y_lo, a_lo, x_hi, y_hi, a_hi, lo, skin, width, height, periodic_x,
                  bonds: ti.template(), first_bonded, bond_cutoff_sigma):
    """Whether particles lo < hi (at (x, y), radius a) enter each other's Verlet lists: their
    separation r_hi - r_lo (minimum image) is below (a_lo + skin) + a_hi, or for two blockages
    (``bonds`` compile-time, lo >= ``first_bonded``) below their bond cutoff + skin. No memory
    access; both layouts test a pair in this order, so their lists are equal."""
    dx = minimum_image_within(x_hi - x_lo, width, periodic_x)
    dy = minimum_image_within(y_hi - y_lo, height, 1)
    reach = a_lo + skin + a_hi
    if ti.static(bonds):
        if lo >= first_bonded:  # and hi > lo: a blockage pair
            reach = bond_cutoff_sigma * SIGMA_OVER_CUTOFF * (a_lo + a_hi) + skin
    return dx * dx + dy * dy < reach * reach


@ti.func
def build_neighbour_list(e, position: F64_3, params: F32_3, neighbours: I32_3,
                         neighbour_count: I32_2, reference: F64_3, skin, width, height,
                         periodic_x, counts: ti.template(), bonds: ti.template(), first_bonded,
                         bond_cutoff_sigma):
    """Verlet lists of environment ``e`` (the environment layout): for each i, every j != i
    within list reach (:func:`in_list_reach`), in ascending j.

    Each pair is tested once (j > i) and entered in both lists; with i ascending outside and j
    ascending inside, every list comes out sorted. ``counts`` is a thread-local buffer of at
    least N entries. Returns the number of particles whose list overflowed (their count exceeds
    the capacity; the pair loop then scans all j for them).
    """
    n = position.shape[1]
    capacity = neighbours.shape[2]
    for i in range(n):
        counts[i] = 0
    for i in range(n):
        xi = position[e, i, 0]
        yi = position[e, i, 1]
        ai = params[e, i, 0]
        for j in range(i + 1, n):
            if in_list_reach(xi, yi, ai, position[e, j, 0], position[e, j, 1], params[e, j, 0],
                             i, skin, width, height, periodic_x, bonds, first_bonded,
                             bond_cutoff_sigma):
                slot_i = counts[i]
                slot_j = counts[j]
                if slot_i < capacity:
                    neighbours[e, i, slot_i] = j
                if slot_j < capacity:
                    neighbours[e, j, slot_j] = i
                counts[i] = slot_i + 1
                counts[j] = slot_j + 1
    overflows = 0
    for i in range(n):
        neighbour_count[e, i] = counts[i]
        if counts[i] > capacity:
            overflows += 1
        reference[e, i, 0] = position[e, i, 0]
        reference[e, i, 1] = position[e, i, 1]
    return overflows


@ti.func
def build_own_list(e, i, position: F64_3, params: F32_3, neighbours: I32_3,
                   neighbour_count: I32_2, reference: F64_3, skin, width, height, periodic_x,
                   bonds: ti.template(), first_bonded, bond_cutoff_sigma):
    """Particle i's Verlet list (the particle layout): every j != i within list reach, in
    ascending j; returns 1 when the list overflowed the capacity.

    Each pair is tested as (lo, hi) = (min(i, j), max(i, j)) by :func:`in_list_reach`, as
    :func:`build_neighbour_list` tests it, so i's list holds the same entries in the same order
    in both layouts. Writes i's own list, count and reference position only; reads the
    positions of its env.
    """
    n = position.shape[1]
    capacity = neighbours.shape[2]
    count = 0
    for j in range(n):
        if j != i:
            lo = ti.min(i, j)
            hi = ti.max(i, j)
            if in_list_reach(position[e, lo, 0], position[e, lo, 1], params[e, lo, 0],
                             position[e, hi, 0], position[e, hi, 1], params[e, hi, 0], lo,
                             skin, width, height, periodic_x, bonds, first_bonded,
                             bond_cutoff_sigma):
                if count < capacity:
                    neighbours[e, i, count] = j
                count += 1
    neighbour_count[e, i] = count
    reference[e, i, 0] = position[e, i, 0]
    reference[e, i, 1] = position[e, i, 1]
    return ti.select(count > capacity, 1, 0)


@ti.func
def max_displacement_sq(e, position: F64_3, reference: F64_3, width, height, periodic_x):
    """Largest squared displacement of a particle of env ``e`` since the last list build."""
    largest = ti.cast(0.0, ti.f64)
    for i in range(position.shape[1]):
        largest = ti.max(largest, displacement_sq(e, i, position[e, i, 0], position[e, i, 1],
                                                  reference, width, height, periodic_x))
    return largest


@ti.func
def moved_past_skin(e, i, x, y, reference: F64_3, skin, width, height, periodic_x):
    """1 when particle i, now at (x, y), is farther than skin / 2 from its position at the last
    list build (4 d^2 > skin^2: the environment layout's test of its largest d^2)."""
    moved_sq = displacement_sq(e, i, x, y, reference, width, height, periodic_x)
    return ti.select(4.0 * moved_sq > skin * skin, 1, 0)


@ti.func
def pair_reach(i, j, params: F32_3, e, n_robots, swim_step, margin):
    """How far particles i and j may approach each other during a step (µm): ``margin``
    thermal steps of each (sqrt(2 D_t dt), ``params[e, k, 2]``) plus the swim step of each
    robot (k < ``n_robots``), whatever its action. The sub-step rule evaluates their
    contact's stiffness that much closer (``kernels.substep_count``)."""
    swim_i = ti.select(i < n_robots, swim_step, 0.0)
    swim_j = ti.select(j < n_robots, swim_step, 0.0)
    return margin * (params[e, i, 2] + params[e, j, 2]) + swim_i + swim_j


@ti.func
def gather_pair_force_at(e, i, xi, yi, position: F64_3, params: F32_3, neighbours: I32_3,
                         neighbour_count: I32_2, width, height, periodic_x, epsilon,
                         extrapolation, bonds: ti.template(), first_bonded, bond_cutoff_sigma,
                         bond_epsilon, n_robots, swim_step, margin):
    """The pair force (f_x, f_y) on particle i of env e at (xi, yi), its partners where
    ``position`` holds them: WCA over its list in ascending j (all j when the list overflowed
    its capacity); with ``bonds`` (compile-time), pairs of particles >= ``first_bonded`` (the
    blockages) take the Lennard-Jones bond instead. Also returns, for the sub-step rule, the
    summed stiffness V''(r - reach) (kT/µm², ``forces.wca_stiffness``; ``pair_reach``) of its
    WCA contacts (r < cutoff: the pairs every list holds, so the sum does not depend on when
    the list was built either; bonds not counted)."""
    n = position.shape[1]
    capacity = neighbours.shape[2]
    ai = params[e, i, 0]
    fxi = 0.0
    fyi = 0.0
    stiffness = 0.0
    count = neighbour_count[e, i]
    scan_all = count > capacity
    stop = ti.select(scan_all, n, count)
    for k in range(stop):
        j = k
        if not scan_all:
            j = neighbours[e, i, k]
        dx = ti.cast(minimum_image_within(position[e, j, 0] - xi, width, periodic_x), ti.f32)
        dy = ti.cast(minimum_image_within(position[e, j, 1] - yi, height, 1), ti.f32)
        cutoff = ai + params[e, j, 0]
        r2 = dx * dx + dy * dy
        contact = j != i and r2 < cutoff * cutoff
        if ti.static(bonds):
            if i >= first_bonded and j >= first_bonded:
                contact = False
                if j != i:
                    fx, fy = bond_force(dx, dy, cutoff, bond_cutoff_sigma, bond_epsilon,
                                        extrapolation)
                    fxi += fx
                    fyi += fy
        if contact:
            fx, fy = pair_force(dx, dy, cutoff, epsilon, extrapolation)
            fxi += fx
            fyi += fy
            reach = pair_reach(i, j, params, e, n_robots, swim_step, margin)
            stiffness += wca_stiffness(ti.sqrt(r2) - reach, cutoff, epsilon, extrapolation)
    return fxi, fyi, stiffness


@ti.func
def gather_pair_force(e, i, position: F64_3, params: F32_3, neighbours: I32_3,
                      neighbour_count: I32_2, width, height, periodic_x, epsilon, extrapolation,
                      bonds: ti.template(), first_bonded, bond_cutoff_sigma, bond_epsilon,
                      n_robots, swim_step, margin):
    """:func:`gather_pair_force_at` particle i's own position in ``position``: (f_x, f_y,
    stiffness)."""
    return gather_pair_force_at(e, i, position[e, i, 0], position[e, i, 1], position, params,
                                neighbours, neighbour_count, width, height, periodic_x,
                                epsilon, extrapolation, bonds, first_bonded, bond_cutoff_sigma,
                                bond_epsilon, n_robots, swim_step, margin)


@ti.func
def accumulate_pair_forces(e, position: F64_3, params: F32_3, neighbours: I32_3,
                           neighbour_count: I32_2, force: ti.template(),
                           stiffness: ti.template(), width, height, periodic_x, epsilon,
                           extrapolation, bonds: ti.template(), first_bonded, bond_cutoff_sigma,
                           bond_epsilon, n_robots, swim_step, margin):
    """The pair forces of env ``e`` (the environment layout) into the local buffer ``force``
    (x, y per particle) and their stiffness into ``stiffness``: :func:`gather_pair_force` for
    each i. Pure gather (no scatter); each particle's force is stored once (the kernels avoid
    interleaving stores with loads, which would make every later array access reload its
    address)."""
    for i in range(position.shape[1]):
        fx, fy, k = gather_pair_force(e, i, position, params, neighbours, neighbour_count,
                                      width, height, periodic_x, epsilon, extrapolation, bonds,
                                      first_bonded, bond_cutoff_sigma, bond_epsilon, n_robots,
                                      swim_step, margin)
        force[2 * i] = fx
        force[2 * i + 1] = fy
        stiffness[i] = k
