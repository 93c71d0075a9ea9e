"""Péclet numbers against numbers worked out by hand from the constants of docs/model.md#units."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_capillary.peclet import (
    PLASMA_VISCOSITY_PA_S,
    WATER_VISCOSITY_PA_S,
    chemical_peclet,
    hydraulic_width_um,
    peclet_boundary_curves,
    peclet_boundary_speeds,
    peclet_table,
    rotational_diffusion_per_s,
    rotational_peclet,
    thermal_energy_j,
    translational_diffusion_um2_s,
    translational_peclet,
)


def test_thermal_energy_at_body_temperature_is_the_spec_value() -> None:
    # 1.380649e-23 J/K × 310.15 K = 4.28208e-21 J (docs/model.md#units: 4.282e-21 J).
    assert thermal_energy_j() == pytest.approx(4.28208e-21, rel=1e-5)


def test_diffusion_coefficients_for_a_1_5_um_robot_in_water() -> None:
    # D_t = 4.28208e-21 / (6π · 0.89e-3 · 1.5e-6) = 4.28208e-21 / 2.51642e-8 m²/s = 0.17017 µm²/s
    # D_r = 4.28208e-21 / (8π · 0.89e-3 · 3.375e-18) = 4.28208e-21 / 7.54925e-20 = 0.056722 1/s
    assert translational_diffusion_um2_s(1.5) == pytest.approx(0.17017, rel=1e-4)
    assert rotational_diffusion_per_s(1.5) == pytest.approx(0.056722, rel=1e-4)


def test_robot_peclet_numbers_in_water_and_plasma() -> None:
    # a = 1.5 µm, n = 2.5 BL/s: v = 7.5 µm/s, σ = 3 µm.
    # Water: Pe_t = 7.5 · 3 / 0.17017 = 132.22;  Pe_r = 2.5 / 0.056722 = 44.075.
    assert translational_peclet(1.5, 2.5) == pytest.approx(132.22, rel=1e-4)
    assert rotational_peclet(1.5, 2.5) == pytest.approx(44.075, rel=1e-4)
    # Plasma (1.2 mPa·s): the diffusivities shrink by 0.89/1.2, so Pe grows by 1.2/0.89:
    # Pe_t = 132.22 · 1.34831 = 178.28;  Pe_r = 44.075 · 1.34831 = 59.426.
    assert translational_peclet(1.5, 2.5, PLASMA_VISCOSITY_PA_S) == pytest.approx(178.28, rel=1e-4)
    assert rotational_peclet(1.5, 2.5, PLASMA_VISCOSITY_PA_S) == pytest.approx(59.426, rel=1e-4)


def test_chemical_peclet_for_glucose() -> None:
    # u = 10 µm/s, L = 10 µm: u·L = 1e-10 m²/s; / 7.7e-10 m²/s = 0.12987.
    assert chemical_peclet(10.0, 10.0) == pytest.approx(0.12987, rel=1e-4)
    # The paper's lower end 5.181e-3 corresponds to u·L = 3.989e-12 m²/s, e.g. 0.3989 µm/s × 10 µm.
    assert chemical_peclet(0.3989, 10.0) == pytest.approx(5.181e-3, rel=1e-3)


def test_boundary_speeds_give_peclet_one() -> None:
    radii = np.array([0.5, 0.9, 1.4, 1.8, 2.2, 2.6, 3.0])
    for viscosity in (WATER_VISCOSITY_PA_S, PLASMA_VISCOSITY_PA_S):
        n_t = peclet_boundary_speeds(radii, "translational", viscosity)
        n_r = peclet_boundary_speeds(radii, "rotational", viscosity)
        np.testing.assert_allclose(translational_peclet(radii, n_t, viscosity), 1.0, rtol=1e-12)
        np.testing.assert_allclose(rotational_peclet(radii, n_r, viscosity), 1.0, rtol=1e-12)
    # a = 0.5 µm in water: D_r = 4.28208e-21 / (8π · 0.89e-3 · 1.25e-19) = 1.5315 1/s, so
    # Pe_r = 1 at n = 1.5315 BL/s; D_t = 0.51050 µm²/s, so Pe_t = 1 at n = 0.51050 / 1 = 0.5105.
    assert peclet_boundary_speeds([0.5], "rotational")[0] == pytest.approx(1.5315, rel=1e-4)
    assert peclet_boundary_speeds([0.5], "translational")[0] == pytest.approx(0.51050, rel=1e-4)
    with pytest.raises(ValueError, match="kind"):
        peclet_boundary_speeds([1.0], "chemical")  # type: ignore[arg-type]
    curves = peclet_boundary_curves(radii)
    assert set(curves) == {(k, m) for k in ("translational", "rotational")
                           for m in ("water", "plasma")}
    # Plasma is more viscous, so diffusion is slower and Pe = 1 is reached at lower speed.
    np.testing.assert_allclose(curves["rotational", "plasma"] / curves["rotational", "water"],
                               0.89 / 1.2, rtol=1e-12)


def test_peclet_table_covers_every_medium_radius_and_speed() -> None:
    rows = peclet_table([1.4, 1.8], [1.0, 2.5, 4.0])
    assert len(rows) == 2 * 2 * 3
    row = next(r for r in rows if r.medium == "water" and r.radius_um == 1.8
               and r.speed_bl_per_s == 4.0)
    assert row.speed_um_s == pytest.approx(14.4)
    # a = 1.8 µm in water: 6π · 0.89e-3 · 1.8e-6 = 3.01970e-8, D_t = 4.28208e-21 / 3.01970e-8
    # m²/s = 0.141805 µm²/s; 8π · 0.89e-3 · 5.832e-18 = 1.30451e-19, D_r = 0.032825 1/s.
    # Pe_t = 14.4 · 3.6 / 0.141805 = 365.57; Pe_r = 14.4 / (3.6 · 0.032825) = 121.86.
    assert row.translational_diffusion_um2_s == pytest.approx(0.141805, rel=1e-4)
    assert row.rotational_diffusion_per_s == pytest.approx(0.032825, rel=1e-4)
    assert row.translational_peclet == pytest.approx(365.57, rel=1e-4)
    assert row.rotational_peclet == pytest.approx(121.86, rel=1e-4)
    # plasma rows: the same robot in 1.2 mPa·s, Pe larger by 1.2 / 0.89 = 1.34831
    plasma = next(r for r in rows if r.medium == "plasma" and r.radius_um == 1.8
                  and r.speed_bl_per_s == 4.0)
    assert plasma.translational_peclet == pytest.approx(365.57 * 1.34831, rel=1e-4)
    assert plasma.rotational_peclet == pytest.approx(121.86 * 1.34831, rel=1e-4)


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="radius_um"):
        translational_diffusion_um2_s(0.0)
    with pytest.raises(ValueError, match="viscosity"):
        rotational_diffusion_per_s(1.0, -1.0)


def test_hydraulic_width_of_a_straight_channel_is_its_width() -> None:
    mask = np.zeros((40, 30), dtype=np.uint8)
    mask[:, 10:22] = 1                                   # 12 cells of 0.5 µm = 6 µm, periodic
    assert hydraulic_width_um(mask, 0.5) == pytest.approx(6.0)
