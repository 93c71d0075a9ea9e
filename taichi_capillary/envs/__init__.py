"""Environments on the batched particle engine.

``ChemotaxisEnv`` is the batched core (Gymnasium vector-env semantics, torch tensors shaped
[envs, robots, ...]); ``ChemotaxisParallelEnv`` (PettingZoo) and ``ChemotaxisGymEnv``
(Gymnasium, one robot) are adapters for other RL code; ``ChemotaxisVectorEnv`` is a
Gymnasium ``VectorEnv`` with one robot per sub-environment over the batched engine. The adapters
import their frameworks lazily, so the core needs neither. ``Action`` names the four actions;
``factory.make_env`` / ``make_engine`` build the core (and its particle engine) for a scene.
"""

from taichi_capillary.envs.chemotaxis import Action, ChemotaxisConfig, ChemotaxisEnv
from taichi_capillary.envs.factory import engine_factory, make_engine, make_env

__all__ = ["Action", "ChemotaxisConfig", "ChemotaxisEnv", "ChemotaxisGymEnv",
           "ChemotaxisParallelEnv", "ChemotaxisVectorEnv", "engine_factory", "make_engine",
           "make_env"]


def __getattr__(name: str):
    if name in ("ChemotaxisGymEnv", "ChemotaxisParallelEnv"):
        from taichi_capillary.envs import adapters

        return getattr(adapters, name)
    if name == "ChemotaxisVectorEnv":
        from taichi_capillary.envs import vector

        return vector.ChemotaxisVectorEnv
    raise AttributeError(name)
