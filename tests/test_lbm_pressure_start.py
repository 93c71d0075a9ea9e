"""Pressure starts (lbm.pressure_start): the Darcy model against closed forms, warm == cold."""

from __future__ import annotations

import numpy as np
import pytest
from test_lbm_resolve import _network, _with_disc

NU, FORCE = 0.2, 5e-6


def _channels(widths, ny=16, gap=3) -> tuple[np.ndarray, list[slice]]:
    """Vertical channels of the given widths (periodic in y) separated by ``gap`` wall columns."""
    nx = sum(widths) + gap * (len(widths) + 1)
    mask = np.zeros((ny, nx), dtype=np.uint8)
    columns, left = [], gap
    for width in widths:
        mask[:, left:left + width] = 1
        columns.append(slice(left, left + width))
        left += width + gap
    return mask, columns


def _slit_flux(width: float, friction: float) -> float:
    """Flux per unit force of a Brinkman slit of ``width``: (w - 2 tanh(l w / 2) / l) / k,
    l = sqrt(k / nu); the Poiseuille w^3 / (12 nu) when k = 0."""
    if friction == 0:
        return width**3 / (12 * NU)
    root = np.sqrt(friction / NU)
    return (width - 2 * np.tanh(root * width / 2) / root) / friction


@pytest.mark.parametrize("friction", [0.0, 0.004])
def test_parallel_channels_carry_the_slit_fluxes(friction):
    from lbm import pressure_start as ps

    widths = (6, 12)
    mask, columns = _channels(widths)
    net = ps.network(mask, NU, friction, FORCE)
    velocity = net.to_dense(net.velocity(net.steady_pressure()))
    for width, cols in zip(widths, columns, strict=True):
        flux = -velocity[:, cols, 1].sum(axis=1)  # flow along -y
        np.testing.assert_allclose(flux, flux[0], rtol=1e-12)  # conserved from row to row
        # the five-point Laplacian with mirrored walls: within 2 % of the closed form at w >= 6
        assert flux[0] == pytest.approx(FORCE * _slit_flux(width, friction), rel=0.02)
    split = (-velocity[0, columns[1], 1].sum()) / (-velocity[0, columns[0], 1].sum())
    if friction == 0:
        assert split == pytest.approx(8.0, rel=0.03)  # Poiseuille: flux ~ w^3


def test_a_channel_closed_by_a_plug_carries_no_flux_and_holds_the_hydrostatic_pressure():
    from lbm import pressure_start as ps

    mask, (narrow, wide) = _channels((6, 10), ny=24)
    mask[10:13, wide] = 0  # close the wide channel completely
    net = ps.network(mask, NU, 0.004, FORCE)
    pressure = net.steady_pressure()
    velocity = net.to_dense(net.velocity(pressure))
    p = net.to_dense(pressure)
    scale = np.abs(velocity[:, narrow, 1]).max()
    assert np.abs(velocity[:, wide]).max() < 1e-10 * scale
    # dead end: grad p balances the force, p rises by g per row going down the closed channel
    column = wide.start + 4
    np.testing.assert_allclose(np.diff(p[13:, column]), -FORCE, rtol=1e-8)
    # the open channel keeps the flux of an unplugged slit (its pressure gradient is zero)
    assert -velocity[0, narrow, 1].sum() == pytest.approx(
        -ps.network(_channels((6,))[0], NU, 0.004, FORCE).velocity(
            np.zeros(6 * 16))[:, 1].sum() / 16, rel=1e-9)


def test_channels_in_series_follow_the_resistor_chain():
    from lbm import pressure_start as ps

    mask = np.zeros((60, 20), dtype=np.uint8)
    mask[:30, 3:17] = 1  # wide half
    mask[30:, 7:13] = 1  # narrow half
    friction = 0.004
    net = ps.network(mask, NU, friction, FORCE)
    velocity = net.to_dense(net.velocity(net.steady_pressure()))
    flux = -velocity[:, :, 1].sum(axis=1)
    # resistances per row 1 / C, C = the slit's flux per unit force; flux = g L / sum(1 / C)
    chain = FORCE * 60 / (30 / _slit_flux(14, friction) + 30 / _slit_flux(6, friction))
    assert np.median(flux) == pytest.approx(chain, rel=0.05)
    assert 0.3 * FORCE * _slit_flux(14, friction) > chain  # the narrow half does throttle


def test_regions_touching_only_diagonally_get_their_own_pressure_level():
    from lbm import periodic_components
    from lbm import pressure_start as ps

    mask, (left, right) = _channels((5, 5))
    mask[7, left.stop] = 1  # a bump on the left channel ...
    mask[8, left.stop + 1] = 1  # ... and a pocket touching the bump at a corner only
    assert periodic_components(mask)[1] == 2 and periodic_components(mask, 4)[1] == 3
    net = ps.network(mask, NU, 0.004, FORCE)  # one pinned cell per face-connected region
    pressure = net.to_dense(net.steady_pressure())
    assert np.all(np.isfinite(pressure)) and pressure[8, left.stop + 1] == 0.0
    with pytest.raises(ValueError, match="connectivity"):
        periodic_components(mask, 6)


