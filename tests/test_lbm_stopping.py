"""The cut-flux stopping rule and the reduced-rank extrapolation of the steady solver."""

from __future__ import annotations

import numpy as np
import pytest


def _network() -> np.ndarray:
    mask = np.zeros((48, 24), dtype=np.uint8)
    mask[:, 2:8] = 1
    mask[:, 14:19] = 1
    mask[20:25, 2:19] = 1
    mask[30:33, 8:14] = 1
    jj, ii = np.mgrid[0:48, 0:24]
    mask[(jj - 8) ** 2 + (ii - 4) ** 2 <= 2.2**2] = 0  # a robot in the left channel
    return mask


def test_flux_settling_estimate_is_the_remaining_error_of_a_geometric_tail():
    from lbm.solver import FluxSettling

    final, amplitude, ratio = -2.0e-3, np.array([0.3, -0.05]), np.array([0.9, 0.5])
    settling = FluxSettling(2, tolerance=1e-3)
    flux = lambda k: final * (1 + amplitude * ratio**k)  # noqa: E731
    settling.restart(flux(0))
    settling.update(flux(1), residual=np.zeros(2))
    for k in range(2, 6):
        estimate = settling.update(flux(k), residual=np.zeros(2))
        exact = np.abs(flux(k) - final) / np.abs(flux(k))
        np.testing.assert_allclose(estimate, exact, rtol=1e-9)
    # alternating changes: one change is the bound; a growing flux is never settled
    settling.restart(np.array([1.0, 1.0]))
    settling.update(np.array([1.1, 1.1]), residual=np.zeros(2))
    estimate = settling.update(np.array([1.05, 1.3]), residual=np.zeros(2))
    assert estimate[0] == pytest.approx(0.05 / 1.05) and np.isinf(estimate[1])


def test_flux_settling_needs_consecutive_checks_and_a_small_velocity_change():
    from lbm.solver import FluxSettling

    settling = FluxSettling(1, tolerance=1e-3)
    settling.restart(np.array([1.0]))
    for k, residual in enumerate((0.0, 0.0, 1.0, 0.0, 0.0)):
        settling.update(np.array([1.0 + 1e-6 * 0.5**k]), residual=np.array([residual]))
        if k == 2:
            assert not settling.settled[0]  # the velocity still moved: the count restarts
    assert settling.settled[0]


def test_cut_flux_rule_stops_within_twice_its_tolerance_of_a_tight_solve(taichi_cpu):
    import lbm

    mask = _network()
    base = lbm.SolverConfig(depth_lu=None, max_steps=100_000)
    tight = lbm.solve_steady(mask, base.replace(tolerance=1e-12, extrapolation_depth=8))
    assert tight.converged
    for tolerance in (1e-4, 1e-6):
        for cut_row in (None, 11):
            config = base.replace(stop_rule="cut_flux", flux_tolerance=tolerance, cut_row=cut_row)
            result = lbm.solve_steady(mask, config)
            assert result.converged and result.flux_error_estimate < tolerance
            flux = result.mean_flux if cut_row is None else result.flux_per_row[cut_row]
            assert abs(flux / tight.mean_flux - 1) < 2 * tolerance
            assert result.steps < tight.steps


def test_cut_flux_rule_with_zero_tolerance_runs_exactly_max_steps(taichi_cpu):
    import lbm

    config = lbm.SolverConfig(stop_rule="cut_flux", flux_tolerance=0.0, max_steps=240)
    result = lbm.solve_steady(_network(), config)
    assert result.steps == 240 and not result.converged


def test_cut_row_outside_the_mask_is_rejected(taichi_cpu):
    import lbm

    config = lbm.SolverConfig(stop_rule="cut_flux", cut_row=48, max_steps=10)
    with pytest.raises(ValueError, match="cut_row 48"):
        lbm.solve_steady(_network(), config)


def test_rre_recovers_the_fixed_point_of_a_linear_iteration_per_lattice():
    from lbm.extrapolation import Extrapolator

    rng = np.random.default_rng(5)
    n_cells, starts = 30, np.array([0, 12, 30])  # two lattices of 12 and 18 cells
    size = 9 * n_cells
    # x <- A x + b with three slow modes (0.99, 0.95, 0.9) and the rest decayed (0)
    basis, _ = np.linalg.qr(rng.normal(size=(size, 3)))
    operator = basis @ np.diag([0.99, 0.95, 0.9]) @ basis.T
    offset = rng.normal(size=size)
    fixed_point = np.linalg.solve(np.eye(size) - operator, offset)
    state = rng.normal(size=size)
    # three modes need four changes in their span, and the first change also carries the
    # decayed part: five changes (six states) are exact
    extrapolator = Extrapolator(5, starts)
    for _ in range(6):
        extrapolator.add(state.reshape(9, n_cells))
        state = operator @ state + offset
    result, done = extrapolator.extrapolate()
    # Each lattice minimises its own part of the combined change; the slow modes restricted to
    # a lattice stay independent, so the same weights (those that annihilate 0.99, 0.95, 0.9)
    # are optimal there and both lattices land on the fixed point.
    assert done.all()
    last_error = np.abs(extrapolator.states[-1].ravel() - fixed_point).max()
    assert last_error > 0.1
    # exact in exact arithmetic; the weights (sum |gamma| ~ 1e5 for modes this slow) amplify
    # the rounding of the Gram matrix, measured 3e-6 of the last error
    np.testing.assert_allclose(result.ravel(), fixed_point, rtol=0, atol=1e-4 * last_error)


def test_extrapolated_solve_reaches_the_plain_answer_in_fewer_steps(taichi_cpu):
    import lbm

    mask = _network()
    config = lbm.SolverConfig(depth_lu=20.0, tolerance=1e-11, max_steps=50_000)
    plain = lbm.solve_steady(mask, config)
    extrapolated = lbm.solve_steady(mask, config.replace(extrapolation_depth=6))
    assert plain.converged and extrapolated.converged and extrapolated.extrapolations > 0
    assert extrapolated.steps < plain.steps
    scale = np.abs(plain.velocity).max()
    assert np.abs(extrapolated.velocity - plain.velocity).max() / scale < 1e-9
