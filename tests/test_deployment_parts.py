"""Members deployed together in one engine (``deploy_policy_parts``, ``deploy_members``'s
engine groups) give each part, bit for bit, what deploying that part alone gives; the learned
policy's deployment path samples the actions of ``model.act``."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from rl import PopulationActorCritic
from taichi_capillary.config import to_dict
from taichi_capillary.deployment.policies import PREFETCH_CALLS
from taichi_capillary.deployment.runner import DeployConfig, deploy_policy, deploy_policy_parts
from taichi_capillary.deployment.service import learned_group
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.envs.factory import engine_factory
from taichi_capillary.training import TrainConfig

TASK = ChemotaxisConfig(n_robots=3, system={"rbc_count": 4})


def _checkpoint(folder, member: int, seed: int, radius_um: float = TASK.radius_um):
    """A member checkpoint with fresh weights whose head is scaled up, so that the actions
    depend on the observations; its task has robots of ``radius_um``."""
    model = PopulationActorCritic(population=1, observation_dim=1, n_actions=4, seeds=[seed])
    state = model.member_state_dict(0)
    state["actor.weights.2"] = state["actor.weights.2"] * 50.0
    config = to_dict(TrainConfig(task=TASK))
    config["task"]["radius_um"] = radius_um
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"member_{member:03d}.pt"
    torch.save({"state_dict": state, "member": member, "seed": seed, "config": config}, path)
    return path


def test_learned_policy_samples_the_actions_of_model_act(tmp_path) -> None:
    from rl import ACTION_STREAM, derive_seed, member_generators

    paths = [_checkpoint(tmp_path, m, seed) for m, seed in enumerate((5, 6, 7))]
    group, _ = learned_group(paths, repeats=2, seed=4, device="cpu")
    policy = group["policy"]
    generators = member_generators([derive_seed(s, 4) for s in (5, 6, 7)], ACTION_STREAM)
    observations = torch.Generator().manual_seed(1)
    chosen = []
    # more calls than one prefetch holds, with robot counts that change between calls, so
    # that the policy's draws ahead run out in the middle of a call
    for call in range(3 * PREFETCH_CALLS):
        robots = (3, 5, 1)[call % 3]
        observation = torch.randn(6, robots, 1, generator=observations)
        actions = policy(observation)
        expected, _, _ = policy.model.act(observation.reshape(3, 2 * robots, 1), generators)
        torch.testing.assert_close(actions, expected.reshape(6, robots), rtol=0, atol=0)
        chosen.append(actions.reshape(-1))
    assert len(torch.unique(torch.cat(chosen))) == 4  # the test can fail: actions vary


def test_each_part_is_its_members_deployed_alone(default_scene, taichi_cpu, tmp_path) -> None:
    radii = [1.0, 1.4, 2.0]
    paths = [_checkpoint(tmp_path, m, seed) for m, seed in enumerate((21, 22, 23))]
    config = DeployConfig(duration_s=2.0, record_every_s=0.5, seed=3, task=TASK, repeats=2,
                          trajectory_envs=3, record_particles_every_s=0.5)
    factory = engine_factory(default_scene, "cpu")
    group, _ = learned_group(paths, config.repeats, config.seed, "cpu")
    together = deploy_policy_parts(group["policy"], "learned", [2, 1], default_scene, config,
                                   factory, progress=False, member_parameters={"radius_um": radii})
    assert len(together) == 2
    for part, members in zip(together, ([0, 1], [2]), strict=True):
        alone_group, _ = learned_group([paths[m] for m in members], config.repeats,
                                       config.seed, "cpu")
        alone = deploy_policy(alone_group["policy"], "learned", len(members), default_scene,
                              config, factory, progress=False,
                              member_parameters={"radius_um": [radii[m] for m in members]})
        assert set(part) == set(alone)
        for key in ("time_s", "distance_um", "trajectory_um"):
            assert part[key].shape == alone[key].shape, key
            np.testing.assert_array_equal(part[key], alone[key], key)
        # the trajectories of each part's own first trajectory_envs environments
        assert part["trajectory_um"].shape[1] == min(3, 2 * len(members))
        for key, values in alone["particles"].items():
            np.testing.assert_array_equal(part["particles"][key], values, key)
        assert json.dumps(part["metrics"]) == json.dumps(alone["metrics"])
        assert part["counters"] == alone["counters"]
        assert part["member_parameters"]["radius_um"] == [radii[m] for m in members]
    # the parts really are different robots: the small and the large ones move differently
    assert not np.array_equal(together[0]["distance_um"][-1, :2],
                              together[1]["distance_um"][-1, :2])


def test_block_distances_are_the_environments_distances(default_scene, taichi_cpu) -> None:
    from taichi_capillary.envs.factory import make_env

    env = make_env(default_scene, TASK, 7, "cpu")
    env.reset(seed=5)
    actions = torch.Generator().manual_seed(2)
    for _ in range(20):
        env.step(torch.randint(0, 4, (7, TASK.n_robots), generator=actions))
    whole = env.robot_distance_um()
    # all environments as one block: bit for bit the default
    torch.testing.assert_close(env.robot_distance_um(slice(0, 7)), whole, rtol=0, atol=0)
    # and a block holds the block's distances (to the last bit where the batch shape does
    # not change torch's loops, within one rounding everywhere)
    torch.testing.assert_close(env.robot_distance_um(slice(2, 5)), whole[2:5], rtol=1e-15,
                               atol=0)
    sources = env._sources.numpy()
    position = env.engine.position_um[2:5, : env.n_robots].numpy()
    dy = position[..., None, 1] - sources[:, 1]
    dy -= env.height_um * np.round(dy / env.height_um)
    reference = np.hypot(position[..., None, 0] - sources[:, 0], dy).min(axis=-1)
    np.testing.assert_allclose(env.robot_distance_um(slice(2, 5)).numpy(), reference,
                               rtol=1e-14)


def test_parts_must_be_positive(default_scene, taichi_cpu) -> None:
    config = DeployConfig(duration_s=1.0, record_every_s=0.5, task=TASK)
    with pytest.raises(ValueError, match="positive member counts"):
        deploy_policy_parts(lambda observation: None, "none", [2, 0], default_scene, config,
                            engine_factory(default_scene, "cpu"), progress=False)


def _folder_contents(folder) -> dict:
    """Every dataset and attribute of the batch folders' deploy.h5 and their summary.json."""
    contents = {}
    for path in sorted(folder.glob("batch_*/*")):
        key = str(path.relative_to(folder))
        if path.suffix == ".json":
            contents[key] = json.loads(path.read_text())
        elif path.suffix == ".h5":
            with h5py.File(path, "r") as handle:
                handle.visititems(lambda name, item, key=key: contents.__setitem__(
                    f"{key}/{name}", item[...].tobytes() if isinstance(item, h5py.Dataset)
                    else None))
                contents[f"{key}/attrs"] = {k: str(v) for k, v in handle.attrs.items()}
    return contents


