"""Deployments record what a movie needs: RBC positions and robot orientations at a chosen
interval, equal to the engine's own state at those times."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from taichi_capillary.config import ConfigError
from taichi_capillary.deployment.policies import RunAndRotatePolicy
from taichi_capillary.deployment.runner import DeployConfig, deployment_env_seeds
from taichi_capillary.deployment.service import deploy_groups, engine_factory
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig, ChemotaxisEnv

TASK = ChemotaxisConfig(n_robots=3)


def _groups() -> dict:
    return {"run-and-rotate": {"policy": RunAndRotatePolicy(), "names": ["run-and-rotate"]}}


@pytest.fixture(scope="module")
def recorded(default_scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("recorded")
    config = DeployConfig(duration_s=3.0, repeats=2, record_every_s=0.5, trajectory_envs=2,
                          seed=3, task=TASK, record_particles_every_s=1.0)
    deploy_groups(_groups(), default_scene, config, "cpu", out, progress=False)
    plain = tmp_path_factory.mktemp("plain")
    deploy_groups(_groups(), default_scene, DeployConfig(
        duration_s=3.0, repeats=2, record_every_s=0.5, trajectory_envs=2, seed=3, task=TASK),
        "cpu", plain, progress=False)
    return out, plain, config


def test_recorded_rbc_positions_equal_the_engine_stepped_by_hand(recorded, default_scene):
    out, _, config = recorded
    with h5py.File(out / "deploy.h5", "r") as handle:
        group = handle["run-and-rotate"]
        times = group["particle_time_s"][...]
        rbc = group["rbc_position_um"][...]
        orientation = group["robot_orientation_rad"][...]
        assert group["rbc_position_um"].compression == "gzip"
    np.testing.assert_allclose(times, [0.0, 1.0, 2.0, 3.0])
    # the same two systems stepped here decision by decision with the same policy
    task = TASK.without_resets()
    env = ChemotaxisEnv(engine_factory(default_scene, "cpu")(task, 2), task,
                        default_scene.field)
    env.set_parameters(seeds=deployment_env_seeds(config, [0]))  # member 0's own starts
    observation, _ = env.reset()
    policy = RunAndRotatePolicy()
    n_rbc = env.engine.n_rbc
    assert n_rbc > 0 and rbc.shape == (4, 2, n_rbc, 2) and rbc.dtype == np.float32
    assert orientation.shape == (4, 2, 3)
    expected_rbc, expected_orientation = [], []
    for decision in range(31):
        if decision % 10 == 0:
            expected_rbc.append(env.engine.position_um[:, 3:].numpy().copy())
            expected_orientation.append(env.engine.orientation_rad[:, :3].numpy().copy())
        if decision < 30:
            observation, *_ = env.step(policy(observation))
    np.testing.assert_allclose(rbc, np.stack(expected_rbc).astype(np.float32), rtol=0, atol=0)
    np.testing.assert_allclose(orientation, np.stack(expected_orientation).astype(np.float32),
                               rtol=0, atol=0)
    # the RBCs moved (the comparison is not between two initial states)
    assert np.abs(rbc[-1] - rbc[0]).max() > 0.1


def test_recording_particles_does_not_change_the_deployment(recorded):
    out, plain, _ = recorded
    with h5py.File(out / "deploy.h5", "r") as a, h5py.File(plain / "deploy.h5", "r") as b:
        np.testing.assert_array_equal(a["run-and-rotate/distance_um"][...],
                                      b["run-and-rotate/distance_um"][...])
        assert "rbc_position_um" not in b["run-and-rotate"]


def test_particle_interval_must_be_whole_decisions():
    with pytest.raises(ConfigError, match="record_particles_every_s.*whole multiple"):
        DeployConfig(duration_s=10.0, record_particles_every_s=0.25)
    with pytest.raises(ConfigError, match="record_particles_every_s"):
        DeployConfig(duration_s=10.0, record_particles_every_s=0.0)
    assert DeployConfig(duration_s=10.0, record_particles_every_s=0.2).duration_s == 10.0
