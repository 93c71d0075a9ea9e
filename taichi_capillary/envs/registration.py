"""Gymnasium registration of the chemotaxis environments (light: imports neither Taichi nor
torch, and gymnasium only where it is installed).

``ENV_ID = "taichi_capillary/Chemotaxis-v0"`` is registered when ``taichi_capillary.envs`` is
imported, or when Gymnasium is given the module in the id
(``gymnasium.make("taichi_capillary.envs:taichi_capillary/Chemotaxis-v0")``):

* ``gymnasium.make(ENV_ID, scene=None, config=None, device="cpu")`` builds a
  ``ChemotaxisGymEnv``: one robot (and the RBCs) in one bed;
* ``gymnasium.make_vec(ENV_ID, num_envs=N, scene=None, config=None, robots_per_bed=None,
  device="cpu", autoreset_mode=..., array_type="numpy", episode_statistics=True)`` builds a
  ``ChemotaxisVectorEnv`` of N sub-environments, one robot each, in one batched engine
  (:func:`make_vector_env` says how they are split into beds);
  ``vectorization_mode="sync"`` gives Gymnasium's ``SyncVectorEnv`` of N one-robot
  ``ChemotaxisGymEnv`` copies instead.

``scene`` is a ``taichi_capillary.scene.Scene`` (None: the default bed, its cached flow and the
paper's source); ``config`` a ``ChemotaxisConfig`` (None: the paper's task). Both need the
``gym`` extra: ``pip install 'taichi-capillary[gym]'``.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from typing import Any

ENV_ID = "taichi_capillary/Chemotaxis-v0"
"""Gymnasium id of the chemotaxis task (``gymnasium.make`` and ``gymnasium.make_vec``)."""
EXTRA_HINT = ("pip install 'taichi-capillary[gym]' (from a checkout: pip install -e '.[gym]'), "
              "which installs gymnasium and pettingzoo")
"""How to install the RL frameworks the adapters need, for error messages."""


def missing_framework(what: str, module: str) -> ImportError:
    """The error for ``what`` (e.g. "ChemotaxisGymEnv") needing the absent ``module``."""
    return ImportError(f"{what} needs {module}, which is not installed: {EXTRA_HINT}")


def register_envs() -> bool:
    """Register :data:`ENV_ID` with Gymnasium (once); False when gymnasium is not installed."""
    if importlib.util.find_spec("gymnasium") is None:
        return False
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="taichi_capillary.envs.adapters:ChemotaxisGymEnv",
            vector_entry_point="taichi_capillary.envs.registration:make_vector_env",
        )
    return True


def make_vector_env(num_envs: int = 10, scene: Any = None, config: Any = None,
                    robots_per_bed: int | None = None, **options: Any):
    """``ChemotaxisVectorEnv`` with ``num_envs`` sub-environments (``gymnasium.make_vec``).

    A sub-environment is one robot; the robots of a bed share its system. The beds hold
    ``robots_per_bed`` robots each; by default the task's ``n_robots`` (10 in the paper's task),
    or all ``num_envs`` robots in one bed when there are fewer. ``num_envs`` must be a multiple
    of it. ``options`` go to ``ChemotaxisVectorEnv`` (``device``, ``autoreset_mode``,
    ``array_type``, ``episode_statistics``).
    """
    from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
    from taichi_capillary.envs.vector import ChemotaxisVectorEnv

    options.pop("max_episode_steps", None)  # episodes end by the task's own truncation
    task = config if config is not None else ChemotaxisConfig()
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    per_bed = robots_per_bed or (task.n_robots if num_envs >= task.n_robots else num_envs)
    if per_bed < 1 or num_envs % per_bed:
        raise ValueError(
            f"num_envs = {num_envs} sub-environments (robots) do not fill beds of {per_bed} "
            f"robots; give num_envs as a multiple of {per_bed}, or robots_per_bed = a divisor "
            f"of {num_envs}")
    task = dataclasses.replace(task, n_robots=per_bed)
    return ChemotaxisVectorEnv(scene, task, n_beds=num_envs // per_bed, **options)
