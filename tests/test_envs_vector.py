"""The Gymnasium vector environment: Gymnasium's checks, autoreset step by step against Gymnasium's
own SyncVectorEnv, bit-reproducible seeds, transitions equal to the batched core.

Gymnasium 1.x has no ``check_env`` for vector environments, so the contract is checked with the
pieces it does offer: the passive space and observation checks (warnings made errors),
``data_equivalence`` / ``data_shares_objects``, its ``SyncVectorEnv`` (the reference autoreset
implementation, over the one-robot ``ChemotaxisGymEnv``) and its ``RecordEpisodeStatistics``
vector wrapper as independent implementations.
"""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_space_limit, data_equivalence
from gymnasium.utils.passive_env_checker import (
    check_action_space,
    check_obs,
    check_observation_space,
    data_shares_objects,
)
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers.vector import RecordEpisodeStatistics

from taichi_capillary.envs import ChemotaxisGymEnv, ChemotaxisVectorEnv
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.envs.factory import make_env

SYSTEM = {"rbc_count": 3}  # a few red blood cells: robots and cells interact, and it stays cheap
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "vector_env_training.py"


def _task(n_robots: int = 2, decisions: int = 3) -> ChemotaxisConfig:
    return ChemotaxisConfig(n_robots=n_robots, decisions_per_episode=decisions,
                            system=dict(SYSTEM))


def _vector(scene, n_beds: int = 2, n_robots: int = 2, decisions: int = 3,
            **options) -> ChemotaxisVectorEnv:
    return ChemotaxisVectorEnv(scene, _task(n_robots, decisions), n_beds=n_beds, **options)


def _action_rows(seed: int, n_steps: int, num_envs: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 4, size=(n_steps, num_envs))


def _without_wall_times(info: dict) -> dict:
    """Infos without the episodes' wall-clock durations (the one output that is not simulated)."""
    info = dict(info)
    for key in ("episode",):
        if key in info:
            info[key] = {k: v for k, v in info[key].items() if k != "t"}
    if "final_info" in info:
        info["final_info"] = _without_wall_times(info["final_info"])
    return info


def _rollout(env: ChemotaxisVectorEnv, seed: int, actions: np.ndarray) -> list:
    observation, info = env.reset(seed=seed)
    steps = [(observation, _without_wall_times(info))]
    for row in actions:
        *outputs, info = env.step(row)
        steps.append((*outputs, _without_wall_times(info)))
    return steps


