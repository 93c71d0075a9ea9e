"""Taichi functions (per cell physics) and thin kernels for the sparse D2Q9 TRT solver.

Populations are stored shifted, ``f_q - w_q`` (the rest state is all zeros), flat as
``f[q * n_cells + n]``; what is stored is the post-collision state. One update of cell n:

1. pull: gather the nine incoming populations through ``source`` (periodic wrap and half-way
   bounce-back are in the table, so there is no branch and no modulo);
2. moments with Guo's half-force shift and semi-implicit linear friction,
   u = (m + F_ext/2) / (rho (1 + k/2)), F = F_ext - k rho u;
3. TRT collision (symmetric rate omega_plus, antisymmetric omega_minus) with the Guo source
   split into its symmetric and antisymmetric parts.

Constants are built from integers (exact in either precision): a Python float literal in a
kernel is a 32-bit constant unless it is exactly representable.
"""

# No "from __future__ import annotations": Taichi reads the annotations as objects.

import taichi as ti

from lbm.lattice import (
    OPPOSITE,
    PAIRS,
    VELOCITY_X,
    VELOCITY_Y,
    WEIGHT_DENOMINATOR,
    WEIGHT_NUMERATOR,
)

populations_array = ti.types.ndarray(ndim=1)
table_array = ti.types.ndarray(dtype=ti.i32, ndim=2)


@ti.func
def weight(q: ti.template(), real: ti.template()):
    """w_q in precision ``real`` (q is a compile-time index)."""
    return ti.cast(WEIGHT_NUMERATOR[q], real) / WEIGHT_DENOMINATOR


@ti.func
def gather(f_in: ti.template(), source: ti.template(), n: ti.i32, n_cells: ti.i32,
           real: ti.template()):
    """Pull streaming: the nine populations arriving at cell n."""
    f = ti.Vector.zero(real, 9)
    f[0] = ti.cast(f_in[n], real)
    for q in ti.static(range(1, 9)):
        f[q] = ti.cast(f_in[source[q, n]], real)
    return f


@ti.func
def moments(f, force_x, force_y, friction, real: ti.template()):
    """Density deviation, density, velocity (half-force shifted) and total force of one cell."""
    delta_rho = f[0] + (f[1] + f[2] + f[3] + f[4]) + (f[5] + f[6] + f[7] + f[8])
    momentum_x = (f[1] + f[5] + f[8]) - (f[3] + f[6] + f[7])
    momentum_y = (f[2] + f[5] + f[6]) - (f[4] + f[7] + f[8])
    rho = 1 + delta_rho
    inverse = 1 / (rho * (1 + friction / 2))
    ux = (momentum_x + force_x / 2) * inverse
    uy = (momentum_y + force_y / 2) * inverse
    total_x = force_x - friction * rho * ux
    total_y = force_y - friction * rho * uy
    return delta_rho, rho, ux, uy, total_x, total_y


@ti.func
def project(cx: ti.template(), cy: ti.template(), x, y):
    """(cx, cy) . (x, y) for a lattice direction, with zero components dropped at compile time."""
    result = x * 0
    if ti.static(cx != 0 and cy != 0):
        result = cx * x + cy * y
    elif ti.static(cx != 0):
        result = cx * x
    else:
        result = cy * y
    return result