def test_pressure_start_has_the_mass_of_a_cold_start_and_drops_new_walls():
    from lbm import pressure_start as ps
    from lbm.resolve import periodic_components

    old = _network()
    new = _with_disc(old, 8, 4, 2.2)
    rng = np.random.default_rng(3)
    state = np.where(old[None] != 0, rng.normal(0.0, 1e-4, (9, *old.shape)), 0.0)
    physics = (NU, 0.004, FORCE)
    start = ps.pressure_start(state, ps.network(old, *physics), ps.network(new, *physics))
    assert np.all(start[:, new == 0] == 0)
    labels, count = periodic_components(new)
    for label in range(1, count + 1):
        assert abs(start[:, labels == label].sum()) < 1e-14


def _cut_flux(masks, state, config) -> float:
    from lbm.batch import BatchedLattice

    with BatchedLattice(masks, config) as lattice:
        lattice.warm_start(state[None])
        return float(lattice.measure().flux_per_row.mean())


def test_pressure_start_converges_to_the_cold_answer_with_a_closer_initial_flux(taichi_cpu):
    import lbm
    from lbm import pressure_start as ps

    free_mask = _network()
    config = lbm.SolverConfig(depth_lu=20.0, tolerance=1e-11, max_steps=50_000)
    free = lbm.solve_steady(free_mask, config, keep_populations=True)
    masks = np.stack([_with_disc(free_mask, 8, 4, 2.6), _with_disc(free_mask, 40, 16, 2.0)])
    settings = ps.PressureStartConfig(cycles=2, relax_steps=150, rate_window_steps=50)
    pressure = lbm.resolve_steady_batch(free, masks, config, start="pressure", pressure=settings)
    cold = lbm.solve_steady_batch(masks, config)
    physics = (config.viscosity_lu, config.friction_lu, config.force_lu)
    old_net = ps.network(free_mask, *physics)
    for b, mask in enumerate(masks):
        assert pressure[b].converged and cold[b].converged
        assert pressure[b].steps >= settings.steps  # the corrections count
        scale = np.abs(cold[b].velocity).max()
        assert np.abs(pressure[b].velocity - cold[b].velocity).max() / scale < 1e-9
        assert pressure[b].mean_flux / free.mean_flux < 0.9  # the disc does block
        # the Darcy start's cut flux is nearer the converged one than the plain transfer's
        plain = _cut_flux(mask[None], lbm.transfer_populations(free.populations, free_mask,
                                                               mask), config)
        darcy = _cut_flux(mask[None], ps.pressure_start(
            free.populations, old_net, ps.network(mask, *physics)), config)
        converged = cold[b].mean_flux
        assert abs(darcy - converged) < 0.5 * abs(plain - converged)


def test_pressure_start_after_solids_leave_equals_the_cold_solve(taichi_cpu):
    # unblocking: the previous flow has a plug that closes a channel, the new mask has none
    import lbm

    free_mask = _network()
    plugged = free_mask.copy()
    plugged[36:40, 14:19] = 0  # closes the right channel below both cross links
    config = lbm.SolverConfig(depth_lu=20.0, tolerance=1e-11, max_steps=50_000)
    blocked = lbm.solve_steady(plugged, config, keep_populations=True)
    cold = lbm.solve_steady(free_mask, config)
    pressure = lbm.resolve_steady(blocked, free_mask, config, start="pressure")
    scale = np.abs(cold.velocity).max()
    assert pressure.converged
    assert np.abs(pressure.velocity - cold.velocity).max() / scale < 1e-9
    assert np.abs(blocked.velocity[38, 14:19]).max() == 0.0  # it was closed


def test_pressure_start_in_pure_2d_and_with_the_cut_flux_rule(taichi_cpu):
    import lbm

    free_mask = _network()
    config = lbm.SolverConfig(depth_lu=None, tolerance=1e-10, max_steps=100_000,
                              extrapolation_depth=8)
    free = lbm.solve_steady(free_mask, config, keep_populations=True)
    mask = _with_disc(free_mask, 8, 4, 2.2)
    cold = lbm.solve_steady(mask, config)
    pressure = lbm.resolve_steady(free, mask, config, start="pressure")
    scale = np.abs(cold.velocity).max()
    assert np.abs(pressure.velocity - cold.velocity).max() / scale < 1e-8
    rule = config.replace(stop_rule="cut_flux", flux_tolerance=1e-6)
    settled = lbm.resolve_steady(free, mask, rule, start="pressure")
    assert settled.converged
    assert abs(settled.mean_flux / cold.mean_flux - 1) < 1e-5


def test_pressure_start_settings_and_step_cap(taichi_cpu):
    import lbm

    with pytest.raises(ValueError, match="cycles"):
        lbm.PressureStartConfig(cycles=-1)
    with pytest.raises(ValueError, match="rate_window_steps"):
        lbm.PressureStartConfig(rate_window_steps=0)
    mask = _network()
    config = lbm.SolverConfig(depth_lu=20.0, tolerance=0.0, max_steps=450)
    free = lbm.solve_steady(mask, config, keep_populations=True)
    with pytest.raises(ValueError, match="start must be"):
        lbm.resolve_steady(free, mask, config, start="guess")
    # one 300-step cycle fits in 450 steps with one step to spare; the total is the cap
    result = lbm.resolve_steady(free, _with_disc(mask, 8, 4, 2.2), config, start="pressure")
    assert result.steps == 450 and not result.converged
    assert result.history[0, 0] > 300
