"""Hydrodynamic forces on solids by momentum exchange on their boundary links.

Convention of this code (``lbm.reference.stream``, ``lbm.kernels.gather``): the stored state
is the post-collision populations f*(x, t) (shifted, f* - w). At the next step every cell
pulls f_i(x, t + 1) = f*_i(x - c_i, t); when x - c_i is solid (a mask-0 cell or outside the x
range) it gets the reflected f_i(x, t + 1) = f*_ibar(x, t) instead (half-way bounce-back). So
a population f*_i(x, t) that leaves the fluid cell x towards a solid cell x + c_i comes back
to x one step later as f_ibar(x, t + 1) = f*_i(x, t), carrying -c_i: the solid takes the
momentum c_i f*_i(x, t) - c_ibar f_ibar(x, t + 1) = 2 c_i f*_i(x, t) per step. The force on
a solid k (the momentum-exchange method for stationary half-way bounce-back: Ladd 1994,
J. Fluid Mech. 271, 285; Mei, Yu, Shyy & Luo 2002, Phys. Rev. E 65, 041203; Krueger et al.
2017, "The Lattice Boltzmann Method", Springer) is

    F_k = sum over links (x fluid, x + c_i in solid k) of 2 c_i f*_i(x, t),

with the post-collision populations of the state as stored (the SteadyFlow's ``populations``
or a lattice's ``populations_dense``). It is exact bookkeeping: the momentum the fluid loses
on the links in one step (test: ``momentum_budget``).

Corners: the total over all solids is the sum above whatever the assignment, but a diagonal
link whose solid cell x + c_i touches other solids at the vertex it passes (a plug meeting a
wall, two discs in contact) is shared ambiguously. ``corners="links"`` gives the whole link to
the solid of x + c_i (plain Ladd). ``corners="faces"`` (default) splits it onto the staircase
faces it passes: its x component goes to the solid across the x face of x (cell x + (c_ix, 0))
if that cell is solid, else to that of x + c_i; its y component likewise through (0, c_iy).
For a solid surrounded by fluid the two rules agree; for a plug sealing a channel of width W
the plain rule hands 1/(3W) of its pressure load to the walls (the two corner links of each
face: w_diag / (w_axis + 2 w_diag) / W each), the face rule none (test_lbm_momentum).

Gauge: by default the forces come from the shifted populations f* - w, i.e. they are the
forces of the pressure p - rho0 c_s^2 (rho0 = 1, c_s^2 = 1/3). The two differ by
sum 2 c_i w_i over a solid's links, zero for a solid surrounded by fluid; for a solid touching
another solid (a disc pressed on a wall or on a neighbour) the absolute value adds the
reference pressure 1/3 on its wetted surface only: a push onto the other solid of 1/3 per
cell of contact, ~10^2 times the whole pressure drop of the default bed (g ny = 2.3e-3), that
nothing in an incompressible flow balances. ``gauge=False`` gives the absolute value.

Units: lattice units, dx = dt = 1, rho0 = 1, in a 2-D lattice, i.e. a force per lattice unit
of depth: [rho0 dx^3 / dt^2] per unit depth (``force_to_physical`` converts given dx, dt and
the density; a Stokes flow scaled by a velocity instead: ``taichi_capillary.flow``).

Body force: the LB drives the flow by a body force on the fluid, not by a pressure drop, so
these are the forces of that model; ``BoundaryForces.pressure_driven`` adds the share of the
driving gradient that a real bed's pressure puts on each solid's volume (what the particles
of a pressure-driven bed feel; on the default bed g per disc cell, 0.15 kT/um per cell or
~4.4 kT/um per blockage particle at the unblocking flow scale and L_z = h, against the flow in the
LB picture).

Labels: an integer map [ny, nx] of the grid: 0 = fluid, k >= 1 = obstacle k, any negative
value = static wall (``WALL``); the outside of the x range is wall. ``label_discs`` builds it
from a base mask and discs with the rasteriser of ``lbm.obstacles.solid_discs``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lbm.lattice import VELOCITY_X, VELOCITY_Y, WEIGHTS
from lbm.obstacles import solid_discs

CORNER_RULES = ("faces", "links")
"""How ``boundary_forces`` assigns a diagonal link (see the module docstring)."""
TWO_STEP_NOTE = (
    "A pure 2-D flow (no depth friction) keeps an undamped oscillation of period two steps "
    "(the SteadyFlow's velocity is a two-step mean for that reason, its populations are one "
    "state): on a 48 x 20 channel with four discs it moved a disc's drag by 1e-7 and the "
    "momentum balance by 1.5e-6 of the body force from one step to the next. Pass the states "
    "after two consecutive steps, [2, 9, ny, nx], for the mean; with depth friction it is "
    "damped (1.6e-11).")
"""Why ``boundary_forces`` and ``fluid_force`` average over several states."""
WALL = -1
"""Label of the static walls (any negative label counts as wall)."""
FORCE_UNIT = ("lattice units per lattice unit of depth (rho0 = 1, dx = dt = 1): "
              "rho0 dx^3 / dt^2; gauge: pressure p - rho0/3")
"""What ``BoundaryForces`` holds (with gauge=True)."""


@dataclass(frozen=True)
class BoundaryForces:
    """Forces of the fluid on the solids of a label map, by momentum exchange (see module)."""

    obstacles: np.ndarray
    """float64 [K, 2]: (F_x, F_y) on obstacle k = 1..K (row k - 1)."""
    walls: np.ndarray
    """float64 [2]: on all static walls together (negative labels and outside the x range)."""
    links: np.ndarray
    """int64 [K]: fluid-solid links of each obstacle (0: the obstacle touches no fluid)."""
    cells: np.ndarray
    """int64 [K]: cells of each obstacle in the label map (its area in lattice units)."""
    gauge: bool = True
    """Whether the reference pressure rho0/3 was removed (see module)."""
    unit: str = FORCE_UNIT
    """Unit of the forces."""

    @property
    def total(self) -> np.ndarray:
        """[2]: on all solids (obstacles and walls)."""
        return self.obstacles.sum(axis=0) + self.walls

    def pressure_driven(self, force_lu: float, force_x_lu: float = 0.0) -> np.ndarray:
        """[K, 2]: the obstacle forces of the pressure-driven flow the body force stands for.

        The LB drives the flow by a uniform body force F = (force_x, -force_lu) per cell
        (``lbm.SolverConfig.force_lu``) in place of the mean pressure gradient of a real bed:
        the real pressure is p = p_LB - F.x, and its extra part pushes on a solid's volume as
        well (the divergence theorem on the closed surface: the integral of -(-F.x) n dS is
        F times the area). So F_real = F_LB + cells_k F: a disc in a still pocket feels no
        force (F_LB alone is its "buoyancy" in the body-force field, g per cell against the
        flow), and a plug sealing a vessel carries the drop over its own length as well as
        the fluid's. Use this for particles in a bed whose flow is driven by a pressure drop.
        """
        return self.obstacles + self.cells[:, None] * np.array([force_x_lu, -force_lu])


def _state_arrays(state: Any, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """(populations [T, 9, ny, nx], mask or None) from an array or a SteadyFlow-like object."""
    if hasattr(state, "populations"):
        if state.populations is None:
            raise ValueError("the flow carries no populations; solve it with "
                             "keep_populations=True (lbm.solve_steady / resolve_steady)")
        if mask is None:
            mask = getattr(state, "mask", None)
        state = state.populations
    populations = np.asarray(state, dtype=np.float64)
    if populations.ndim == 3:
        populations = populations[None]
    if populations.ndim != 4 or populations.shape[1] != 9:
        raise ValueError(f"populations must be [9, ny, nx] or [T, 9, ny, nx], got shape "
                         f"{populations.shape}")
    return populations, mask


def boundary_forces(state: Any, labels: np.ndarray, mask: np.ndarray | None = None,
                    n_obstacles: int | None = None, gauge: bool = True,
                    corners: str = "faces") -> BoundaryForces:
    """Momentum-exchange forces on every obstacle of ``labels`` and on the walls.

    Args:
        state: shifted post-collision populations [9, ny, nx] (as ``SteadyFlow.populations`` or
            ``BatchedLattice.populations_dense()[b]``), or an object with ``populations``
            (and ``mask``), e.g. a ``SteadyFlow`` solved with ``keep_populations=True``; or
            T states [T, 9, ny, nx], whose forces are averaged (see ``TWO_STEP_NOTE``).
        labels: int [ny, nx]: 0 fluid, k >= 1 obstacle k, negative wall (see module).
        mask: the mask the state was solved on (default: the state's own, if it has one); the
            fluid of ``labels`` (label 0) must be exactly its fluid.
        n_obstacles: K (default: the largest label); obstacles without cells get zero rows.
        gauge: remove the reference pressure rho0/3 (see module).
        corners: "faces" (default) or "links": who takes a diagonal link that meets two
            different solids at a corner (see module).

    Raises:
        ValueError: on shape mismatches, a label above ``n_obstacles``, or labels whose fluid
            differs from the mask's.
    """
    populations, mask = _state_arrays(state, mask)
    labels = np.asarray(labels)
    if labels.shape != populations.shape[2:]:
        raise ValueError(f"labels {labels.shape} and populations {populations.shape} must be "
                         "[ny, nx] and [9, ny, nx] of one grid")
    if not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"labels must be integers, got {labels.dtype}")
    fluid = labels == 0
    if mask is not None and not np.array_equal(fluid, np.asarray(mask) != 0):
        raise ValueError("the fluid of the label map (label 0) differs from the flow's mask; "
                         "build the labels from the same obstacles (label_discs)")
    top = int(labels.max(initial=0))
    count = top if n_obstacles is None else int(n_obstacles)
    if count < top:
        raise ValueError(f"labels go up to {top}, above n_obstacles = {count}")
    if corners not in CORNER_RULES:
        raise ValueError(f"corners must be one of {CORNER_RULES}, got {corners!r}")
    ny, nx = labels.shape
    # Slot 0 = walls, slot k = obstacle k; padded columns stand for the outside of the x range.
    slots = np.zeros((ny, nx + 2), dtype=np.int64)
    slots[:, 1:-1] = np.where(labels < 0, 0, labels)
    solid = np.ones((ny, nx + 2), dtype=bool)
    solid[:, 1:-1] = ~fluid

    def shifted(a: np.ndarray, dx: int, dy: int) -> np.ndarray:
        """a at the cell (i + dx, j + dy) of each cell (i, j): rows periodic, x padded."""
        return np.roll(a, shift=(-dy, -dx), axis=(0, 1))[:, 1:-1]

    force = np.zeros((2, count + 1))
    links = np.zeros(count + 1, dtype=np.int64)
    for q in range(1, 9):
        cx, cy = VELOCITY_X[q], VELOCITY_Y[q]
        hit = fluid & shifted(solid, cx, cy)
        target = shifted(slots, cx, cy)[hit]
        value = populations[:, q][:, hit].mean(axis=0)
        if not gauge:
            value = value + WEIGHTS[q]
        momentum = 2.0 * value
        slot_x = slot_y = target
        if corners == "faces" and cx != 0 and cy != 0:
            # each component to the solid behind the cell face it is normal to (see module)
            side_x, side_y = shifted(solid, cx, 0)[hit], shifted(solid, 0, cy)[hit]
            slot_x = np.where(side_x, shifted(slots, cx, 0)[hit], target)
            slot_y = np.where(side_y, shifted(slots, 0, cy)[hit], target)
        if cx:
            force[0] += cx * np.bincount(slot_x, weights=momentum, minlength=count + 1)
        if cy:
            force[1] += cy * np.bincount(slot_y, weights=momentum, minlength=count + 1)
        links += np.bincount(target, minlength=count + 1)
    cells = np.bincount(np.where(labels > 0, labels, 0).ravel(), minlength=count + 1)
    return BoundaryForces(obstacles=force[:, 1:].T.copy(), walls=force[:, 0].copy(),
                          links=links[1:], cells=cells[1:].astype(np.int64), gauge=gauge)


def label_discs(mask: np.ndarray, centres_lu: np.ndarray,
                radii_lu: np.ndarray | float) -> np.ndarray:
    """int32 [ny, nx] label map of discs on a base mask (0 fluid, ``WALL`` wall, k disc k).

    Disc k (1-based, in the order given) is the set of cells ``solid_discs`` turns solid for
    it, less the cells already solid in ``mask`` (those stay wall: they are solid without the
    disc). A cell covered by several discs goes to the one it lies deepest in (smallest
    distance to the centre minus radius, minimum image in y). The fluid of the result is
    exactly that of ``lbm.add_discs(mask, centres_lu, radii_lu)``.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D [ny, nx], got shape {mask.shape}")
    ny, nx = mask.shape
    centres = np.asarray(centres_lu, dtype=np.float64).reshape(-1, 2)
    radii = np.broadcast_to(np.asarray(radii_lu, dtype=np.float64), (len(centres),))
    labels = np.where(mask != 0, 0, WALL).astype(np.int32)
    depth = np.full((ny, nx), np.inf)
    for k, (centre, radius) in enumerate(zip(centres, radii, strict=True), start=1):
        covered = solid_discs((ny, nx), centre[None], radius) & (mask != 0)
        j, i = np.nonzero(covered)
        if not j.size:
            continue
        dy = (j + 0.5 - centre[1] % ny + ny / 2) % ny - ny / 2
        distance = np.hypot(i + 0.5 - centre[0], dy) - radius
        better = distance < depth[j, i]
        labels[j[better], i[better]] = k
        depth[j[better], i[better]] = distance[better]
    return labels


def fluid_force(state: Any, mask: np.ndarray, force_lu: float, friction_lu: float = 0.0,
                force_x_lu: float = 0.0) -> np.ndarray:
    """[2]: the force the next collision puts into the fluid, summed over fluid cells.

    The Guo-forced collision adds the total force F = (force_x, -force_lu) - k rho u to each
    cell's momentum (u from the incoming populations, with the half-force shift): the body
    force on the fluid's mass plus the depth friction. At steady state the solids take exactly
    this much: ``fluid_force == boundary_forces(...).total`` (the momentum balance). Same
    arguments as ``lbm.SolverConfig``: ``force_lu`` along -y, ``friction_lu`` = k.
    """
    from lbm import reference

    states, _ = _state_arrays(state, None)
    fluid = np.asarray(mask) != 0
    out = np.zeros(2)
    for populations in states:
        incoming = reference.stream(populations, fluid.astype(np.uint8))
        _, _, total = reference.moments(incoming, (force_x_lu, -force_lu), friction_lu)
        out += [total[0][fluid].sum(), total[1][fluid].sum()]
    return out / len(states)


def fluid_momentum(state: Any) -> np.ndarray:
    """[2]: total momentum sum c_i f*_i of the post-collision populations (shift-free; the
    mean over T states)."""
    states, _ = _state_arrays(state, None)
    per_direction = states.reshape(len(states), 9, -1).sum(axis=2).mean(axis=0)
    return np.array([np.dot(VELOCITY_X, per_direction), np.dot(VELOCITY_Y, per_direction)])


def force_to_physical(force_lu: np.ndarray | float, dx_m: float, dt_s: float,
                      density_kg_m3: float, depth_m: float | None = None) -> np.ndarray:
    """A lattice force (per lattice unit of depth) in newtons per metre of depth, or newtons.

    F = F_lu rho dx^3 / dt^2 per metre of depth (N/m); times ``depth_m`` when given (N).
    ``density_kg_m3`` is the physical density of rho_lu = 1.
    """
    for name, value in (("dx_m", dx_m), ("dt_s", dt_s), ("density_kg_m3", density_kg_m3)):
        if not value > 0:
            raise ValueError(f"{name} must be positive, got {value}")
    per_depth = np.asarray(force_lu, dtype=np.float64) * density_kg_m3 * dx_m**3 / dt_s**2
    return per_depth if depth_m is None else per_depth * depth_m
