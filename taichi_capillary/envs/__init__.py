"""Environments on the batched particle engine.

``ChemotaxisEnv`` is the batched core (Gymnasium vector-env semantics, torch tensors shaped
[envs, robots, ...]); ``ChemotaxisParallelEnv`` (PettingZoo) and ``ChemotaxisGymEnv``
(Gymnasium, one robot) are adapters for other RL code. The adapters import their frameworks
lazily, so the core needs neither.
"""

from taichi_capillary.envs.chemotaxis import ChemotaxisConfig, ChemotaxisEnv

__all__ = ["ChemotaxisConfig", "ChemotaxisEnv", "ChemotaxisGymEnv", "ChemotaxisParallelEnv"]


def __getattr__(name: str):
    if name in ("ChemotaxisGymEnv", "ChemotaxisParallelEnv"):
        from taichi_capillary.envs import adapters

        return getattr(adapters, name)
    raise AttributeError(name)
