"""Two-grid warm starts: the coarse lattice, its scaling, and the answer of the fine re-solve."""

from __future__ import annotations

import numpy as np
import pytest


def _network() -> np.ndarray:
    """Two vertical channels (periodic in y) joined by a wide and a narrow cross link."""
    mask = np.zeros((48, 24), dtype=np.uint8)
    mask[:, 2:8] = 1
    mask[:, 14:20] = 1
    mask[20:26, 2:20] = 1
    mask[30:34, 8:14] = 1
    return mask


def test_coarsen_mask_keeps_blocks_at_least_half_fluid():
    from lbm.twogrid import coarsen_mask

    rng = np.random.default_rng(5)
    fine = (rng.random((12, 10)) < 0.5).astype(np.uint8)
    expected = np.zeros((6, 5), dtype=np.uint8)
    for j in range(6):
        for i in range(5):
            expected[j, i] = fine[2 * j:2 * j + 2, 2 * i:2 * i + 2].sum() >= 2
    assert np.array_equal(coarsen_mask(fine), expected)
    with pytest.raises(ValueError, match="multiples"):
        coarsen_mask(np.ones((5, 4)))


def test_coarse_settings_keep_the_friction_rate_and_the_lattice_velocity(taichi_cpu):
    import lbm
    from lbm.twogrid import coarse_settings, coarsen_mask

    config = lbm.SolverConfig(depth_lu=12.0, tolerance=1e-10, max_steps=60_000)
    coarse = coarse_settings(config)
    assert coarse.friction_lu == pytest.approx(config.friction_lu, rel=1e-12)
    assert coarse.viscosity_lu == pytest.approx(config.viscosity_lu / 4)
    channel = np.zeros((8, 40), dtype=np.uint8)
    channel[:, 4:36] = 1  # 32 cells wide, 16 on the coarse lattice
    fine = lbm.solve_steady(channel, config)
    rough = lbm.solve_steady(coarsen_mask(channel), coarse)
    # the same Brinkman-Poiseuille profile in lattice velocity: the coarse cell against the
    # mean of the two fine cells it covers (measured: 0.1 % apart in the middle, 2.9 % at the
    # walls), and the same mean velocity (measured 0.4 % apart)
    pairs = 0.5 * (fine.velocity[0, 4:36:2, 1] + fine.velocity[0, 5:36:2, 1])
    assert rough.velocity[0, 2:18, 1] == pytest.approx(pairs, rel=3.5e-2)
    assert rough.velocity[0, 2:18, 1].mean() == pytest.approx(pairs.mean(), rel=1e-2)


def test_two_grid_resolve_after_adding_a_disc_equals_the_cold_solve(taichi_cpu):
    import lbm
    from lbm.twogrid import coarse_settings, coarsen_mask, resolve_steady_batch_two_grid

    free_mask = _network()
    config = lbm.SolverConfig(depth_lu=20.0, tolerance=1e-11, max_steps=50_000)
    free = lbm.solve_steady(free_mask, config, keep_populations=True)
    coarse_free = lbm.solve_steady(coarsen_mask(free_mask), coarse_settings(config),
                                   keep_populations=True)
    masks = np.stack([lbm.add_discs(free_mask, [[5.0, 10.0]], 2.2),
                      lbm.add_discs(free_mask, [[17.0, 40.0]], 1.6)])
    fine, coarse = resolve_steady_batch_two_grid(free, coarse_free, masks, config)
    cold = lbm.solve_steady_batch(masks, config)
    for b in range(2):
        assert fine[b].converged and cold[b].converged and coarse[b].converged
        scale = np.abs(cold[b].velocity).max()
        assert np.abs(fine[b].velocity - cold[b].velocity).max() / scale < 1e-9
        assert fine[b].mean_flux / free.mean_flux < 0.95  # the disc does block
