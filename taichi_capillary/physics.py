"""Physical constants, Stokes drag and Stokes–Einstein diffusion (docs/model.md#units).

One place for the numbers used by the particle engine's configuration, the Péclet numbers, the
closed forms in ``taichi_capillary.analytic`` and the tests. Every function takes its arguments
in the same order: ``(radius_um, viscosity_pa_s, temperature_k)``.

A sphere of radius a in a fluid of viscosity μ has translational friction γ_t = 6π μ a and
rotational friction γ_r = 8π μ a³; with kT = k_B T, D_t = kT / γ_t and D_r = kT / γ_r.
"""

from __future__ import annotations

import math

import numpy as np

# The numbers live in ``constants`` (no imports: the command line's --help reads them there);
# they are re-exported here.
from taichi_capillary.constants import BODY_TEMPERATURE_K as BODY_TEMPERATURE_K
from taichi_capillary.constants import BOLTZMANN_J_PER_K as BOLTZMANN_J_PER_K
from taichi_capillary.constants import GLUCOSE_DIFFUSIVITY_M2_S as GLUCOSE_DIFFUSIVITY_M2_S
from taichi_capillary.constants import PLASMA_VISCOSITY_PA_S as PLASMA_VISCOSITY_PA_S
from taichi_capillary.constants import WATER_VISCOSITY_PA_S as WATER_VISCOSITY_PA_S

MEDIA_PA_S: dict[str, float] = {"water": WATER_VISCOSITY_PA_S, "plasma": PLASMA_VISCOSITY_PA_S}
"""The named media and their viscosities in Pa s."""

_UM = 1e-6
_UM2 = 1e-12


def positive_finite(name: str, value: np.ndarray | float) -> np.ndarray:
    """``value`` as a float64 array; a clear error if any entry is not positive and finite."""
    array = np.asarray(value, dtype=np.float64)
    if np.any(~np.isfinite(array)) or np.any(array <= 0):
        raise ValueError(f"{name} must be positive and finite, got {value}")
    return array


def _scalar_if_scalar(value: np.ndarray, *inputs: object) -> np.ndarray | float:
    return value if any(np.ndim(item) for item in inputs) else float(value)


def thermal_energy_j(temperature_k: float = BODY_TEMPERATURE_K) -> float:
    """kT = k_B·T in joules (4.282e-21 J at 310.15 K); 0 K gives 0 (no thermal noise)."""
    if not (math.isfinite(temperature_k) and temperature_k >= 0):
        raise ValueError(f"temperature_k must be a finite absolute temperature >= 0 K, "
                         f"got {temperature_k}")
    return BOLTZMANN_J_PER_K * float(temperature_k)


def translational_drag_kg_s(
    radius_um: np.ndarray | float, viscosity_pa_s: float = WATER_VISCOSITY_PA_S,
) -> np.ndarray | float:
    """Stokes translational friction γ_t = 6π μ a in kg/s (N s/m)."""
    radius = positive_finite("radius_um", radius_um) * _UM
    viscosity = positive_finite("viscosity_pa_s", viscosity_pa_s)
    return _scalar_if_scalar(6 * math.pi * viscosity * radius, radius_um, viscosity_pa_s)


def rotational_drag_kg_m2_s(
    radius_um: np.ndarray | float, viscosity_pa_s: float = WATER_VISCOSITY_PA_S,
) -> np.ndarray | float:
    """Stokes rotational friction γ_r = 8π μ a³ in kg m²/s (N m s)."""
    radius = positive_finite("radius_um", radius_um) * _UM
    viscosity = positive_finite("viscosity_pa_s", viscosity_pa_s)
    return _scalar_if_scalar(8 * math.pi * viscosity * radius ** 3, radius_um, viscosity_pa_s)


def translational_diffusion_um2_s(
    radius_um: np.ndarray | float,
    viscosity_pa_s: float = WATER_VISCOSITY_PA_S,
    temperature_k: float = BODY_TEMPERATURE_K,
) -> np.ndarray | float:
    """D_t = kT / (6π μ a) in µm²/s (0.170 µm²/s for a = 1.5 µm in water at 37 °C)."""
    drag = translational_drag_kg_s(radius_um, viscosity_pa_s)
    return thermal_energy_j(temperature_k) / drag / _UM2


def rotational_diffusion_per_s(
    radius_um: np.ndarray | float,
    viscosity_pa_s: float = WATER_VISCOSITY_PA_S,
    temperature_k: float = BODY_TEMPERATURE_K,
) -> np.ndarray | float:
    """D_r = kT / (8π μ a³) in rad²/s (0.057 1/s for a = 1.5 µm in water at 37 °C)."""
    return thermal_energy_j(temperature_k) / rotational_drag_kg_m2_s(radius_um, viscosity_pa_s)
