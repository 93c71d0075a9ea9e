"""Warm re-solves after a change of the mask: state transfer, warm == cold, batches."""

from __future__ import annotations

import numpy as np
import pytest


def _network() -> np.ndarray:
    """Two vertical channels (periodic in y) joined by a wide and a narrow cross link."""
    mask = np.zeros((48, 24), dtype=np.uint8)
    mask[:, 2:8] = 1
    mask[:, 14:19] = 1
    mask[20:25, 2:19] = 1
    mask[30:33, 8:14] = 1
    return mask


def _with_disc(mask: np.ndarray, j: float, i: float, radius: float) -> np.ndarray:
    jj, ii = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    out = mask.copy()
    out[(jj - j) ** 2 + (ii - i) ** 2 <= radius**2] = 0
    return out


def test_periodic_components_join_regions_across_the_y_seam():
    from lbm import periodic_components

    mask = np.zeros((6, 7), dtype=np.uint8)
    mask[:2, 1] = 1  # rows 0-1 ...
    mask[4:, 2] = 1  # ... meet rows 4-5 diagonally across the seam (row 5 -> row 0)
    mask[2, 5] = 1  # an isolated cell
    mask[0, 6] = mask[5, 6] = 1  # a column that touches itself across the seam only
    labels, count = periodic_components(mask)
    assert count == 3
    assert labels[0, 1] == labels[5, 2] and labels[0, 6] == labels[5, 6]
    assert len({labels[0, 1], labels[2, 5], labels[0, 6]}) == 3
    assert np.all((labels > 0) == (mask > 0))


def test_transfer_drops_new_walls_fills_new_fluid_at_rest_and_restores_cold_mass():
    from lbm import periodic_components, transfer_populations
    from lbm.lattice import WEIGHTS

    rng = np.random.default_rng(11)
    old = _network()
    new = _with_disc(old, 8, 4, 2.2)
    new[10:12, 10:12] = 1  # new fluid touching nothing of the old fluid: its own region
    new[25, 8:10] = 1  # new fluid next to the wide cross link
    state = np.where(old[None] != 0, rng.normal(0.0, 1e-3, (9, *old.shape)), 0.0)
    out = transfer_populations(state, old, new)
    assert np.all(out[:, new == 0] == 0)
    labels, count = periodic_components(new)
    shift = out - np.where(((old != 0) & (new != 0))[None], state, 0.0)
    for label in range(1, count + 1):
        region = labels == label
        assert abs(out[:, region].sum()) < 1e-15  # the mass of a start from rest
        kept = region & (old != 0)
        if kept.any():  # kept cells moved by one uniform density shift w_q eps
            per_cell = shift[:, kept] / WEIGHTS[:, None]
            np.testing.assert_allclose(per_cell, per_cell[0, 0], rtol=0, atol=1e-15)
    added = (new != 0) & (old == 0)
    rest_density = out[:, added] / WEIGHTS[:, None]  # rest equilibrium: f_q - w_q = w_q drho
    np.testing.assert_allclose(rest_density - rest_density[:1], 0.0, rtol=0, atol=1e-15)
    # a new cell next to old fluid starts at the mean density of its old fluid neighbours
    # (plus its region's shift); a region of new cells only starts at drho = 0
    delta_rho = state.sum(axis=0)
    eps = shift[0, 24, 8] / WEIGHTS[0]
    for i in (8, 9):
        neighbours = [delta_rho[j, k] for j in (24, 25, 26) for k in (i - 1, i, i + 1)
                      if old[j, k] != 0]
        assert out[0, 25, i] / WEIGHTS[0] == pytest.approx(np.mean(neighbours) + eps, abs=1e-15)
    np.testing.assert_allclose(out[:, 10:12, 10:12], 0.0, atol=1e-18)
    assert labels[10, 10] != labels[25, 8] and labels[25, 8] == labels[24, 8]


def test_warm_resolve_after_adding_discs_equals_the_cold_solve(taichi_cpu):
    import lbm

    free_mask = _network()
    config = lbm.SolverConfig(depth_lu=20.0, tolerance=1e-11, max_steps=50_000)
    free = lbm.solve_steady(free_mask, config, keep_populations=True)
    masks = np.stack([_with_disc(free_mask, 8, 4, 2.2), _with_disc(free_mask, 40, 16, 1.6)])
    warm = lbm.resolve_steady_batch(free, masks, config)
    cold = lbm.solve_steady_batch(masks, config)
    naive = lbm.solve_steady_batch(
        masks, config, initial=np.stack([free.populations * (m != 0)[None] for m in masks]))
    for b in range(2):
        assert warm[b].converged and cold[b].converged
        scale = np.abs(cold[b].velocity).max()
        warm_error = np.abs(warm[b].velocity - cold[b].velocity).max() / scale
        assert warm_error < 1e-9  # measured 1e-14 (the tolerance bounds the change per window)
        # Without the mass correction the warm start converges elsewhere (measured 1e-7):
        assert np.abs(naive[b].velocity - cold[b].velocity).max() / scale > 100 * warm_error
        assert warm[b].mean_flux / free.mean_flux < 0.9  # the discs do block


def test_pure_2d_warm_resolve_matches_cold_once_the_period_two_mode_is_averaged(taichi_cpu):
    # Pure 2-D D2Q9 TRT keeps an undamped oscillation (u_y alternating by row and by step)
    # whose amplitude a warm start changes; the reported two-step mean does not contain it.
    import lbm

    free_mask = _network()
    config = lbm.SolverConfig(depth_lu=None, tolerance=1e-10, max_steps=100_000,
                              extrapolation_depth=8)
    free = lbm.solve_steady(free_mask, config, keep_populations=True)
    mask = _with_disc(free_mask, 8, 4, 2.2)
    warm = lbm.resolve_steady(free, mask, config)
    cold = lbm.solve_steady(mask, config)
    scale = np.abs(cold.velocity).max()
    assert np.abs(warm.velocity - cold.velocity).max() / scale < 1e-8


def test_resolve_needs_the_previous_populations(taichi_cpu):
    import lbm

    mask = _network()
    config = lbm.SolverConfig(depth_lu=20.0, tolerance=0.0, max_steps=10)
    without = lbm.solve_steady(mask, config)
    with pytest.raises(ValueError, match="keep_populations=True"):
        lbm.resolve_steady(without, mask, config)
    with_state = lbm.solve_steady(mask, config, keep_populations=True)
    with pytest.raises(ValueError, match="do not match"):
        lbm.resolve_steady_batch(with_state, np.ones((2, 8, 8)), config)
