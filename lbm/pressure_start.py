"""Warm starts that carry the network's pressure change: a Darcy model of the lattice flow.

After solids enter a converged flow (robots in vessels), the slow part of a warm re-solve is
the pressure (density) equilibration across the whole network: a plug raises the pressure
upstream and lowers it downstream everywhere, and the lattice moves that mass by diffusion
through high-resistance gaps. The old field does not contain it. Here a cheap linear model of
the same steady flow supplies it:

- conductance: the Brinkman response K per cell, (k - nu lap) K = 1 in the fluid with K = 0
  on the pixel faces of the walls (k the depth friction rate, nu the viscosity; see
  ``brinkman_conductance`` for the wall rule that makes a slit exact). In a straight vessel K
  is the lattice's velocity profile per unit driving force, and it sees the no-slip surface of
  a new disc, which a conductance read off the old flow (|u0| / |g - grad p0|) does not:
  on the default bed with three robots the Darcy leak rate is within 0.015-0.07 of the
  lattice's (0.60-0.82), against 0.07-0.29 with the conductance read off the free flow.
- Darcy network: flux through the face between 4-neighbours a, b (periodic in y, walls in x)
  F_ab = K_ab (g . e_ab - (p_b - p_a)), K_ab the harmonic mean of the cells' K, p = c_s^2 rho;
  the steady mass balance sum_b F_ab = 0 is a graph-Laplacian system L p = s (one pinned cell
  per region connected by faces, then zero mean), factorised once per mask (sparse LU, ~0.1 s
  for the 38k fluid cells of the default bed).
- start (``pressure_start``): the state transferred to the new mask
  (``lbm.transfer.transfer_populations``) plus the change of the Darcy solution between the old
  and the new mask, drho = (p_new - p_old) / c_s^2 (zero mass per region) and
  du = u_new - u_old, as the linearised equilibrium change w_q (drho + 3 c_q . du), so the
  model's own error on the old flow cancels;
- corrections (``correct_running``, ``pressure_correction``): the running lattice measures the
  remaining error itself. Once the local flow has relaxed (a few 1/k steps), the density rate
  r = d rho / dt per cell is the Darcy residual L (p* - p), so dp = L^-1 r and
  du = -K grad dp remove the rest of the slow mode up to the model error (each correction cut
  the flux error 4-7x on the default bed). The corrections add zero mass per region and
  vanish at the steady state, so the answer is that of a cold solve; only the stopping rule
  decides when it is reached.

Alone, the Darcy start saves little (12300 against 17800 steps on one configuration of the
default bed: the remaining 1-11 % flux error still relaxes at the slow rate); with the
corrections the default rule is met after 1300-2100 steps, 0.12-0.35 of the cold time
(``benchmarks/lbm_resolve.py``). Where the slow mode is not slow (a 48 x 24 test network, or
small moves with RRE and the cut-flux rule, which already stop after ~2000 steps) the 1200
correction steps and the network builds can cost more than they save, so it is an option of
``lbm.resolve_steady``, not its default. Knows masks and fields only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from lbm.lattice import VELOCITY_X, VELOCITY_Y, WEIGHTS
from lbm.transfer import neighbour_mean_density, periodic_components, transfer_populations

SOUND_SPEED_SQUARED = 1.0 / 3.0
"""c_s^2 of D2Q9 in lattice units: p = c_s^2 rho."""


@dataclass(frozen=True)
class PressureStartConfig:
    """How the pressure start corrects a running lattice before the stopping rule takes over.

    Defaults measured on the default bed with three robots: 4 cycles of 250 + 50 steps met the
    default rule after 1300-2100 steps in all (``benchmarks/lbm_resolve.py``), against
    9200-17800 for the plain warm start; on one configuration 3 cycles of 250 + 50 took 2200,
    3 of 150 + 50 took 3900, 2 of 400 + 100 took 3000, 5 of 200 + 50 took 2150.
    """

    cycles: int = 4
    """Corrections: each relaxes the local flow, measures the density rate and removes the
    pressure error it shows. 0: the Darcy start only."""
    relax_steps: int = 250
    """Steps before each rate window (a few 1/k: the local flow adapts to the pressure)."""
    rate_window_steps: int = 50
    """Steps over which the density rate d rho / dt is measured (rho(t + w) - rho(t)) / w."""

    def __post_init__(self) -> None:
        checks = [
            (isinstance(self.cycles, int) and self.cycles >= 0,
             f"cycles must be an integer >= 0, got {self.cycles!r}"),
            (isinstance(self.relax_steps, int) and self.relax_steps >= 0,
             f"relax_steps must be an integer >= 0, got {self.relax_steps!r}"),
            (isinstance(self.rate_window_steps, int) and self.rate_window_steps >= 1,
             f"rate_window_steps must be an integer >= 1, got {self.rate_window_steps!r}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message + "; fix the pressure-start settings")

    @property
    def steps(self) -> int:
        """Lattice steps the corrections take in all."""
        return self.cycles * (self.relax_steps + self.rate_window_steps)


def _neighbours(fluid: np.ndarray, dj: int, di: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, columns, inside) of the neighbour (j + dj mod ny, i + di) of every cell;
    ``inside`` is False where the neighbour lies outside the x range."""
    ny, nx = fluid.shape
    rows = (np.arange(ny)[:, None] + dj) % ny + np.zeros((1, nx), dtype=np.int64)
    columns = np.arange(nx)[None, :] + di + np.zeros((ny, 1), dtype=np.int64)
    inside = (columns >= 0) & (columns < nx)
    return rows, np.clip(columns, 0, nx - 1), inside


