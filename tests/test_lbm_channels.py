"""Analytic channel flows, the stopping rule and the configuration checks of the LB solver."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_capillary import lbm_validation

# Bounds owned by the tests, at what the method achieves (measured 2026-12-16): TRT with
# Lambda = 3/16 and half-way bounce-back is exact for Poiseuille flow, so f64 errors are
# round-off and the solve's tolerance (8e-16 ... 1.4e-13 for W = 3 ... 20) and f32 errors single
# precision (9e-8 ... 7.3e-6); the Brinkman profile with depth friction is second-order accurate
# (6.8e-4, 2.7e-4, 1.5e-4 for W = 10, 30, 80).
POISEUILLE_BOUNDS = {"f64": 1e-12, "f32": 2e-5}
BRINKMAN_BOUNDS = {10: 1e-3, 30: 4e-4, 80: 2.5e-4}


@pytest.mark.parametrize("width", lbm_validation.POISEUILLE_WIDTHS)
@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_trt_poiseuille_matches_half_way_wall_profile(taichi_cpu, width, precision):
    result = lbm_validation.poiseuille_case(width, precision)
    assert result.error <= POISEUILLE_BOUNDS[precision], result


@pytest.mark.parametrize("width", lbm_validation.BRINKMAN_WIDTHS)
def test_depth_friction_channel_matches_brinkman_profile(taichi_cpu, width):
    result = lbm_validation.brinkman_case(width)
    assert result.error <= BRINKMAN_BOUNDS[width], result


def test_slab_depth_in_micrometres_gives_the_brinkman_profile_of_8_nu_over_h_squared(taichi_cpu):
    """End to end from a depth in µm: h = depth_um / dx_um lattice units and k = 8 nu / h^2,
    both computed here, not taken from the solver (a wrong coefficient or h instead of h^2
    fails)."""
    from taichi_capillary.analytic.channel_flow import brinkman_velocity, cell_centres
    from taichi_capillary.flow import solve_flow
    from taichi_capillary.geometry import Geometry

    width, dx_um, depth_um = 10, 0.5, 10.0
    mask = np.zeros((4, width + 2), dtype=np.uint8)
    mask[:, 1:1 + width] = 1
    flow = solve_flow(Geometry(mask, dx_um, "channel"), depth_um=depth_um, tolerance=1e-12,
                      max_steps=200_000)
    assert flow.converged
    depth_lu = depth_um / dx_um
    assert flow.depth_lu == pytest.approx(depth_lu, rel=1e-12)
    friction = 8.0 * flow.viscosity_lu / depth_lu**2
    expected = brinkman_velocity(cell_centres(width), width, flow.force_lu, flow.viscosity_lu,
                                 friction)
    measured = -flow.velocity_lattice[:, 1:1 + width, 1].mean(axis=0)
    error = np.abs(measured - expected).max() / expected.max()
    assert error <= BRINKMAN_BOUNDS[width], error


def test_brinkman_profile_differs_from_poiseuille_so_the_friction_test_is_sharp():
    from taichi_capillary.analytic.channel_flow import (
        brinkman_velocity,
        cell_centres,
        depth_friction,
        poiseuille_velocity,
    )

    x = cell_centres(10)
    k = depth_friction(0.2, 20.0)
    brinkman = brinkman_velocity(x, 10, 5e-6, 0.2, k)
    poiseuille = poiseuille_velocity(x, 10, 5e-6, 0.2)
    difference = np.abs(brinkman - poiseuille).max() / poiseuille.max()
    assert difference > 10 * lbm_validation.BRINKMAN_BOUND
    # and it tends to Poiseuille for vanishing friction
    np.testing.assert_allclose(brinkman_velocity(x, 10, 5e-6, 0.2, 1e-7), poiseuille, rtol=1e-4)


def test_zero_tolerance_runs_exactly_max_steps_and_reports_unconverged(taichi_cpu):
    import lbm

    config = lbm.SolverConfig(tolerance=0.0, max_steps=253)
    result = lbm.solve_steady(np.ones((3, 6), dtype=np.uint8), config)
    assert result.steps == 253
    assert not result.converged
    # the last residual covers a full window that ends on the final step
    assert result.history[-1, 0] == 253 and result.history[-2, 0] == 153


def test_step_cap_before_steady_state_reports_unconverged(taichi_cpu):
    import lbm

    config = lbm.SolverConfig(tolerance=1e-10, max_steps=300)
    result = lbm.solve_steady(np.ones((3, 40), dtype=np.uint8), config)
    assert result.steps == 300 and not result.converged and result.residual > 1e-10


def test_steady_flow_depends_only_on_force_over_viscosity(taichi_cpu):
    import lbm

    mask = np.ones((24, 20), dtype=np.uint8)  # a periodic channel with three obstacles
    mask[5:9, 3:7] = 0
    mask[14:20, 10:16] = 0
    mask[2:4, 14:18] = 0
    fields = []
    # A tiny force keeps inertia (Reynolds number ~1e-7) below the tolerance of the comparison.
    for viscosity in (0.1, 0.3):
        config = lbm.SolverConfig(viscosity_lu=viscosity, force_lu=1e-8 * viscosity,
                                  tolerance=1e-12, max_steps=100_000)
        result = lbm.solve_steady(mask, config)
        assert result.converged
        fields.append(result.velocity)
    scale = np.abs(fields[0]).max()
    # Measured 7e-8; BGK-like rates (Lambda = (tau - 1/2)^2, moving with tau) differ by 25 %.
    assert np.abs(fields[0] - fields[1]).max() / scale < 1e-6


def test_warm_start_from_steady_state_is_already_steady(taichi_cpu):
    import lbm

    mask = np.ones((4, 9), dtype=np.uint8)
    config = lbm.SolverConfig(tolerance=1e-12, max_steps=50_000)
    lattice = lbm.BatchedLattice(mask, config)
    first = lbm.solve_steady(mask, config)
    lattice.advance(first.steps)
    second = lbm.solve_steady(mask, config, initial=lattice.populations_dense()[0])
    assert second.steps <= 2 * config.check_interval_steps
    np.testing.assert_allclose(second.velocity, first.velocity, rtol=0,
                               atol=1e-11 * np.abs(first.velocity).max())


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"viscosity_lu": -1.0}, "viscosity_lu"),
        ({"precision": "f16"}, "precision"),
        ({"depth_lu": 0.0}, "depth_lu"),
        ({"depth_lu": 1.0}, "too strong"),
        ({"max_steps": 0}, "max_steps"),
        ({"tolerance": -1.0}, "tolerance"),
        ({"check_interval_steps": 99}, "even"),
        ({"stop_rule": "flux"}, "stop_rule"),
        ({"flux_tolerance": -1e-4}, "flux_tolerance"),
        ({"cut_row": -1}, "cut_row"),
        ({"extrapolation_depth": 1}, "extrapolation_depth"),
    ],
)
def test_solver_config_rejects_bad_values_with_a_hint(changes, message):
    import lbm

    with pytest.raises(ValueError, match=message):
        lbm.SolverConfig(**changes)


def test_solver_config_unknown_key_is_rejected():
    import lbm
    from taichi_capillary.config import ConfigError, from_mapping

    with pytest.raises(ConfigError, match="valid keys"):
        from_mapping(lbm.SolverConfig, {"viscosity": 0.2})


def test_batched_solve_gives_each_mask_its_own_poiseuille_profile(taichi_cpu):
    import lbm
    from taichi_capillary.analytic.channel_flow import cell_centres, poiseuille_velocity

    widths = (4, 9)
    masks = np.zeros((2, 3, 12), dtype=np.uint8)
    for b, width in enumerate(widths):
        masks[b, :, 1:1 + width] = 1  # wall columns around each channel
    config = lbm.SolverConfig(tolerance=1e-13, max_steps=100_000)
    results = lbm.solve_steady_batch(masks, config)
    assert len(results) == 2
    for result, width in zip(results, widths, strict=True):
        assert result.converged
        expected = poiseuille_velocity(cell_centres(width), width, config.force_lu,
                                       config.viscosity_lu)
        measured = -result.velocity[0, 1:1 + width, 1]
        assert np.abs(measured - expected).max() / expected.max() < POISEUILLE_BOUNDS["f64"]
        assert np.all(result.velocity[:, 1 + width:] == 0)
