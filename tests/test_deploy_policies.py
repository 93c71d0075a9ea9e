"""Learned policies in deployment: members are independent of each other, and each one sees its
observations through its own frozen normalisation statistics."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch

from rl import PopulationActorCritic
from taichi_capillary.config import to_dict
from taichi_capillary.deployment.runner import DeployConfig
from taichi_capillary.deployment.service import deploy_groups, learned_group
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.training import TrainConfig

TASK = ChemotaxisConfig(n_robots=3, system={"rbc_count": 0})


def _checkpoint(tmp_path, member: int, seed: int, normaliser: dict | None = None,
                sharpen: float = 1.0, name: str | None = None):
    """A member checkpoint with freshly initialised weights; ``sharpen`` scales the actor head
    so that the actions depend strongly on the observation."""
    model = PopulationActorCritic(population=1, observation_dim=1, n_actions=4, seeds=[seed])
    state = model.member_state_dict(0)
    state["actor.weights.2"] = state["actor.weights.2"] * sharpen
    payload = {"state_dict": state, "member": member, "seed": seed,
               "config": to_dict(TrainConfig(task=TASK))}
    if normaliser is not None:
        payload["observation_normaliser"] = normaliser
    path = tmp_path / (name or f"member_{member:03d}.pt")
    torch.save(payload, path)
    return path


def _observations(members: int, repeats: int, steps: int) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(7)
    return [torch.randn(members * repeats, TASK.n_robots, 1, generator=generator) * 2.0
            for _ in range(steps)]


def test_member_actions_do_not_depend_on_the_members_deployed_beside_it(tmp_path) -> None:
    paths = [_checkpoint(tmp_path, member, seed) for member, seed in enumerate((11, 12, 13))]
    repeats, steps = 2, 6
    alone, _ = learned_group([paths[1]], repeats, seed=4, device="cpu")
    together, _ = learned_group(paths, repeats, seed=4, device="cpu")
    for observation in _observations(3, repeats, steps):
        block = slice(repeats, 2 * repeats)  # member 1's environments (member-major order)
        together_actions = together["policy"](observation)
        alone_actions = alone["policy"](observation[block])
        torch.testing.assert_close(together_actions[block], alone_actions, rtol=0, atol=0)


def test_member_distances_do_not_depend_on_the_members_deployed_beside_it(
        default_scene, taichi_cpu, tmp_path) -> None:
    paths = [_checkpoint(tmp_path, member, seed, sharpen=50.0)
             for member, seed in enumerate((21, 22))]
    config = DeployConfig(duration_s=1.0, record_every_s=0.5, seed=3, task=TASK)
    series = {}
    for label, chosen in (("alone", [paths[1]]), ("together", paths)):
        group, _ = learned_group(chosen, 1, config.seed, "cpu")
        deploy_groups({"learned": group}, default_scene, config, "cpu", tmp_path / label,
                      progress=False)
        with h5py.File(tmp_path / label / "deploy.h5", "r") as handle:
            series[label] = handle["learned/distance_um"][...]
    np.testing.assert_array_equal(series["together"][:, 1], series["alone"][:, 0])


def _stats(mean: float, variance: float, clip: float = 3.0, eps: float = 1e-8) -> dict:
    return {"count": 400.0, "mean": [mean], "variance": [variance], "clip": clip, "eps": eps}


def test_checkpoint_with_normaliser_acts_on_normalised_observations(tmp_path) -> None:
    stats = _stats(mean=0.5, variance=0.04)
    with_stats = _checkpoint(tmp_path, 0, 31, normaliser=stats, sharpen=1000.0, name="a.pt")
    raw = _checkpoint(tmp_path, 0, 31, sharpen=1000.0, name="b.pt")
    plain = _checkpoint(tmp_path, 1, 32, sharpen=1000.0, name="c.pt")
    normalised_policy, _ = learned_group([with_stats, plain], 1, seed=9, device="cpu")
    reference, _ = learned_group([raw], 1, seed=9, device="cpu")
    reference_plain, _ = learned_group([plain], 1, seed=9, device="cpu")
    for observation in _observations(2, 1, 5):
        scale = np.sqrt(stats["variance"][0] + stats["eps"])
        manual = ((observation[:1] - stats["mean"][0]) / scale).clamp(-3.0, 3.0)
        actions = normalised_policy["policy"](observation)
        expected = reference["policy"](manual)
        torch.testing.assert_close(actions[:1], expected, rtol=0, atol=0)
        # the member without statistics sees the raw observations
        torch.testing.assert_close(actions[1:], reference_plain["policy"](observation[1:]),
                                   rtol=0, atol=0)
    # The statistics matter: the raw observations would have given other actions.
    fresh, _ = learned_group([raw], 1, seed=9, device="cpu")
    fresh_normalised, _ = learned_group([with_stats], 1, seed=9, device="cpu")
    observation = _observations(1, 1, 1)[0]
    assert not torch.equal(fresh["policy"](observation), fresh_normalised["policy"](observation))


@pytest.mark.parametrize(("stats", "message"), [
    ({"count": 1.0, "mean": [0.0, 1.0], "variance": [1.0], "clip": 5.0, "eps": 1e-8},
     "mean must have 1 value"),
    ({"count": 1.0, "mean": [0.0], "variance": [-1.0], "clip": 5.0, "eps": 1e-8},
     "variance"),
    ({"count": 1.0, "mean": [0.0], "variance": [1.0], "clip": 5.0}, "eps"),
    ([0.0, 1.0], "dict"),
])
def test_malformed_normaliser_statistics_are_refused(tmp_path, stats, message) -> None:
    path = _checkpoint(tmp_path, 0, 1, normaliser=stats)
    with pytest.raises(ValueError, match=message):
        learned_group([path], 1, seed=0, device="cpu")


def test_members_deploy_with_their_own_robots(default_scene, taichi_cpu, tmp_path) -> None:
    """The same checkpoint twice: identical series with the task's robots, different series
    (and the right settings recorded) when each member gets its own radius and speed."""
    path = _checkpoint(tmp_path, 0, 41, sharpen=50.0)
    config = DeployConfig(duration_s=2.0, record_every_s=0.5, seed=3, task=TASK, repeats=2)
    series, summaries = {}, {}
    robots = {"radius_um": [0.9, 2.6], "speed_bl_per_s": [1.0, 4.0]}
    for label, parameters in (("same", None), ("own", robots)):
        group, _ = learned_group([path, path], config.repeats, config.seed, "cpu")
        group["names"] = group["policy"].names = ["first", "second"]
        if parameters is not None:
            group["member_parameters"] = parameters
        summaries[label] = deploy_groups({"learned": group}, default_scene, config, "cpu",
                                         tmp_path / label, progress=False)
        with h5py.File(tmp_path / label / "deploy.h5", "r") as handle:
            series[label] = handle["learned/distance_um"][...]
            if parameters is not None:
                np.testing.assert_array_equal(handle["learned/radius_um"][...], [0.9, 2.6])
    same, own = series["same"], series["own"]
    np.testing.assert_array_equal(same[:, 0:2], same[:, 2:4])  # envs: member-major
    assert not np.allclose(own[-1, 0:2], own[-1, 2:4])
    policies = summaries["own"]["policies"]
    assert (policies["first"]["radius_um"], policies["second"]["speed_bl_per_s"]) == (0.9, 4.0)
    assert summaries["same"]["policies"]["second"]["radius_um"] == TASK.radius_um
    assert set(policies["first"]["counters"]) >= {"wall_pushbacks", "displacement_caps"}
