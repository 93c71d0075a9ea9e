"""The "vessel_flux" stopping rule: every vessel crossing the cut settled, not only the total."""

from __future__ import annotations

import numpy as np
import pytest


def _run(settling, total, vessels, checks: int) -> list[bool]:
    """Feed the series total(k) [B], vessels(k) [B, V] with zero velocity change; the settled
    flag of lattice 0 after each check."""
    settling.restart(total(0), vessels(0))
    flags = []
    for k in range(1, checks + 1):
        settling.update(total(k), vessels(k), residual=np.zeros(1))
        flags.append(bool(settling.settled[0]))
    return flags


def test_a_sealed_vessel_settles_against_its_free_flux_but_never_against_its_own():
    from lbm.solver import VesselSettling

    free = np.array([2.0e-3, 3.0e-3])
    # vessel 0 closes: its flux decays to 0 by a factor 0.5 per window; vessel 1 is steady
    vessels = lambda k: np.array([[free[0] * 0.5**k, free[1]]])  # noqa: E731
    total = lambda k: vessels(k).sum(axis=1)  # noqa: E731
    judged = VesselSettling(1, 1e-4, reference_flux=free.sum(), reference_vessel_flux=free)
    flags = _run(judged, total, vessels, 30)
    # remaining error |dQ| / Q_free = 0.5^k: below 1e-4 from k = 14 on, two checks in a row
    assert flags.index(True) + 1 == 15 and all(flags[14:])
    np.testing.assert_allclose(judged.vessels.estimate[0, 0], 0.5**30, rtol=1e-9)
    own = VesselSettling(1, 1e-4, reference_flux=free.sum(), reference_vessel_flux=None,
                         n_vessels=2)
    assert not any(_run(own, total, vessels, 30))  # |dQ| / |Q| stays 1: never settles


def test_a_slow_vessel_keeps_the_solve_going_after_the_total_has_settled():
    from lbm.solver import FluxSettling, VesselSettling

    # flow moves slowly from vessel 0 to vessel 1 (ratio 0.95 per window); the total is fixed
    moving = lambda k: 1e-4 * 0.95**k  # noqa: E731
    vessels = lambda k: np.array([[1.0e-3 + moving(k), 2.0e-3 - moving(k)]])  # noqa: E731
    total = lambda k: vessels(k).sum(axis=1)  # noqa: E731
    cut = FluxSettling(1, 1e-4, 3e-3)
    cut.restart(total(0))
    cut.update(total(1), np.zeros(1))
    cut.update(total(2), np.zeros(1))
    assert cut.settled[0]  # the "cut_flux" rule would stop after two windows
    settling = VesselSettling(1, 1e-4, 3e-3, np.array([1.0e-3, 2.0e-3]))
    flags = _run(settling, total, vessels, 200)
    first = flags.index(True) + 1
    # vessel 0: |dQ_k| / Q_k * r / (1 - r) = 5e-6 * 0.95^(k-1) / Q_k * 19 < 1e-4 from k = 135
    k = np.arange(1, 200)
    estimate = 5e-6 * 0.95 ** (k - 1) / (1.0e-3 + moving(k)) * 19
    assert first == k[np.argmax(estimate < 1e-4)] + 1 == 136 and all(flags[first - 1:])
    assert settling.total.settled[0]
    remaining = moving(first) / 1.0e-3  # what vessel 0 still has to move when the rule stops
    assert 0.5e-4 < remaining < 1e-4


def test_the_vessels_restart_per_lattice_and_a_velocity_change_resets_the_count():
    from lbm.solver import VesselSettling

    settling = VesselSettling(2, 1e-3, None, np.array([1.0, 1.0]))
    settling.restart(np.ones(2), np.ones((2, 2)))
    for k in range(1, 4):
        value = 1.0 + 1e-6 * 0.5**k
        residual = np.array([0.0, 1.0 if k == 3 else 0.0])
        settling.update(np.full(2, value), np.full((2, 2), value), residual)
    assert settling.settled.tolist() == [True, False]
    settling.restart(np.ones(2), np.ones((2, 2)), which=np.array([True, False]))
    assert settling.vessels.settled_checks.tolist() == [[0, 0], [0, 0]]
    assert np.isnan(settling.vessels.estimate[0]).all()