def test_spaces_and_outputs_pass_gymnasiums_checks(default_scene, taichi_cpu) -> None:
    env = _vector(default_scene, n_beds=2, n_robots=3, decisions=3)
    assert isinstance(env, VectorEnv)
    assert env.num_envs == 6
    assert isinstance(env.metadata["autoreset_mode"], AutoresetMode)
    assert env.observation_space == batch_space(env.single_observation_space, 6)
    assert env.action_space == batch_space(env.single_action_space, 6)
    assert env.observation_space.shape == (6, 1) and env.action_space.nvec.tolist() == [4] * 6
    np.testing.assert_array_equal(env.bed_index, [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(env.robot_index, [0, 1, 2, 0, 1, 2])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Gymnasium's checks report problems as warnings
        for space in (env.single_observation_space, env.observation_space):
            check_observation_space(space)
            check_space_limit(space, "observation")
        for space in (env.single_action_space, env.action_space):
            check_action_space(space)
            check_space_limit(space, "action")
        observation, info = env.reset(seed=1)
        check_obs(observation, env.observation_space, "reset")
        assert isinstance(info, dict) and info["distance_um"].shape == (6,)
        previous = (observation, info)
        for _ in range(7):  # two episode ends (NEXT_STEP: steps 3 and 7 reset)
            outputs = env.step(env.action_space.sample())
            observation, reward, terminated, truncated, info = outputs
            check_obs(observation, env.observation_space, "step")
            assert observation in env.observation_space
            assert reward.shape == (6,) and reward.dtype == np.float64
            for flags in (terminated, truncated):
                assert flags.shape == (6,) and flags.dtype == np.bool_
            assert info["distance_um"].dtype == np.float64
            assert bool((info["distance_um"] >= 0).all())
            assert not data_shares_objects(previous, outputs)  # returned data is never reused
            previous = outputs
    env.close()
    assert env.closed


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_autoreset_matches_gymnasiums_sync_vector_env_step_by_step(default_scene, taichi_cpu,
                                                                  mode: AutoresetMode) -> None:
    # One robot per bed: sub-environment k is bed k, and Gymnasium's own SyncVectorEnv over
    # one-robot ChemotaxisGymEnv copies (seeded per bed) is the reference implementation.
    task = _task(n_robots=1, decisions=3)
    ours = ChemotaxisVectorEnv(default_scene, task, n_beds=3, autoreset_mode=mode,
                               episode_statistics=False)
    reference = SyncVectorEnv([lambda: ChemotaxisGymEnv(default_scene, task)] * 3,
                              autoreset_mode=mode)
    seeds = [5, 6, 7]
    observation, _ = ours.reset(seed=seeds)
    expected, _ = reference.reset(seed=seeds)
    assert data_equivalence(observation, expected, exact=True)
    everything = np.ones(3, dtype=bool)
    truncations = []
    for step, row in enumerate(_action_rows(0, 9, 3)):
        if mode == AutoresetMode.DISABLED and step in (3, 6):
            with pytest.raises(RuntimeError, match="reset_mask"):
                ours.step(row)
            observation, _ = ours.reset(options={"reset_mask": everything})
            expected, _ = reference.reset(options={"reset_mask": everything})
            assert data_equivalence(observation, expected, exact=True)
        *outputs, info = ours.step(row)
        *expected_outputs, expected_info = reference.step(row)
        assert data_equivalence(tuple(outputs), tuple(expected_outputs), exact=True), step
        truncations.append(bool(outputs[3].all()))
        distance = np.array([float(e.core.robot_distance_um()[0, 0]) for e in reference.envs])
        np.testing.assert_array_equal(info["distance_um"], distance)
        if mode == AutoresetMode.SAME_STEP and truncations[-1]:
            for key in ("final_obs", "_final_obs", "_final_info"):
                assert data_equivalence(info[key], expected_info[key], exact=True), key
    episode_ends = {AutoresetMode.NEXT_STEP: [2, 6], AutoresetMode.SAME_STEP: [2, 5, 8],
                    AutoresetMode.DISABLED: [2, 5, 8]}[mode]
    assert [k for k, t in enumerate(truncations) if t] == episode_ends


def test_same_seed_gives_bit_identical_rollouts(default_scene, taichi_cpu) -> None:
    actions = _action_rows(3, 9, 4)  # three episode ends (two NEXT_STEP resets) on the way
    env = _vector(default_scene)
    first = _rollout(env, 17, actions)
    again = _rollout(env, 17, actions)   # the same object, reset with the same seed
    fresh = _rollout(_vector(default_scene), 17, actions)   # a new object
    assert data_equivalence(first, again, exact=True)
    assert data_equivalence(first, fresh, exact=True)
    other = _rollout(env, 18, actions)
    assert not np.array_equal(first[1][0], other[1][0])
    env.reset(seed=17)
    sampled = env.action_space.sample()
    env.reset(seed=17)
    np.testing.assert_array_equal(env.action_space.sample(), sampled)


def test_sub_environments_are_the_cores_robots_driven_directly(default_scene, taichi_cpu) -> None:
    n_beds, n_robots, decisions = 2, 3, 4
    vector = _vector(default_scene, n_beds, n_robots, decisions)
    task = _task(n_robots, decisions).without_resets()
    core = make_env(default_scene, task, n_beds, "cpu")
    vector.reset(seed=9)
    core.reset(seed=9)
    episode_end = False
    for row in _action_rows(4, 2 * decisions + 1, n_beds * n_robots):
        observation, reward, terminated, truncated, info = vector.step(row)
        if episode_end:  # NEXT_STEP: the step after the truncation starts a fresh system
            core.reset()
            np.testing.assert_array_equal(observation, 0.0)
            np.testing.assert_array_equal(reward, 0.0)
        else:
            expected = core.step(torch.as_tensor(row).reshape(n_beds, n_robots))
            grid = (vector.bed_index, vector.robot_index)  # sub-env i = [bed, robot] of the core
            np.testing.assert_array_equal(observation[:, 0], expected[0][..., 0].numpy()[grid])
            np.testing.assert_array_equal(reward, expected[1].numpy()[grid].astype(np.float64))
            np.testing.assert_array_equal(terminated, expected[2].numpy()[grid])
            np.testing.assert_array_equal(truncated, expected[3].numpy()[grid])
        torch.testing.assert_close(vector.core.engine.position_um, core.engine.position_um,
                                   rtol=0, atol=0)
        np.testing.assert_array_equal(info["distance_um"],
                                      core.robot_distance_um().numpy().reshape(-1))
        episode_end = bool(truncated.all())


def test_truncation_after_decisions_per_episode_then_the_next_step_resets(default_scene,
                                                                         taichi_cpu) -> None:
    decisions = 3
    env, twin = _vector(default_scene, decisions=decisions), _vector(default_scene,
                                                                     decisions=decisions)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    env.reset(seed=2)
    twin.reset(seed=2)
    starts = env.core.engine.reset_count.clone()
    actions = _action_rows(5, 2 * decisions + 2, env.num_envs)
    flags, distances = [], []
    for step, row in enumerate(actions):
        twin_row = row if step != decisions else (row + 1) % 4   # differs only at the reset step
        observation, reward, terminated, truncated, info = env.step(row)
        twin_outputs = twin.step(twin_row)
        assert data_equivalence(_without_wall_times(twin_outputs[4]),
                                _without_wall_times(info), exact=True)
        assert data_equivalence(twin_outputs[:4], (observation, reward, terminated, truncated),
                                exact=True), "the autoreset step must ignore its actions"
        assert not terminated.any()
        assert truncated.all() or not truncated.any()   # the sub-environments truncate together
        flags.append(bool(truncated.all()))
        distances.append(info["distance_um"])
        if step == decisions:
            np.testing.assert_array_equal(observation, np.zeros((env.num_envs, 1)))
            np.testing.assert_array_equal(reward, 0.0)
            assert (env.core.engine.reset_count - starts).tolist() == [1, 1]  # one new start
        elif step < decisions:
            assert torch.equal(env.core.engine.reset_count, starts)
    assert [k for k, f in enumerate(flags) if f] == [decisions - 1, 2 * decisions]
    assert not np.allclose(distances[decisions], distances[decisions - 1], atol=1.0)


def test_same_step_autoreset_hands_over_the_final_observation(default_scene, taichi_cpu) -> None:
    decisions = 3
    same = _vector(default_scene, decisions=decisions, autoreset_mode=AutoresetMode.SAME_STEP)
    assert same.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    next_step = _vector(default_scene, decisions=decisions)
    actions = _action_rows(6, 2 * decisions + 1, same.num_envs)
    # NEXT_STEP spends one extra step (actions[decisions], ignored) on the reset.
    next_steps = _rollout(next_step, 8, actions)
    same_steps = _rollout(same, 8, np.delete(actions, decisions, axis=0))
    end = decisions   # index of the truncating step in the rollouts (0 is the reset)
    observation, reward, _, truncated, info = same_steps[end]
    assert truncated.all()
    np.testing.assert_array_equal(observation, 0.0)   # already the next episode's first one
    np.testing.assert_array_equal(np.stack(info["final_obs"]), next_steps[end][0])
    np.testing.assert_array_equal(reward, next_steps[end][1])
    assert info["_final_obs"].all() and info["_final_info"].all()
    np.testing.assert_array_equal(info["final_info"]["distance_um"],
                                  next_steps[end][4]["distance_um"])
    np.testing.assert_array_equal(info["distance_um"], next_steps[end + 1][4]["distance_um"])
    for k in range(end + 1, 2 * decisions):
        assert data_equivalence(same_steps[k][:4], next_steps[k + 1][:4], exact=True), k
    last, expected = same_steps[2 * decisions], next_steps[2 * decisions + 1]
    assert data_equivalence(last[1:4], expected[1:4], exact=True)   # the second episode end
    np.testing.assert_array_equal(np.stack(last[4]["final_obs"]), expected[0])


def test_disabled_autoreset_needs_a_reset_of_every_sub_environment(default_scene,
                                                                  taichi_cpu) -> None:
    env = _vector(default_scene, decisions=2, autoreset_mode="Disabled")
    assert env.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, dtype=np.int64))   # never reset
    env.reset(seed=0)
    for _ in range(2):
        truncated = env.step(np.zeros(4, dtype=np.int64))[3]
    assert truncated.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        env.step(np.zeros(4, dtype=np.int64))
    with pytest.raises(ValueError, match="every sub-environment"):
        env.reset(options={"reset_mask": np.array([True, True, False, False])})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"mask": np.ones(4, dtype=bool)})
    observation, _ = env.reset(options={"reset_mask": np.ones(4, dtype=bool)})
    np.testing.assert_array_equal(observation, 0.0)
    assert not env.step(np.zeros(4, dtype=np.int64))[3].any()


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_episode_statistics_equal_gymnasiums_record_episode_statistics(default_scene, taichi_cpu,
                                                                       mode: AutoresetMode
                                                                       ) -> None:
    ours = _vector(default_scene, decisions=3, autoreset_mode=mode)
    wrapped = RecordEpisodeStatistics(_vector(default_scene, decisions=3, autoreset_mode=mode,
                                              episode_statistics=False))
    ours.reset(seed=12)
    wrapped.reset(seed=12)
    rewards, episodes = [], 0
    for row in _action_rows(7, 8, ours.num_envs):
        _, reward, _, truncated, info = ours.step(row)
        _, _, _, _, expected = wrapped.step(row)
        rewards.append(reward)
        assert ("episode" in info) == ("episode" in expected) == bool(truncated.any())
        if "episode" in info:
            episodes += 1
            np.testing.assert_array_equal(info["_episode"], expected["_episode"])
            np.testing.assert_array_equal(info["episode"]["l"], expected["episode"]["l"])
            np.testing.assert_allclose(info["episode"]["r"], expected["episode"]["r"],
                                       rtol=1e-12, atol=0)
            np.testing.assert_array_equal(info["episode"]["l"], 3)
            np.testing.assert_allclose(info["episode"]["r"], np.sum(rewards[-3:], axis=0),
                                       rtol=1e-12, atol=0)
            assert (info["episode"]["t"] >= 0).all()
    assert episodes == 2


