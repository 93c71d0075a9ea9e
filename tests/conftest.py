"""Shared fixtures: Taichi is initialised once per test session on the CPU."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def taichi_cpu():
    """Initialise Taichi on the CPU (two threads, like CI) for tests that launch kernels."""
    from taichi_capillary.runtime import init_taichi

    return init_taichi("cpu", threads=2)


@pytest.fixture(scope="session")
def default_flow(taichi_cpu):
    """The default bed's steady flow with the default settings (depth friction on, f64, CPU).

    Solved once per session (about 10 s on two cores); skipped while the built-in bed
    (``taichi_capillary.geometry.resolve_geometry``) is not available.
    """
    from taichi_capillary import geometry
    from taichi_capillary.flow import solve_flow

    if not hasattr(geometry, "resolve_geometry"):
        pytest.skip("taichi_capillary.geometry.resolve_geometry (the default bed) is not there yet")
    return solve_flow(geometry.resolve_geometry(None), precision="f64")


@pytest.fixture(scope="session")
def default_scene(default_flow, taichi_cpu):
    """The built-in bed with its default flow and the chemical field of the source (119, 175)."""
    from taichi_capillary.field import FieldConfig, compute_field
    from taichi_capillary.geometry import Geometry
    from taichi_capillary.scene import Scene, SceneConfig

    geometry = Geometry(default_flow.mask.astype("uint8"), float(default_flow.dx_um), "default")
    field = compute_field(geometry, FieldConfig())
    return Scene(geometry=geometry, flow=default_flow, field=field, config=SceneConfig())