def test_vessel_rule_settings_are_checked():
    import lbm

    with pytest.raises(ValueError, match="give cut_row"):
        lbm.SolverConfig(stop_rule="vessel_flux")
    with pytest.raises(ValueError, match="vessel_columns"):
        lbm.SolverConfig(stop_rule="vessel_flux", cut_row=3, vessel_columns=((4, 2),))
    with pytest.raises(ValueError, match="one value per vessel"):
        lbm.SolverConfig(stop_rule="vessel_flux", cut_row=3, vessel_columns=((0, 2), (4, 6)),
                         reference_vessel_flux=(1e-3,))
    with pytest.raises(ValueError, match="positive fluxes"):
        lbm.SolverConfig(stop_rule="vessel_flux", cut_row=3, reference_vessel_flux=(0.0,))
    from lbm.solver import fluid_runs

    assert fluid_runs(np.array([1, 1, 0, 0, 1, 0, 1])) == [(0, 2), (4, 5), (6, 7)]
    assert fluid_runs(np.zeros(4)) == []


def _network() -> np.ndarray:
    """Two vessels (periodic in y) joined by two cross links; a disc narrows the left one."""
    mask = np.zeros((64, 32), dtype=np.uint8)
    mask[:, 3:11] = 1
    mask[:, 19:27] = 1
    mask[4:8, 3:27] = 1
    mask[40:46, 3:27] = 1
    jj, ii = np.mgrid[0:64, 0:32]
    mask[(jj - 25.5) ** 2 + (ii - 6.0) ** 2 <= 3.2**2] = 0
    return mask


def test_vessel_rule_settles_every_vessel_of_a_lattice_to_its_tolerance(taichi_cpu):
    import lbm

    mask = _network()
    cut_row = 20
    base = lbm.SolverConfig(depth_lu=20.0, max_steps=100_000, cut_row=cut_row)
    tight = lbm.solve_steady(mask, base.replace(tolerance=1e-12, extrapolation_depth=8))
    assert tight.converged
    vessels = ((3, 11), (19, 27))
    exact = np.array([tight.cut_flux_per_column[a:b].sum() for a, b in vessels])
    tolerance = 1e-5
    config = base.replace(stop_rule="vessel_flux", flux_tolerance=tolerance,
                          vessel_columns=vessels, reference_flux=float(abs(exact.sum())),
                          reference_vessel_flux=tuple(float(abs(v)) for v in exact))
    result = lbm.solve_steady(mask, config)
    assert result.converged and result.steps < tight.steps
    assert result.vessel_flux_error_estimate.shape == (2,)
    assert np.all(result.vessel_flux_error_estimate < tolerance)
    found = np.array([result.cut_flux_per_column[a:b].sum() for a, b in vessels])
    assert np.all(np.abs(found / exact - 1) < 2 * tolerance), found / exact - 1
    # the default vessels are the fluid runs of the cut row: the same two here
    default = lbm.solve_steady(mask, config.replace(vessel_columns=None,
                                                    reference_vessel_flux=None))
    assert default.converged and default.vessel_flux_error_estimate.shape == (2,)
    cut = lbm.solve_steady(mask, base.replace(stop_rule="cut_flux", flux_tolerance=tolerance,
                                              reference_flux=float(abs(exact.sum()))))
    assert cut.vessel_flux_error_estimate is None
    # zero tolerance: exactly max_steps, not converged
    capped = lbm.solve_steady(mask, config.replace(flux_tolerance=0.0, max_steps=240))
    assert capped.steps == 240 and not capped.converged