def test_torch_outputs_equal_the_numpy_outputs_on_the_engines_device(default_scene,
                                                                      taichi_cpu) -> None:
    ours, numpy_env = _vector(default_scene, array_type="torch"), _vector(default_scene)
    observation, info = ours.reset(seed=21)
    expected, expected_info = numpy_env.reset(seed=21)
    assert isinstance(observation, torch.Tensor) and observation.device == ours.device
    assert torch.equal(observation, torch.from_numpy(expected))
    assert torch.equal(info["distance_um"], torch.from_numpy(expected_info["distance_um"]))
    for row in _action_rows(8, 5, ours.num_envs):   # an episode end and its reset step
        outputs, expected_outputs = ours.step(torch.as_tensor(row)), numpy_env.step(row)
        assert outputs[1].dtype == torch.float32   # the core's rewards, not copied to float64
        for value, reference in zip(outputs[:4], expected_outputs[:4], strict=True):
            assert isinstance(value, torch.Tensor) and value.device == ours.device
            reference = torch.from_numpy(reference)
            assert torch.equal(value.to(reference.dtype), reference)
        assert torch.equal(outputs[4]["distance_um"],
                           torch.from_numpy(expected_outputs[4]["distance_um"]))
        assert ("episode" in outputs[4]) == ("episode" in expected_outputs[4])
        if "episode" in outputs[4]:
            for key in ("r", "l"):
                assert torch.equal(outputs[4]["episode"][key],
                                   torch.from_numpy(expected_outputs[4]["episode"][key]))


