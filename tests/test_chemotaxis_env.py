"""The chemotaxis environment: rewards follow the gradient, reset rules fire, adapters comply."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from taichi_capillary.envs.chemotaxis import ChemotaxisConfig, ChemotaxisEnv, env_seeds
from taichi_capillary.envs.factory import make_engine

QUIET = {"rbc_count": 0}


def _env(scene, n_envs: int = 1, **changes) -> ChemotaxisEnv:
    config = dataclasses.replace(ChemotaxisConfig(system=dict(QUIET)), **changes)
    env = ChemotaxisEnv(make_engine(scene, config, n_envs, "cpu"), config, scene.field)
    env.set_parameters(seeds=env_seeds(11, n_envs))
    env.reset()
    return env


def _place(env: ChemotaxisEnv, x_um: float, y_um: float, angle_rad: float) -> None:
    engine = env.engine
    engine.position_um[:, 0, 0] = x_um
    engine.position_um[:, 0, 1] = y_um
    engine.y_unwrapped_um[:, 0] = y_um
    engine.orientation_rad[:, 0] = angle_rad
    engine.positions_changed()
    env._previous.copy_(env._concentration())


@pytest.mark.parametrize(("angle", "approaching"), [(-math.pi / 2, True), (math.pi / 2, False)])
def test_reward_is_positive_towards_the_source_and_zero_away(default_scene, taichi_cpu,
                                                             angle: float,
                                                             approaching: bool) -> None:
    # The source (119, 175) um sits in the feeder at the top; the drainer at the bottom continues
    # it through the periodic seam. From (119, 6) swimming down approaches the source across
    # the seam (15 um away), swimming up goes away from it into the drainer.
    env = _env(default_scene, n_robots=1, flow_scale=0.0)
    _place(env, 119.0, 6.0, angle)
    total_reward, total_observation = 0.0, 0.0
    for _ in range(5):
        translate = torch.zeros(1, 1, dtype=torch.int64)
        observation, reward, terminated, _, _ = env.step(translate)
        total_reward += float(reward.sum())
        total_observation += float(observation.sum())
        assert not bool(terminated.any())
    if approaching:
        assert total_reward > 0 and total_observation > 0
    else:
        assert total_reward == 0.0 and total_observation < 0


def test_observation_is_weighted_change_of_the_field(default_scene, taichi_cpu) -> None:
    env = _env(default_scene, n_robots=3)
    before = env._concentration().clone()
    observation, reward, *_ = env.step(torch.full((1, 3), 3, dtype=torch.int64))
    after = env._concentration()
    torch.testing.assert_close(observation[..., 0], 100.0 * (after - before))
    torch.testing.assert_close(reward, observation[..., 0].clamp(min=0))


def test_episode_end_truncates_without_moving_the_system(default_scene, taichi_cpu) -> None:
    env = _env(default_scene, n_robots=2, decisions_per_episode=3)
    idle = torch.full((1, 2), 3, dtype=torch.int64)
    for step in range(1, 4):
        _, _, _, truncated, info = env.step(idle)
        assert bool(truncated.all()) == (step == 3)
    assert not bool(info["system_reset"].any())


def test_drift_rule_resets_only_envs_with_two_drifted_robots(default_scene, taichi_cpu) -> None:
    env = _env(default_scene, n_envs=3, n_robots=3, decisions_per_episode=1)
    engine = env.engine
    # Robots carried two periods down by the flow (unwrapped y = y - 2 H, below -0.4 x 184 um).
    engine.image[0, :2] = -2   # two robots far below: reset
    engine.image[1, :1] = -2   # one robot below: no reset
    engine.y_unwrapped_um.copy_(engine.position_um[..., 1] + engine.image * env.height_um)
    _, _, _, _, info = env.step(torch.full((3, 3), 3, dtype=torch.int64))
    assert info["system_reset"].tolist() == [True, False, False]
    assert float(env.engine.y_unwrapped_um[0, :3].min()) > 0.0  # fresh start in the upper half


def test_system_resets_after_the_configured_number_of_episodes(default_scene, taichi_cpu) -> None:
    env = _env(default_scene, n_robots=2, decisions_per_episode=2, reset_every_episodes=3)
    idle = torch.full((1, 2), 3, dtype=torch.int64)
    resets = []
    for _ in range(12):
        resets.append(bool(env.step(idle)[4]["system_reset"][0]))
    assert [k for k, r in enumerate(resets) if r] == [5, 11]


def test_bad_actions_are_rejected(default_scene, taichi_cpu) -> None:
    env = _env(default_scene, n_robots=2)
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(1, 3, dtype=torch.int64))
    with pytest.raises(ValueError, match="integers in"):
        env.step(torch.full((1, 2), 4, dtype=torch.int64))


def test_pettingzoo_parallel_api(default_scene, taichi_cpu) -> None:
    from pettingzoo.test import parallel_api_test

    from taichi_capillary.envs import ChemotaxisParallelEnv

    config = ChemotaxisConfig(n_robots=3, decisions_per_episode=5, system=dict(QUIET))
    parallel_api_test(ChemotaxisParallelEnv(default_scene, config), num_cycles=12)


def test_gymnasium_env_checker(default_scene, taichi_cpu) -> None:
    from gymnasium.utils.env_checker import check_env

    from taichi_capillary.envs import ChemotaxisGymEnv

    config = ChemotaxisConfig(decisions_per_episode=5, system=dict(QUIET))
    check_env(ChemotaxisGymEnv(default_scene, config), skip_render_check=True)


def test_distance_is_to_the_nearest_source_of_the_field(default_scene, taichi_cpu) -> None:
    from taichi_capillary.field import FieldConfig, compute_field

    sources = ((36.3, 60.0), (119.0, 180.0))
    field = compute_field(default_scene.geometry, FieldConfig(sources_um=sources, upscale=1))
    scene = dataclasses.replace(default_scene, field=field)
    env = _env(scene, n_robots=3)
    height = scene.geometry.height_um
    # near the left source; near the top one; near the top one through the periodic seam
    points = [(36.3, 63.0), (112.0, 180.0), (119.0, 3.0)]
    for k, (x_um, y_um) in enumerate(points):
        env.engine.position_um[0, k, 0] = x_um
        env.engine.position_um[0, k, 1] = y_um
    expected = torch.tensor([3.0, 7.0, 3.0 + height - 180.0], dtype=torch.float64)
    torch.testing.assert_close(env.robot_distance_um()[0], expected)


def test_env_needs_the_field_not_a_height(default_scene, taichi_cpu) -> None:
    config = ChemotaxisConfig(n_robots=1, system=dict(QUIET))
    engine = make_engine(default_scene, config, 1, "cpu")
    with pytest.raises(TypeError, match="scene.field"):
        ChemotaxisEnv(engine, config, default_scene.geometry.height_um)