def brinkman_conductance(mask: np.ndarray, viscosity_lu: float, friction_lu: float) -> np.ndarray:
    """K [ny, nx]: the solution of (k - nu lap) K = 1 in the fluid, K = 0 on wall faces.

    Five-point Laplacian on the 4-neighbours (periodic in y, walls outside x). A wall face
    (neighbour solid or outside) takes the ghost value K_g = -K - 1 / (4 nu): the curvature
    K'' = (k K - 1) / nu = -1 / nu on the wall (where K = 0) added to the antisymmetric mirror,
    so K vanishes on the pixel face and a Poiseuille slit is exact, as the lattice's half-way
    walls with Lambda = 3/16 are. Zero in walls. ``friction_lu`` may be 0 (pure 2-D: every
    fluid region touches a wall, so the system is still definite).
    """
    fluid = np.asarray(mask) != 0
    index = np.full(fluid.shape, -1, dtype=np.int64)
    n = int(fluid.sum())
    index[fluid] = np.arange(n)
    diagonal = np.full(n, float(friction_lu))
    source = np.ones(n)
    rows, columns = [], []
    for dj, di in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        nj, ni, inside = _neighbours(fluid, dj, di)
        open_ = fluid & inside & fluid[nj, ni]
        diagonal += viscosity_lu  # every face of a fluid cell
        walled = index[fluid & ~open_]
        diagonal[walled] += viscosity_lu  # -nu K_g = nu K + 1/4
        source[walled] -= 0.25
        rows.append(index[open_])
        columns.append(index[nj[open_], ni[open_]])
    # a cell walled on all four sides would get no source; keep K > 0 there
    source = np.maximum(source, 0.25)
    rows_all = np.concatenate([*rows, np.arange(n)])
    columns_all = np.concatenate([*columns, np.arange(n)])
    values = np.concatenate([np.full(sum(r.size for r in rows), -float(viscosity_lu)), diagonal])
    matrix = sp.csc_matrix((values, (rows_all, columns_all)), shape=(n, n))
    out = np.zeros(fluid.shape)
    out[fluid] = spla.spsolve(matrix, source)
    return out


@dataclass(frozen=True)
class _Faces:
    """The open faces of one axis: cells a (j, i) and b (its +y or +x neighbour)."""

    a: np.ndarray
    """int64 [F]: index of the lower/left cell."""
    b: np.ndarray
    """int64 [F]: index of the upper/right cell."""
    conductance: np.ndarray
    """float64 [F]: harmonic mean of the two cells' K."""
    force: float
    """g . e of the face direction e (+y or +x)."""