def test_bad_arguments_are_rejected_with_a_way_out(default_scene, taichi_cpu) -> None:
    with pytest.raises(ValueError, match="n_beds"):
        _vector(default_scene, n_beds=0)
    with pytest.raises(ValueError, match="array_type"):
        _vector(default_scene, array_type="jax")
    with pytest.raises(ValueError, match="autoreset_mode"):
        _vector(default_scene, autoreset_mode="sometimes")
    env = _vector(default_scene)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros((2, 2), dtype=np.int64))
    with pytest.raises(ValueError, match="integers"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="integers in"):
        env.step(np.full(4, 4))
    with pytest.raises(ValueError, match="one seed per bed"):
        env.reset(seed=[1, 2, 3])


def test_example_trains_a_policy_on_the_vector_env(default_scene, taichi_cpu) -> None:
    spec = importlib.util.spec_from_file_location("vector_env_training", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    torch.manual_seed(0)
    initial = torch.nn.Sequential(torch.nn.Linear(1, 32), torch.nn.Tanh(),
                                  torch.nn.Linear(32, 4))   # the example's policy at seed 0
    result = example.main(["--iterations", "2", "--beds", "2", "--robots", "2",
                           "--decisions", "3", "--seed", "0"], scene=default_scene)
    returns = result["mean_returns"]
    assert len(returns) == 2 and all(np.isfinite(r) and r >= 0 for r in returns)
    changed = [not torch.equal(a, b) for a, b in zip(result["policy"].parameters(),
                                                     initial.parameters(), strict=True)]
    assert any(changed), "two policy-gradient steps must change the policy"


def test_core_reset_with_one_seed_per_environment_runs_each_as_alone(default_scene,
                                                                     taichi_cpu) -> None:
    task = _task(n_robots=2, decisions=50).without_resets()
    pair = make_env(default_scene, task, 2, "cpu")
    alone = [make_env(default_scene, task, 1, "cpu") for _ in range(2)]
    pair.reset(seed=[11, 4])
    for env, seed in zip(alone, (11, 4), strict=True):
        env.reset(seed=[seed])
    actions = torch.as_tensor(_action_rows(6, 5, 4)).reshape(5, 2, 2)
    for row in actions:
        pair.step(row)
        for k, env in enumerate(alone):
            env.step(row[k:k + 1])
    for k, env in enumerate(alone):
        torch.testing.assert_close(pair.engine.position_um[k], env.engine.position_um[0],
                                   rtol=0, atol=0)
    assert not torch.equal(pair.engine.position_um[0], pair.engine.position_um[1])
    with pytest.raises(ValueError, match="one seed per environment"):
        pair.reset(seed=[1, 2, 3])
