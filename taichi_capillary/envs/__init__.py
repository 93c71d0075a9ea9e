"""Environments on the batched particle engine.

``ChemotaxisEnv`` is the batched core (Gymnasium vector-env semantics, torch tensors shaped
[envs, robots, ...]); ``ChemotaxisParallelEnv`` (PettingZoo) and ``ChemotaxisGymEnv``
(Gymnasium, one robot) are adapters for other RL code; ``ChemotaxisVectorEnv`` is a
Gymnasium ``VectorEnv`` with one robot per sub-environment over the batched engine. ``Action``
names the four actions; ``factory.make_env`` / ``make_engine`` build the core (and its particle
engine) for a scene.

Importing this package is light: every name above is loaded when first used (the core imports
torch and Taichi, the adapters their frameworks), and the Gymnasium id
``taichi_capillary/Chemotaxis-v0`` is registered (``registration``) when gymnasium is installed,
so ``gymnasium.make`` and ``gymnasium.make_vec`` find it.
"""

from taichi_capillary.envs.registration import ENV_ID, register_envs

__all__ = ["ENV_ID", "Action", "ChemotaxisConfig", "ChemotaxisEnv", "ChemotaxisGymEnv",
           "ChemotaxisParallelEnv", "ChemotaxisVectorEnv", "engine_factory", "make_engine",
           "make_env"]

_LAZY = {
    "Action": "chemotaxis", "ChemotaxisConfig": "chemotaxis", "ChemotaxisEnv": "chemotaxis",
    "engine_factory": "factory", "make_engine": "factory", "make_env": "factory",
    "ChemotaxisGymEnv": "adapters", "ChemotaxisParallelEnv": "adapters",
    "ChemotaxisVectorEnv": "vector",
}

register_envs()


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'taichi_capillary.envs' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f"taichi_capillary.envs.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
