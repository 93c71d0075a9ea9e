"""Shared fixtures: Taichi is initialised once per test session on the CPU. Tests marked
``cuda`` are skipped where torch sees no CUDA GPU (they run in subprocesses that initialise
Taichi on CUDA, so they never disturb the CPU session)."""

from __future__ import annotations

import pytest


def pytest_collection_modifyitems(config, items):
    from taichi_capillary.runtime import cuda_available

    if cuda_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA GPU (torch.cuda.is_available() is False)")
    for item in items:
        if item.get_closest_marker("cuda") is not None:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def taichi_cpu():
    """Initialise Taichi on the CPU (two threads, like CI) for tests that launch kernels."""
    from taichi_capillary.runtime import init_taichi

    return init_taichi("cpu", threads=2)


@pytest.fixture(scope="session")
def default_flow(taichi_cpu):
    """The default bed's steady flow with the default settings (depth friction on, f64, CPU).

    Solved once per session (about 10 s on two cores). A missing or renamed function fails
    every test that uses it (an import error, never a skip).
    """
    from taichi_capillary.flow import solve_flow
    from taichi_capillary.geometry import resolve_geometry

    return solve_flow(resolve_geometry(None), precision="f64")


@pytest.fixture(scope="session")
def default_scene(default_flow, taichi_cpu):
    """The built-in bed with its default flow and the chemical field of the source (119, 175)."""
    from taichi_capillary.field import FieldConfig, compute_field
    from taichi_capillary.geometry import Geometry
    from taichi_capillary.scene import Scene, SceneConfig

    geometry = Geometry(default_flow.mask.astype("uint8"), float(default_flow.dx_um), "default")
    field = compute_field(geometry, FieldConfig())
    return Scene(geometry=geometry, flow=default_flow, field=field, config=SceneConfig())
