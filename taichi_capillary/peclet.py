"""Péclet numbers of the robots and of the chemical (docs/model.md#units, #sweeps).

Definitions (σ = 2a is the body length, v = n·σ the swim speed for n body lengths per second):

* translational diffusion ``D_t = kT / (6π μ a)``, rotational ``D_r = kT / (8π μ a³)``,
  with ``kT = k_B T`` (T = 310.15 K gives 4.282e-21 J);
* translational Péclet ``Pe_t = v σ / D_t`` (swimming one body length vs diffusing it);
* rotational Péclet ``Pe_r = v / (σ D_r)`` (body lengths swum per rotational decorrelation time),
  which equals ``n / D_r``;
* chemical Péclet ``Pe_c = u L / D`` for a flow speed u over a length L, with the glucose-like
  diffusivity D = 7.7e-10 m²/s by default.

On the Pe = 1 lines in the (radius, speed) plane: ``n_t(a) = D_t / σ²`` and ``n_r(a) = D_r``
(body lengths per second), returned by :func:`peclet_boundary_speeds`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Literal

import numpy as np

from taichi_capillary.config import require
from taichi_capillary.physics import (  # noqa: F401  (re-exported: the Péclet API names them)
    BODY_TEMPERATURE_K,
    BOLTZMANN_J_PER_K,
    GLUCOSE_DIFFUSIVITY_M2_S,
    MEDIA_PA_S,
    PLASMA_VISCOSITY_PA_S,
    WATER_VISCOSITY_PA_S,
    positive_finite,
    rotational_diffusion_per_s,
    thermal_energy_j,
    translational_diffusion_um2_s,
)

_UM2 = 1e-12
PecletKind = Literal["translational", "rotational"]
"""Which robot Péclet number: swimming against translational or rotational diffusion."""


@dataclass(frozen=True)
class PecletConfig:
    """Physical constants for the Péclet numbers."""

    temperature_k: float = BODY_TEMPERATURE_K
    """Temperature in K (kT = k_B·T)."""
    chemical_diffusivity_m2_s: float = GLUCOSE_DIFFUSIVITY_M2_S
    """Diffusivity of the chemical in m²/s."""
    flow_fraction_of_swim_speed: float = 0.1
    """Mean flow speed as a fraction of the robots' swim speed (the default flow scale,
    docs/model.md#particles)."""

    def __post_init__(self) -> None:
        require(self.temperature_k > 0, f"temperature_k must be positive, got {self.temperature_k}")
        require(self.chemical_diffusivity_m2_s > 0,
                f"chemical_diffusivity_m2_s must be positive, got {self.chemical_diffusivity_m2_s}")
        require(self.flow_fraction_of_swim_speed >= 0,
                "flow_fraction_of_swim_speed must be >= 0, got "
                f"{self.flow_fraction_of_swim_speed}")


def robot_peclet(
    kind: PecletKind,
    radius_um: np.ndarray | float,
    speed_bl_per_s: np.ndarray | float,
    viscosity_pa_s: float = WATER_VISCOSITY_PA_S,
    temperature_k: float = BODY_TEMPERATURE_K,
) -> np.ndarray | float:
    """Pe_t = v·2a / D_t or Pe_r = v / (2a·D_r) with v = n·2a (n in body lengths per second).

    Both are the speed over the speed at which Pe = 1: Pe_t = n / (D_t / (2a)²), Pe_r = n / D_r.
    """
    value = (np.asarray(speed_bl_per_s, dtype=np.float64)
             / peclet_boundary_speeds(radius_um, kind, viscosity_pa_s, temperature_k))
    return value if np.ndim(value) else float(value)


translational_peclet = partial(robot_peclet, "translational")
translational_peclet.__doc__ = """Pe_t = v·2a / D_t: ``translational_peclet(radius_um,
speed_bl_per_s, viscosity_pa_s=water, temperature_k=310.15)`` (see ``robot_peclet``)."""
rotational_peclet = partial(robot_peclet, "rotational")
rotational_peclet.__doc__ = """Pe_r = v / (2a·D_r) = n / D_r: ``rotational_peclet(radius_um,
speed_bl_per_s, viscosity_pa_s=water, temperature_k=310.15)`` (see ``robot_peclet``)."""


def chemical_peclet(
    speed_um_s: np.ndarray | float,
    length_um: np.ndarray | float,
    diffusivity_m2_s: float = GLUCOSE_DIFFUSIVITY_M2_S,
) -> np.ndarray | float:
    """Pe_c = u·L / D (u in µm/s, L in µm, D in m²/s)."""
    positive_finite("diffusivity_m2_s", diffusivity_m2_s)
    value = (np.asarray(speed_um_s, dtype=np.float64) * np.asarray(length_um, dtype=np.float64)
             * _UM2 / diffusivity_m2_s)
    return value if np.ndim(value) else float(value)


