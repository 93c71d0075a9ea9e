"""Shared fixtures: Taichi is initialised once per test session on the CPU."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def taichi_cpu():
    """Initialise Taichi on the CPU (two threads, like CI) for tests that launch kernels."""
    from taichi_capillary.runtime import init_taichi

    return init_taichi("cpu", threads=2)