@ti.func
def collide(f, delta_rho, rho, ux, uy, total_x, total_y, omega_plus, omega_minus,
            real: ti.template()):
    """TRT collision with the Guo source on shifted populations; returns the post-collision set.

    With f+- = (f_q +- f_qbar)/2 and keep+- = 1 - omega+-/2, a pair changes by
    dP = keep+ S+ - omega+ (f+ - eq+) and dM = keep- S- - omega- (f- - eq-), where
    eq+ = w (drho + rho (4.5 cu^2 - 1.5 u^2)), eq- = 3 w rho cu, S+ = w (9 cu cF - 3 u.F) and
    S- = 3 w cF. The terms shared by all directions are gathered once per cell.
    """
    out = ti.Vector.zero(real, 9)
    keep_plus = 1 - omega_plus / 2
    keep_minus = 1 - omega_minus / 2
    half_omega_plus = omega_plus / 2
    half_omega_minus = omega_minus / 2
    # omega+ (drho - 1.5 rho u^2) - 3 keep+ u.F: the direction-independent part of dP / w
    shared = (omega_plus * (delta_rho - 1.5 * rho * (ux * ux + uy * uy))
              - 3 * keep_plus * (ux * total_x + uy * total_y))
    force_factor = 9 * keep_plus
    inertia_factor = 4.5 * omega_plus * rho
    odd_velocity_factor = omega_minus * rho
    out[0] = f[0] - omega_plus * f[0] + weight(0, real) * shared
    for q in ti.static(PAIRS):
        o = ti.static(OPPOSITE[q])
        w = weight(q, real)
        cu = project(ti.static(VELOCITY_X[q]), ti.static(VELOCITY_Y[q]), ux, uy)
        cf = project(ti.static(VELOCITY_X[q]), ti.static(VELOCITY_Y[q]), total_x, total_y)
        change_plus = (w * (cu * (force_factor * cf + inertia_factor * cu) + shared)
                       - half_omega_plus * (f[q] + f[o]))
        change_minus = (3 * w * (keep_minus * cf + odd_velocity_factor * cu)
                        - half_omega_minus * (f[q] - f[o]))
        out[q] = f[q] + change_plus + change_minus
        out[o] = f[o] + change_plus - change_minus
    return out


@ti.func
def update_cell(f_in: ti.template(), f_out: ti.template(), source: ti.template(), n: ti.i32,
                n_cells: ti.i32, force_x, force_y, friction, omega_plus, omega_minus,
                real: ti.template()):
    """Stream into cell n, collide, store the post-collision populations in ``f_out``."""
    f = gather(f_in, source, n, n_cells, real)
    delta_rho, rho, ux, uy, total_x, total_y = moments(f, force_x, force_y, friction, real)
    post = collide(f, delta_rho, rho, ux, uy, total_x, total_y, omega_plus, omega_minus, real)
    for q in ti.static(range(9)):
        f_out[q * n_cells + n] = post[q]


@ti.kernel
def stream_collide(f_in: populations_array, f_out: populations_array, source: table_array,
                   force_x: ti.f64, force_y: ti.f64, friction: ti.f64, omega_plus: ti.f64,
                   omega_minus: ti.f64, real: ti.template()):
    """One time step, ``f_in`` -> ``f_out``."""
    n_cells = source.shape[1]
    fx, fy, k = ti.cast(force_x, real), ti.cast(force_y, real), ti.cast(friction, real)
    wp, wm = ti.cast(omega_plus, real), ti.cast(omega_minus, real)
    for n in range(n_cells):
        update_cell(f_in, f_out, source, n, n_cells, fx, fy, k, wp, wm, real)


@ti.kernel
def stream_collide_twice(f_a: populations_array, f_b: populations_array, source: table_array,
                         force_x: ti.f64, force_y: ti.f64, friction: ti.f64, omega_plus: ti.f64,
                         omega_minus: ti.f64, real: ti.template()):
    """Two time steps in one launch, ``f_a`` -> ``f_b`` -> ``f_a`` (two parallel loops in order)."""
    n_cells = source.shape[1]
    fx, fy, k = ti.cast(force_x, real), ti.cast(force_y, real), ti.cast(friction, real)
    wp, wm = ti.cast(omega_plus, real), ti.cast(omega_minus, real)
    for n in range(n_cells):
        update_cell(f_a, f_b, source, n, n_cells, fx, fy, k, wp, wm, real)
    for n in range(n_cells):
        update_cell(f_b, f_a, source, n, n_cells, fx, fy, k, wp, wm, real)


@ti.kernel
def macroscopic(f_in: populations_array, source: table_array, density: ti.types.ndarray(ndim=1),
                velocity: ti.types.ndarray(ndim=2), force_x: ti.f64, force_y: ti.f64,
                friction: ti.f64, real: ti.template()):
    """Density and velocity [n, 2] of the state about to collide (stream ``f_in``, no write)."""
    n_cells = source.shape[1]
    fx, fy, k = ti.cast(force_x, real), ti.cast(force_y, real), ti.cast(friction, real)
    for n in range(n_cells):
        f = gather(f_in, source, n, n_cells, real)
        _, rho, ux, uy, _, _ = moments(f, fx, fy, k, real)
        density[n] = rho
        velocity[n, 0] = ux
        velocity[n, 1] = uy