class DarcyNetwork:
    """The Darcy model of one mask: face conductances and the factorised pressure system.

    Args:
        mask: [ny, nx], nonzero = fluid.
        conductance: K per cell [ny, nx] (e.g. ``brinkman_conductance``), > 0 in the fluid.
        force_lu: body force g along -y.
    """

    def __init__(self, mask: np.ndarray, conductance: np.ndarray, force_lu: float) -> None:
        self.fluid = np.asarray(mask) != 0
        self.index = np.full(self.fluid.shape, -1, dtype=np.int64)
        self.n = int(self.fluid.sum())
        self.index[self.fluid] = np.arange(self.n)
        k_cell = np.asarray(conductance, dtype=np.float64)[self.fluid]
        if np.any(k_cell <= 0):
            raise ValueError("the conductance must be > 0 in every fluid cell")
        self.faces: list[_Faces] = []
        for dj, di, force in ((1, 0, -float(force_lu)), (0, 1, 0.0)):
            nj, ni, inside = _neighbours(self.fluid, dj, di)
            open_ = self.fluid & inside & self.fluid[nj, ni]
            a = self.index[open_]
            b = self.index[nj[open_], ni[open_]]
            ka, kb = k_cell[a], k_cell[b]
            self.faces.append(_Faces(a, b, 2 * ka * kb / (ka + kb), force))
        rows = np.concatenate([np.concatenate([f.a, f.b, f.a, f.b]) for f in self.faces])
        cols = np.concatenate([np.concatenate([f.a, f.b, f.b, f.a]) for f in self.faces])
        vals = np.concatenate([np.concatenate([f.conductance, f.conductance, -f.conductance,
                                               -f.conductance]) for f in self.faces])
        # regions joined by faces: a diagonal contact carries no Darcy flux
        labels, count = periodic_components(self.fluid, connectivity=4)
        self.labels = labels[self.fluid]
        self.count = count
        # one pinned cell per region (its row becomes p = 0), then zero mean in ``solve``
        self.pinned = np.unique(self.labels, return_index=True)[1]
        pinned = np.zeros(self.n, dtype=bool)
        pinned[self.pinned] = True
        keep = ~pinned[rows]
        entries = (np.concatenate([vals[keep], np.ones(count)]),
                   (np.concatenate([rows[keep], self.pinned]),
                    np.concatenate([cols[keep], self.pinned])))
        laplacian = sp.csc_matrix(entries, shape=(self.n, self.n))
        self._solver = spla.splu(laplacian)
        self._cells = np.bincount(self.labels, minlength=count + 1).astype(np.float64)

    def zero_mean(self, values: np.ndarray) -> np.ndarray:
        """``values`` [n] minus their mean over each connected region."""
        mean = np.bincount(self.labels, weights=values, minlength=self.count + 1) / np.maximum(
            self._cells, 1)
        return values - mean[self.labels]

    def solve(self, rate: np.ndarray) -> np.ndarray:
        """Pressure p [n] (zero mean per region) with L p = ``rate`` [n] (per-cell mass rate;
        its sum per region should vanish)."""
        rhs = np.array(rate, dtype=np.float64)
        rhs[self.pinned] = 0.0
        return self.zero_mean(self._solver.solve(rhs))

    def driving(self) -> np.ndarray:
        """s [n]: the force term of the steady balance L p = s (net g . e K_ab into each cell)."""
        s = np.zeros(self.n)
        for f in self.faces:
            np.add.at(s, f.a, -f.conductance * f.force)
            np.add.at(s, f.b, f.conductance * f.force)
        return s

    def steady_pressure(self) -> np.ndarray:
        """p [n] of the steady Darcy flow driven by the force."""
        return self.solve(self.driving())

    def velocity(self, pressure: np.ndarray, with_force: bool = True) -> np.ndarray:
        """Cell velocity [n, 2] (ux, uy): the mean of the face fluxes on each axis (a face
        to a wall counts as zero flux)."""
        out = np.zeros((self.n, 2))
        for axis, f in zip((1, 0), self.faces, strict=True):
            flux = f.conductance * ((f.force if with_force else 0.0)
                                    - (pressure[f.b] - pressure[f.a]))
            np.add.at(out[:, axis], f.a, flux / 2)
            np.add.at(out[:, axis], f.b, flux / 2)
        return out

    def to_dense(self, values: np.ndarray) -> np.ndarray:
        """Per-cell values [n, ...] scattered to [ny, nx, ...] (zero in walls)."""
        out = np.zeros((*self.fluid.shape, *values.shape[1:]))
        out[self.fluid] = values
        return out


def equilibrium_change(delta_rho: np.ndarray, delta_u: np.ndarray) -> np.ndarray:
    """[9, ...]: the linearised change of the equilibrium w_q (drho + 3 c_q . du) for fields
    drho [...] and du [..., 2]."""
    out = np.empty((9, *delta_rho.shape))
    for q in range(9):
        cu = VELOCITY_X[q] * delta_u[..., 0] + VELOCITY_Y[q] * delta_u[..., 1]
        out[q] = WEIGHTS[q] * (delta_rho + 3.0 * cu)
    return out