def test_batches_deployed_in_one_engine_are_those_deployed_alone(default_scene, taichi_cpu,
                                                                 tmp_path) -> None:
    from taichi_capillary.sweeps import sweep_config
    from taichi_capillary.sweeps.shard import deploy_members

    sweep = sweep_config("tiny")  # 3 robots and 4 RBCs, 2-s deployments
    assert (sweep.task.n_robots, sweep.task.system["rbc_count"]) == (3, 4)
    run = tmp_path / "train"
    for member, (seed, radius) in enumerate(((31, 0.9), (32, 1.4), (33, 2.2))):
        _checkpoint(run / "checkpoints", member, seed, radius_um=radius)
    results, contents = {}, {}
    for label, engine_members in (("alone", 1), ("pairs", 2), ("together", None)):
        results[label] = deploy_members(sweep, run, tmp_path / label, default_scene, "cpu",
                                        batch_members=1, engine_members=engine_members)
        contents[label] = _folder_contents(tmp_path / label)
    assert len(list((tmp_path / "together").glob("batch_*"))) == 3
    assert contents["together"] == contents["alone"] == contents["pairs"]
    assert results["together"] == results["alone"]
    policies = results["together"]["policies"]
    assert [policies[f"member_{m:03d}"]["radius_um"] for m in range(3)] == [0.9, 1.4, 2.2]
    # an interrupted shard: only the batch without a summary is deployed again, and the same
    (tmp_path / "together" / "batch_001" / "summary.json").unlink()
    kept = (tmp_path / "together" / "batch_000" / "deploy.h5").stat().st_mtime_ns
    again = deploy_members(sweep, run, tmp_path / "together", default_scene, "cpu",
                           batch_members=1)
    assert (tmp_path / "together" / "batch_000" / "deploy.h5").stat().st_mtime_ns == kept
    assert again == results["alone"]
    assert _folder_contents(tmp_path / "together") == contents["alone"]
    with pytest.raises(ValueError, match="engine_members"):
        deploy_members(sweep, run, tmp_path / "never", default_scene, "cpu", engine_members=0)
