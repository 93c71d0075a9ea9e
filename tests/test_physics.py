"""Constants, Stokes drag and Stokes–Einstein diffusion against hand-worked numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from taichi_capillary import peclet, physics
from taichi_capillary.analytic import brownian
from taichi_capillary.particles.config import SystemConfig


def test_stokes_drag_is_6_pi_mu_a_and_8_pi_mu_a_cubed() -> None:
    # a = 2 µm in water: 6π · 0.89e-3 · 2e-6 = 3.35522e-8 kg/s; 8π · 0.89e-3 · 8e-18 = 1.78945e-19
    assert physics.translational_drag_kg_s(2.0) == pytest.approx(3.35522e-8, rel=1e-5)
    assert physics.rotational_drag_kg_m2_s(2.0) == pytest.approx(1.78945e-19, rel=1e-5)


def test_diffusion_is_thermal_energy_over_drag_with_one_argument_order() -> None:
    radii = np.array([0.5, 1.4, 3.0])
    viscosity, temperature = 1.2e-3, 300.0
    kt = 1.380649e-23 * temperature
    expected_t = kt / (6 * math.pi * viscosity * radii * 1e-6) * 1e12
    expected_r = kt / (8 * math.pi * viscosity * (radii * 1e-6) ** 3)
    np.testing.assert_allclose(
        physics.translational_diffusion_um2_s(radii, viscosity, temperature), expected_t,
        rtol=1e-12)
    np.testing.assert_allclose(
        physics.rotational_diffusion_per_s(radii, viscosity, temperature), expected_r, rtol=1e-12)
    # the Péclet module and the closed forms use the same functions, not copies
    assert peclet.translational_diffusion_um2_s is physics.translational_diffusion_um2_s
    assert brownian.rotational_diffusion_per_s is physics.rotational_diffusion_per_s
    assert brownian.translational_diffusion_um2_per_s is physics.translational_diffusion_um2_s


def test_engine_config_thermal_energy_and_defaults_come_from_physics() -> None:
    config = SystemConfig()
    assert config.temperature_k == physics.BODY_TEMPERATURE_K
    assert config.viscosity_pa_s == physics.WATER_VISCOSITY_PA_S
    assert config.kt_j == pytest.approx(4.28208e-21, rel=1e-5)
    assert SystemConfig(temperature_k=0.0).kt_j == 0.0


@pytest.mark.parametrize("function", [physics.translational_diffusion_um2_s,
                                      physics.rotational_diffusion_per_s])
def test_diffusion_rejects_unphysical_inputs(function) -> None:
    with pytest.raises(ValueError, match="radius_um must be positive"):
        function(-1.0)
    with pytest.raises(ValueError, match="viscosity_pa_s must be positive"):
        function(1.0, 0.0)
    with pytest.raises(ValueError, match="temperature_k must be"):
        function(1.0, 1e-3, -5.0)