def network(mask: np.ndarray, viscosity_lu: float, friction_lu: float,
            force_lu: float) -> DarcyNetwork:
    """The Darcy network of ``mask`` with the Brinkman conductance."""
    return DarcyNetwork(mask, brinkman_conductance(mask, viscosity_lu, friction_lu), force_lu)


def pressure_change(old: DarcyNetwork, new: DarcyNetwork) -> tuple[np.ndarray, np.ndarray]:
    """(drho [ny, nx], du [ny, nx, 2]) on the new mask: the Darcy flow of ``new`` minus that of
    ``old`` (in cells solid in ``old``: the new Darcy velocity, and the new Darcy density minus
    the mean old one of their old fluid neighbours, as ``transfer_populations`` starts them),
    drho with zero sum over each connected region of the new mask."""
    p_old, p_new = old.steady_pressure(), new.steady_pressure()
    rho_old = old.to_dense(p_old / SOUND_SPEED_SQUARED)
    rho_new = new.to_dense(p_new / SOUND_SPEED_SQUARED)
    u_old, u_new = old.to_dense(old.velocity(p_old)), new.to_dense(new.velocity(p_new))
    # zero mass per region: the old values left in the new walls would otherwise change the
    # region's mass (and with it the steady state, see lbm.transfer)
    # cells that were solid start (in ``transfer_populations``) at the mean density of their
    # old fluid neighbours: their change is from the same mean of the old Darcy density
    added = new.fluid & ~old.fluid
    if added.any():
        rho_old = np.where(added, neighbour_mean_density(rho_old, old.fluid), rho_old)
    delta_rho = new.to_dense(new.zero_mean((rho_new - rho_old)[new.fluid]))
    return delta_rho, np.where(new.fluid[..., None], u_new - u_old, 0.0)


def pressure_correction(net: DarcyNetwork, density_rate: np.ndarray) -> np.ndarray:
    """Shifted-population change [9, n] that removes the slow pressure error a measured
    density rate d rho / dt [n] (per fluid cell of ``net``) shows: dp = L^-1 r, du = -K grad dp.
    Adds zero mass per region."""
    dp = net.solve(density_rate)
    du = net.velocity(dp, with_force=False)
    return equilibrium_change(dp / SOUND_SPEED_SQUARED, du)


def pressure_start(populations: np.ndarray, old: DarcyNetwork, new: DarcyNetwork) -> np.ndarray:
    """Shifted populations [9, ny, nx] for ``new``'s mask: ``populations`` (a state on
    ``old``'s mask) carried over by ``lbm.transfer.transfer_populations`` plus the Darcy change
    ``pressure_change(old, new)`` as an equilibrium change. Every connected fluid region keeps
    the mass of a solve from rest."""
    out = transfer_populations(populations, old.fluid, new.fluid)
    delta_rho, delta_u = pressure_change(old, new)
    return out + np.where(new.fluid[None], equilibrium_change(delta_rho, delta_u), 0.0)


def correct_running(lattice, networks: list[DarcyNetwork], settings: PressureStartConfig) -> int:
    """Run ``settings.cycles`` correction cycles on ``lattice`` (a ``lbm.BatchedLattice`` whose
    b-th mask is ``networks[b]``'s): relax, measure d rho / dt over the rate window, add
    ``pressure_correction``. Returns the steps taken."""
    topo = lattice.topology
    cells = [np.nonzero(topo.batch == b)[0] for b in range(topo.batch_size)]
    order = [net.index[topo.row[c], topo.column[c]] for net, c in zip(networks, cells,
                                                                       strict=True)]
    steps = 0
    for _ in range(settings.cycles):
        # density changes from the shifted populations (f - w, float64 copies): they keep the
        # small delta rho exact where rho = 1 + delta rho would round it in an f32 lattice
        lattice.advance(settings.relax_steps)
        before = lattice.populations().sum(axis=0)
        lattice.advance(settings.rate_window_steps)
        state = lattice.populations()
        after = state.sum(axis=0)
        steps += settings.relax_steps + settings.rate_window_steps
        rate = (after - before) / settings.rate_window_steps
        for net, c, at in zip(networks, cells, order, strict=True):
            per_cell = np.empty(net.n)
            per_cell[at] = rate[c]
            state[:, c] += pressure_correction(net, per_cell)[:, at]
        lattice.set_populations(state)
    return steps
