"""The environments as people install and find them: the Gymnasium id, ``gymnasium.make`` and
``gymnasium.make_vec``, a light ``import taichi_capillary.envs``, and errors that name the
``gym`` extra when a framework is missing."""

from __future__ import annotations

import subprocess
import sys

import gymnasium
import numpy as np
import pytest

from taichi_capillary.envs import ENV_ID, ChemotaxisGymEnv, ChemotaxisVectorEnv
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.envs.registration import make_vector_env

SYSTEM = {"rbc_count": 3}  # a few red blood cells: cheap, and the robots still meet them


def _task(n_robots: int = 1, decisions: int = 3) -> ChemotaxisConfig:
    return ChemotaxisConfig(n_robots=n_robots, decisions_per_episode=decisions,
                            system=dict(SYSTEM))


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=False)


def test_import_registers_the_id_without_taichi_or_torch() -> None:
    result = _run("import sys, gymnasium, taichi_capillary.envs as envs\n"
                  "assert envs.ENV_ID in gymnasium.registry, 'not registered'\n"
                  "heavy = [m for m in ('taichi', 'torch') if m in sys.modules]\n"
                  "assert not heavy, heavy\n"
                  "print(gymnasium.spec(envs.ENV_ID).vector_entry_point)")
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "taichi_capillary.envs.registration:make_vector_env"
    assert "[Taichi]" not in result.stdout + result.stderr


def test_gymnasium_make_gives_the_one_robot_env_and_steps(default_scene, taichi_cpu) -> None:
    env = gymnasium.make(ENV_ID, scene=default_scene, config=_task(decisions=2))
    assert isinstance(env.unwrapped, ChemotaxisGymEnv)
    assert env.spec.id == ENV_ID
    observation, info = env.reset(seed=3)  # through Gymnasium's passive checker
    assert observation.shape == (1,) and observation.dtype == np.float32
    assert env.observation_space.contains(observation)
    observation, reward, terminated, truncated, info = env.step(0)
    assert env.observation_space.contains(observation)
    assert reward >= 0.0 and not terminated and not truncated
    *_, truncated, _ = env.step(env.action_space.sample())
    assert truncated  # the task's own episode length (2 decisions)
    env.close()


def test_gymnasium_make_vec_gives_the_batched_vector_env(default_scene, taichi_cpu) -> None:
    envs = gymnasium.make_vec(ENV_ID, num_envs=4, scene=default_scene, config=_task(2))
    assert isinstance(envs, ChemotaxisVectorEnv)
    assert (envs.n_beds, envs.n_robots, envs.num_envs) == (2, 2, 4)
    observations, infos = envs.reset(seed=0)
    assert observations.shape == (4, 1)
    observations, rewards, terminated, truncated, infos = envs.step(np.zeros(4, dtype=np.int64))
    assert observations.shape == (4, 1) and rewards.shape == (4,)
    assert infos["distance_um"].shape == (4,)
    envs.close()


def test_make_vec_splits_sub_environments_into_beds() -> None:
    with pytest.raises(ValueError, match="multiple of 10"):
        make_vector_env(num_envs=15)  # beds of the task's 10 robots
    with pytest.raises(ValueError, match="multiple of 4"):
        make_vector_env(num_envs=6, robots_per_bed=4)


@pytest.mark.parametrize(("hidden", "build"), [
    ("gymnasium", "from taichi_capillary.envs import ChemotaxisVectorEnv"),
    ("gymnasium", "from taichi_capillary.envs import ChemotaxisGymEnv; ChemotaxisGymEnv()"),
    ("pettingzoo", "from taichi_capillary.envs import ChemotaxisParallelEnv; "
                   "ChemotaxisParallelEnv()"),
])
def test_a_missing_framework_names_the_gym_extra(hidden: str, build: str) -> None:
    result = _run(f"import sys; sys.modules[{hidden!r}] = None\n"
                  "import importlib.util\n"
                  "find = importlib.util.find_spec\n"
                  f"importlib.util.find_spec = lambda n, *a: None if n == {hidden!r} "
                  "else find(n, *a)\n"
                  f"{build}")
    assert result.returncode != 0
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError") and hidden in last, last
    assert "taichi-capillary[gym]" in last, last
