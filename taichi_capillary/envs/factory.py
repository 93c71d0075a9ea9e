"""Building chemotaxis environments: the particle engine for a scene and a task.

Everything above the environments (training, deployment, sweeps, the adapters) builds its
engine here, so the environments never import the layers above them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from taichi_capillary.config import from_mapping
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig, ChemotaxisEnv

if TYPE_CHECKING:  # the scene (fields, flow) is imported only by whoever builds one
    from taichi_capillary.scene import Scene

EngineFactory = Callable[[ChemotaxisConfig, int], Any]
"""``factory(task, n_envs)`` -> a particle engine for ``n_envs`` environments of ``task``."""


def make_engine(scene: Scene, task: ChemotaxisConfig, n_envs: int, device: str) -> Any:
    """The particle engine for ``n_envs`` chemotaxis environments in ``scene``.

    The engine's system configuration is the task's ``system`` table with its robot count.
    """
    from taichi_capillary.particles import ParticleEngine, SystemConfig

    system = from_mapping(SystemConfig, dict(task.system), n_robots=task.n_robots)
    return ParticleEngine(system, scene.geometry, scene.flow, scene.field, n_envs=n_envs,
                          device=device)


def engine_factory(scene: Scene, device: str) -> EngineFactory:
    """``factory(task, n_envs)`` building engines in ``scene`` on ``device`` (for deployment)."""
    return lambda task, n_envs: make_engine(scene, task, n_envs, device)


def make_env(scene: Scene, task: ChemotaxisConfig, n_envs: int, device: str) -> ChemotaxisEnv:
    """A batched ``ChemotaxisEnv`` of ``n_envs`` environments of ``task`` in ``scene``."""
    return ChemotaxisEnv(make_engine(scene, task, n_envs, device), task, scene.field)
