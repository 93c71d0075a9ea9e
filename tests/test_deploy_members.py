"""Deployment maps members to environments: with M members and R repeats, environment m R + r
runs member m (and sees member m's observations), and ``summary.json`` holds the metrics of
exactly those environments' series in ``deploy.h5``."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import torch

from rl import PopulationActorCritic
from taichi_capillary.config import to_dict
from taichi_capillary.deployment.metrics import MetricsConfig, deployment_metrics
from taichi_capillary.deployment.runner import DeployConfig
from taichi_capillary.deployment.service import deploy_groups, learned_group
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.training import TrainConfig

TASK = ChemotaxisConfig(n_robots=3, system={"rbc_count": 0})
IDLE = 3
REPEATS = 3


def _checkpoint(tmp_path, member: int, seed: int, kind: str):
    """A member checkpoint whose actor is set by hand (the critic is a fresh one).

    ``idle``: the head's only nonzero parameter is a bias of 1000 on action 3, so the Gumbel
    noise of the sampling (bounded by about 21) can never pick another action.
    ``run-and-rotate``: hidden units o+ and o- (ReLU of +-o) feed logit 1e6 o+ to translate and
    1e6 o- to rotate counter-clockwise (the other two actions at -1000): the member translates
    after an increase of the signal and rotates after a decrease, so its actions follow its
    own observations (o is 1e-4 to 1e-1 here).
    """
    model = PopulationActorCritic(population=1, observation_dim=1, n_actions=4, seeds=[seed])
    state = {key: value if key.startswith("critic") else torch.zeros_like(value)
             for key, value in model.member_state_dict(0).items()}
    if kind == "idle":
        state["actor.biases.2"] = torch.tensor([[0.0, 0.0, 0.0, 1000.0]])
    else:
        state["actor.weights.0"][0, :2] = torch.tensor([1.0, -1.0])
        state["actor.weights.1"][0, 0] = state["actor.weights.1"][1, 1] = 1.0
        state["actor.weights.2"][0, 0] = state["actor.weights.2"][1, 1] = 1e6
        state["actor.biases.2"] = torch.tensor([[0.0, 0.0, -1000.0, -1000.0]])
    payload = {"state_dict": state, "member": member, "seed": seed,
               "config": to_dict(TrainConfig(task=TASK))}
    path = tmp_path / f"member_{member:03d}.pt"
    torch.save(payload, path)
    return path


class _AlwaysIdle:
    """The idle reference, written without the networks."""

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        return torch.full(observation.shape[:-1], IDLE, dtype=torch.int64)


def _deploy(group, scene, config, out):
    summary = deploy_groups({"learned": group}, scene, config, "cpu", out, progress=False)
    with h5py.File(out / "deploy.h5", "r") as handle:
        series = {key: handle[f"learned/{key}"][...]
                  for key in ("time_s", "distance_um", "trajectory_um", "mean_distance_um")}
    return summary, series


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, bool) or isinstance(b, bool):
        return a == b
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)


def test_each_environment_follows_its_own_member_and_summary_is_its_series_metrics(
        default_scene, taichi_cpu, tmp_path) -> None:
    paths = [_checkpoint(tmp_path, 0, seed=21, kind="idle"),
             _checkpoint(tmp_path, 1, seed=22, kind="run-and-rotate")]
    metrics = MetricsConfig(success_radius_um=60.0, required_robots=2, smoothing_s=1.0)
    config = DeployConfig(duration_s=6.0, record_every_s=0.5, seed=3, task=TASK,
                          repeats=REPEATS, trajectory_envs=2 * REPEATS, metrics=metrics)
    group, _ = learned_group(paths, REPEATS, config.seed, "cpu")
    policy, observations, actions = group["policy"], [], []

    def recording_policy(observation):
        chosen = policy(observation)
        observations.append(observation.clone())
        actions.append(chosen.clone())
        return chosen

    group["policy"] = recording_policy
    group["member_seeds"] = policy.member_seeds  # the wrapper has none: the members' starts
    both = tmp_path / "both"
    _, series = _deploy(group, default_scene, config, both)
    summary = json.loads((both / "summary.json").read_text())
    actions = torch.stack(actions)  # [decision, env, robot]
    idle_envs, active_envs = slice(0, REPEATS), slice(REPEATS, 2 * REPEATS)
    assert bool((actions[:, idle_envs] == IDLE).all())
    # member 1 translated exactly where its own environments' signal rose and rotated where
    # it fell (an observation of exactly 0 leaves the choice to the noise)
    seen = torch.stack(observations)[:, active_envs, :, 0]
    acted = actions[:, active_envs]
    assert bool((acted[seen > 0] == 0).all()) and bool((acted[seen < 0] == 1).all())
    assert int((seen > 0).sum()) > 20 and int((seen < 0).sum()) > 20

    # Member 0's environments are those of a policy that never acts from member 0's starts,
    # member 1's those of member 1 deployed alone (its starts follow its own seed).
    idle_group = {"policy": _AlwaysIdle(), "names": ["idle"], "member_seeds": [21]}
    _, idle = _deploy(idle_group, default_scene, config, tmp_path / "idle")
    alone_group, _ = learned_group(paths[1:], REPEATS, config.seed, "cpu")
    _, alone = _deploy(alone_group, default_scene, config, tmp_path / "alone")
    for key in ("distance_um", "trajectory_um"):
        np.testing.assert_array_equal(series[key][:, idle_envs], idle[key], key)
        np.testing.assert_array_equal(series[key][:, active_envs], alone[key], key)
    # the two members really move their robots differently
    assert not np.allclose(series["trajectory_um"][-1, idle_envs],
                           series["trajectory_um"][-1, active_envs], atol=1.0)
    np.testing.assert_allclose(series["mean_distance_um"], series["distance_um"].mean(axis=2),
                               rtol=1e-6)

    # summary.json: each repeat is deployment_metrics of its own env's series in deploy.h5
    # (stored as float32: relative 1e-6), and the member entry combines its R repeats by the
    # rule stated in the estimator (majority success, medians, nanmedian time, mean success).
    members = []
    for m, name in enumerate(("member_000", "member_001")):
        entry = summary["policies"][name]
        per_repeat = [deployment_metrics(series["time_s"],
                                         series["distance_um"][:, m * REPEATS + r], metrics)
                      for r in range(REPEATS)]
        assert len(entry["repeats"]) == REPEATS
        for saved, recomputed in zip(entry["repeats"], per_repeat, strict=True):
            assert set(recomputed) <= set(saved)
            for key, value in recomputed.items():
                assert _same(saved[key], value), (name, key, saved[key], value)
        successes = [r["success"] for r in per_repeat]
        times = np.array([r["time_to_equilibrium_s"] for r in per_repeat])
        combined = {
            "success": sum(successes) >= REPEATS / 2,
            "success_fraction": sum(successes) / REPEATS,
            "robots_within_20um": float(np.median([r["robots_within_20um"] for r in per_repeat])),
            "equilibrium_distance_um": float(np.median(
                [r["equilibrium_distance_um"] for r in per_repeat])),
            "time_to_equilibrium_s": (float(np.nanmedian(times)) if np.isfinite(times).any()
                                      else float("nan")),
        }
        for key, value in combined.items():
            assert _same(entry[key], value), (name, key, entry[key], value)
        assert entry["group"] == "learned" and entry["radius_um"] == TASK.radius_um
        members.append(combined)
    assert members[0]["equilibrium_distance_um"] != members[1]["equilibrium_distance_um"]
    group_entry = summary["groups"]["learned"]
    assert group_entry["members"] == 2
    assert _same(group_entry["success_fraction"],
                 float(np.mean([m["success_fraction"] for m in members])))
    # the group's equilibrium distance is over its successful members (NaN if none)
    successful = [m["equilibrium_distance_um"] for m in members if m["success"]]
    assert _same(group_entry["mean_equilibrium_distance_um"],
                 float(np.mean(successful)) if successful else float("nan"))