def peclet_boundary_speeds(
    radii_um: Sequence[float] | np.ndarray | float,
    kind: PecletKind,
    viscosity_pa_s: float = WATER_VISCOSITY_PA_S,
    temperature_k: float = BODY_TEMPERATURE_K,
) -> np.ndarray:
    """Swim speed (body lengths per second) at which Pe = 1, for each radius.

    Translational: n = D_t / (2a)²; rotational: n = D_r. Above these speeds swimming dominates.
    """
    radii = positive_finite("radii_um", radii_um)
    if kind == "translational":
        return np.asarray(translational_diffusion_um2_s(radii, viscosity_pa_s, temperature_k)
                          / (2 * radii) ** 2)
    if kind == "rotational":
        return np.asarray(rotational_diffusion_per_s(radii, viscosity_pa_s, temperature_k))
    raise ValueError(f"kind must be 'translational' or 'rotational', got {kind!r}")


def peclet_boundary_curves(
    radii_um: Sequence[float] | np.ndarray,
    media_pa_s: dict[str, float] | None = None,
    temperature_k: float = BODY_TEMPERATURE_K,
) -> dict[tuple[str, str], np.ndarray]:
    """The Pe = 1 lines for the phase diagram: ``{(kind, medium): speeds_bl_per_s}`` over radii.

    ``kind`` is "translational" or "rotational"; media default to water and plasma.
    """
    return {
        (kind, medium): peclet_boundary_speeds(radii_um, kind, viscosity, temperature_k)
        for kind in ("translational", "rotational")
        for medium, viscosity in (media_pa_s or MEDIA_PA_S).items()
    }


@dataclass(frozen=True)
class PecletRow:
    """One line of the Péclet table."""

    medium: str
    """Medium name (water, plasma)."""
    radius_um: float
    """Robot radius a in µm."""
    speed_bl_per_s: float
    """Swim speed n in body lengths per second."""
    speed_um_s: float
    """Swim speed v = n·2a in µm/s."""
    translational_diffusion_um2_s: float
    """D_t in µm²/s."""
    rotational_diffusion_per_s: float
    """D_r in 1/s."""
    translational_peclet: float
    """Pe_t = v·2a/D_t."""
    rotational_peclet: float
    """Pe_r = v/(2a·D_r)."""


def peclet_table(
    radii_um: Sequence[float],
    speeds_bl_per_s: Sequence[float],
    media_pa_s: dict[str, float] | None = None,
    temperature_k: float = BODY_TEMPERATURE_K,
) -> list[PecletRow]:
    """All (medium, radius, speed) combinations as rows."""
    rows = []
    for medium, viscosity in (media_pa_s or MEDIA_PA_S).items():
        for radius in radii_um:
            for speed in speeds_bl_per_s:
                rows.append(PecletRow(
                    medium=medium, radius_um=float(radius), speed_bl_per_s=float(speed),
                    speed_um_s=float(speed) * 2 * float(radius),
                    translational_diffusion_um2_s=float(
                        translational_diffusion_um2_s(radius, viscosity, temperature_k)),
                    rotational_diffusion_per_s=float(
                        rotational_diffusion_per_s(radius, viscosity, temperature_k)),
                    translational_peclet=float(
                        translational_peclet(radius, speed, viscosity, temperature_k)),
                    rotational_peclet=float(
                        rotational_peclet(radius, speed, viscosity, temperature_k)),
                ))
    return rows


def hydraulic_width_um(mask: np.ndarray, dx_um: float) -> float:
    """Mean vessel width 2·A/P of a [j, i] fluid mask: fluid area over half the wall length.

    For a long straight channel of width w this is w (the two walls of length ℓ bound w·ℓ).
    The wall length counts the fluid-wall cell faces (periodic in y; the x edges count as walls),
    so oblique walls are over-counted by up to 4/π on average and the width is a lower estimate.
    """
    fluid = np.asarray(mask) > 0
    if not fluid.any():
        raise ValueError("mask has no fluid cells; cannot estimate a vessel width")
    padded = np.pad(fluid, ((0, 0), (1, 1)), constant_values=False)
    faces_x = np.count_nonzero(padded[:, 1:] != padded[:, :-1])
    faces_y = np.count_nonzero(fluid != np.roll(fluid, 1, axis=0))
    perimeter_um = (faces_x + faces_y) * dx_um
    if perimeter_um == 0:
        raise ValueError("mask has no walls; the vessel width is undefined")
    return float(2 * fluid.sum() * dx_um ** 2 / perimeter_um)
