"""The solver's frozen configuration (lattice units throughout)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from lbm.lattice import MAGIC_LAMBDA, depth_friction_lu, trt_rates

PRECISIONS = ("f32", "f64")


@dataclass(frozen=True)
class SolverConfig:
    """Parameters of a steady D2Q9 TRT solve. All quantities are in lattice units (dx = dt = 1)."""

    viscosity_lu: float = 0.2
    """Kinematic viscosity nu; tau = 3 nu + 1/2 (0.2 gives tau = 1.1, the reference's value)."""
    force_lu: float = 5e-6
    """Body-force density g along -y (the flow direction), Guo forcing."""
    depth_lu: float | None = None
    """Slab depth h for the depth friction -(c rho nu / h^2) u; None: pure 2-D flow."""
    friction_coefficient: float = 8.0
    """c in the depth friction: 8 approximates the slab's mid-plane, 12 its depth average."""
    magic_lambda: float = MAGIC_LAMBDA
    """TRT magic parameter Lambda; 3/16 puts half-way walls exactly where Poiseuille needs them."""
    precision: str = "f64"
    """Storage and arithmetic precision, "f32" or "f64" (populations are stored as f - w)."""
    max_steps: int = 50_000
    """Step cap; reaching it without meeting the tolerance reports converged = False."""
    tolerance: float = 1e-6
    """Steady when ||u(t) - u(t-window)|| / ||u(t)|| and the relative change of the mean flux
    over the window are both below this; 0 runs exactly max_steps."""
    check_interval_steps: int = 100
    """Window of the steady-state test, in steps."""

    def __post_init__(self) -> None:
        checks = [
            (self.viscosity_lu > 0, f"viscosity_lu must be > 0, got {self.viscosity_lu}"),
            (math.isfinite(self.force_lu),
             f"force_lu must be finite, got {self.force_lu}"),
            (self.depth_lu is None or self.depth_lu > 0,
             f"depth_lu must be > 0 or None (pure 2-D), got {self.depth_lu}"),
            (self.friction_coefficient > 0,
             f"friction_coefficient must be > 0, got {self.friction_coefficient}"),
            (self.magic_lambda > 0, f"magic_lambda must be > 0, got {self.magic_lambda}"),
            (self.precision in PRECISIONS,
             f"precision must be one of {PRECISIONS}, got {self.precision!r}"),
            (isinstance(self.max_steps, int) and self.max_steps >= 1,
             f"max_steps must be a positive integer, got {self.max_steps!r}"),
            (self.tolerance >= 0,
             f"tolerance must be >= 0 (0: run max_steps), got {self.tolerance}"),
            (isinstance(self.check_interval_steps, int) and self.check_interval_steps >= 1,
             f"check_interval_steps must be a positive integer, got {self.check_interval_steps!r}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message + "; fix the value in the solver configuration")
        omega_plus, omega_minus = trt_rates(self.viscosity_lu, self.magic_lambda)
        if not (0 < omega_plus < 2 and 0 < omega_minus < 2):
            raise ValueError(
                f"viscosity_lu={self.viscosity_lu} with magic_lambda={self.magic_lambda} gives "
                f"unstable TRT rates ({omega_plus:.3g}, {omega_minus:.3g}); use 0.01 <= nu <= 1"
            )
        if self.friction_lu >= 1:
            raise ValueError(
                f"depth friction k = {self.friction_lu:.3g} per step is too strong for explicit "
                f"LB; use a larger depth_lu (at least {math.sqrt(8 * self.viscosity_lu):.2f})"
            )

    @property
    def friction_lu(self) -> float:
        """Friction rate k = c nu / h^2 per step (0 for pure 2-D)."""
        return depth_friction_lu(self.viscosity_lu, self.depth_lu, self.friction_coefficient)

    @property
    def rates(self) -> tuple[float, float]:
        """TRT rates (omega_plus, omega_minus)."""
        return trt_rates(self.viscosity_lu, self.magic_lambda)

    def replace(self, **changes) -> SolverConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
