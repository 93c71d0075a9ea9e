"""Training checkpoints and resume state: the weights that acted, devices on resume,
observation normalisation carried through checkpoints, the initialisation switch."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from training_helpers import metric_rows, small_train_config

from rl import PopulationActorCritic
from taichi_capillary.config import ConfigError
from taichi_capillary.runtime import cuda_available
from taichi_capillary.training import TrainConfig, Trainer, read_train_state


def _config(**changes) -> TrainConfig:
    return small_train_config(**{"episodes": 6, "seed": 5, **changes})


_rows = metric_rows


def _checkpoint(run: Path, member: int) -> dict:
    return torch.load(run / "checkpoints" / f"member_{member:03d}.pt", weights_only=False)


class _Recorder:
    """Wraps a trainer's ``model.act``: the parameters each member acted with in each
    episode, the raw observations and what the networks were given."""

    def __init__(self, trainer: Trainer) -> None:
        self.trainer = trainer
        self.acting_parameters: dict[int, list[dict[str, torch.Tensor]]] = {}
        self.network_inputs: list[torch.Tensor] = []
        self.raw_observations: list[torch.Tensor] = []
        act = trainer.model.act

        def recording_act(observations, generators):
            population = trainer.config.population
            self.raw_observations.append(trainer.observation.reshape(population, -1).clone())
            self.network_inputs.append(observations.reshape(population, -1).clone())
            params = [trainer.model.member_state_dict(m) for m in range(population)]
            self.acting_parameters.setdefault(trainer.episode, []).append(params)
            return act(observations, generators)

        trainer.model.act = recording_act


def test_best_checkpoint_holds_the_weights_that_acted_in_its_episode(default_scene,
                                                                     tmp_path) -> None:
    trainer = Trainer(_config(), tmp_path / "run", default_scene)
    recorder = _Recorder(trainer)
    trainer.train(progress=False)
    for member in range(2):
        payload = _checkpoint(tmp_path / "run", member)
        episode = payload["episode"]
        # The parameters are the same at every decision of an episode (one update per
        # episode, after it) ...
        first, last = (recorder.acting_parameters[episode][i][member] for i in (0, -1))
        for key in first:
            assert torch.equal(first[key], last[key])
        # ... and the checkpoint holds exactly those, not the ones after the update.
        for key, value in payload["state_dict"].items():
            assert torch.equal(value, first[key]), (member, episode, key)
        updated = recorder.acting_parameters.get(episode + 1)
        if updated is not None:
            assert any(not torch.equal(payload["state_dict"][k], updated[0][member][k])
                       for k in first), "the update changed nothing: the test cannot tell"


def test_resume_state_keeps_generators_and_best_rewards_on_the_cpu(default_scene,
                                                                   tmp_path) -> None:
    """On CUDA, generator states must stay CPU ByteTensors and the best rewards CPU tensors;
    the 'meta' device stands in for a GPU here: whatever the trainer's device, only the
    observation moves."""
    trainer = Trainer(_config(episodes=2), tmp_path / "run", default_scene)
    trainer.train(progress=False)
    state = read_train_state(trainer.state_path, device="meta")
    assert state["observation"].device.type == "meta"
    for saved in state["action_generators"] + state["update_generators"]:
        assert saved.device.type == "cpu" and saved.dtype == torch.uint8
        torch.Generator().set_state(saved)  # raises for anything but a CPU ByteTensor
    assert state["best"].device.type == "cpu"
    assert state["best"].dtype == torch.float64
    assert torch.equal(state["best"], trainer.best)


@pytest.mark.skipif(not cuda_available(), reason="needs a CUDA GPU")
def test_training_killed_on_cuda_resumes_with_the_same_history(tmp_path) -> None:
    script = textwrap.dedent(f"""
        import csv, sys
        from pathlib import Path
        from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
        from taichi_capillary.runtime import init_taichi
        from taichi_capillary.scene import build_scene
        from taichi_capillary.training import TrainConfig, Trainer
        init_taichi("cuda")
        scene = build_scene(progress=False)
        task = ChemotaxisConfig(n_robots=3, decisions_per_episode=4, system={{"rbc_count": 4}})
        config = TrainConfig(population=2, episodes=4, seed=5, checkpoint_every_episodes=2,
                             task=task)
        out = Path({str(tmp_path)!r})
        Trainer(config, out / "full", scene, device="cuda").train(progress=False)
        Trainer(config, out / "resumed", scene, device="cuda").train(
            progress=False, stop_after_episodes=2)
        Trainer(config, out / "resumed", scene, device="cuda").train(progress=False)
    """)
    subprocess.run([sys.executable, "-c", script], check=True, timeout=900)
    assert _rows(tmp_path / "resumed") == _rows(tmp_path / "full")


def _running_normalisation(raw: list[torch.Tensor], eps: float, clip: float) -> list[np.ndarray]:
    """What each decision's network input should be: every observation seen so far
    (this one included) gives the mean and population variance, per member."""
    history = np.concatenate([r.double().numpy()[:, None, :] for r in raw], axis=1)
    expected = []
    for t in range(len(raw)):
        seen = history[:, : t + 1].reshape(history.shape[0], -1)
        mean = seen.mean(axis=1, keepdims=True)
        variance = seen.var(axis=1, keepdims=True)
        expected.append(np.clip((history[:, t] - mean) / np.sqrt(variance + eps), -clip, clip))
    return expected


def test_normalised_training_acts_on_running_statistics_and_checkpoints_them(
        default_scene, tmp_path) -> None:
    config = _config(episodes=3, observation_normalisation=True)
    trainer = Trainer(config, tmp_path / "run", default_scene)
    recorder = _Recorder(trainer)
    trainer.train(progress=False)
    eps, clip = trainer.normaliser.eps, trainer.normaliser.clip
    expected = _running_normalisation(recorder.raw_observations, eps, clip)
    assert np.abs(recorder.raw_observations[-1].numpy()).max() > 0, "no signal to normalise"
    for given, wanted in zip(recorder.network_inputs, expected, strict=True):
        np.testing.assert_allclose(given.numpy(), wanted, rtol=1e-4, atol=1e-5)
    decisions = config.task.decisions_per_episode
    for member in range(2):
        payload = _checkpoint(tmp_path / "run", member)
        stats = payload["observation_normaliser"]
        seen = torch.cat(recorder.raw_observations[: (payload["episode"] + 1) * decisions],
                         dim=1)[member].double().numpy()
        assert stats["count"] == seen.size
        np.testing.assert_allclose(stats["mean"], [seen.mean()], rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(stats["variance"], [seen.var()], rtol=1e-9, atol=1e-15)
        assert (stats["clip"], stats["eps"]) == (clip, eps)
    plain = Trainer(_config(episodes=1), tmp_path / "plain", default_scene)
    plain.train(progress=False)
    assert _checkpoint(tmp_path / "plain", 0)["observation_normaliser"] is None


class _Killed(Exception):
    pass


def test_normalised_training_killed_and_resumed_has_the_same_history(default_scene,
                                                                     tmp_path) -> None:
    config = _config(episodes=4, observation_normalisation=True)
    Trainer(config, tmp_path / "full", default_scene).train(progress=False)
    trainer = Trainer(config, tmp_path / "resumed", default_scene)
    run_episode = trainer.run_episode

    def dying_run_episode():
        if trainer.episode == 3:
            raise _Killed
        return run_episode()

    trainer.run_episode = dying_run_episode
    with pytest.raises(_Killed):
        trainer.train(progress=False)
    resumed = Trainer(config, tmp_path / "resumed", default_scene)
    resumed.train(progress=False)
    assert _rows(tmp_path / "resumed") == _rows(tmp_path / "full")
    for member in range(2):
        a, b = _checkpoint(tmp_path / "resumed", member), _checkpoint(tmp_path / "full", member)
        assert a["observation_normaliser"] == b["observation_normaliser"]
        for key, value in b["state_dict"].items():
            assert torch.equal(a["state_dict"][key], value)


def test_initialisation_is_a_training_option(default_scene, tmp_path) -> None:
    config = _config(episodes=1, initialisation="lecun_normal")
    trainer = Trainer(config, tmp_path / "run", default_scene)
    reference = PopulationActorCritic(2, 1, 4, hidden=config.hidden, seeds=trainer.seeds,
                                      initialisation="lecun_normal")
    orthogonal = PopulationActorCritic(2, 1, 4, hidden=config.hidden, seeds=trainer.seeds)
    for key, value in reference.state_dict().items():
        assert torch.equal(trainer.model.state_dict()[key], value)
    assert not torch.equal(trainer.model.actor.weights[1], orthogonal.actor.weights[1])
    with pytest.raises(ConfigError, match="initialisation"):
        _config(initialisation="xavier")


def test_train_flags_switch_normalisation_and_initialisation(tmp_path) -> None:
    from taichi_capillary.cli import build_parser
    from taichi_capillary.commands.train import resolve_config

    parser = build_parser()
    plain = resolve_config(parser.parse_args(["train", "--out", str(tmp_path)]))
    assert (plain.observation_normalisation, plain.initialisation) == (False, "orthogonal")
    path = tmp_path / "run.toml"
    path.write_text("observation_normalisation = true\n")
    from_file = resolve_config(parser.parse_args(["train", "--config", str(path),
                                                  "--out", str(tmp_path)]))
    assert from_file.observation_normalisation is True
    flags = resolve_config(parser.parse_args(["train", "--normalise-observations",
                                              "--initialisation", "lecun_normal",
                                              "--out", str(tmp_path)]))
    assert (flags.observation_normalisation, flags.initialisation) == (True, "lecun_normal")


def test_member_of_a_mixed_population_equals_a_population_of_one(default_scene,
                                                                 tmp_path) -> None:
    from taichi_capillary.training import Member, read_metrics

    members = (Member(1.4, 2.5, seed=11), Member(2.2, 4.0, seed=12, flow_scale=0.2),
               Member(0.9, 1.0, seed=13))
    mixed = _config(population=3, members=members, episodes=3)
    Trainer(mixed, tmp_path / "mixed", default_scene).train(progress=False)
    alone = mixed.member_config(1)
    assert alone.population == 1 and alone.task.radius_um == 2.2
    assert alone.task.flow_scale == 0.2
    Trainer(alone, tmp_path / "alone", default_scene).train(progress=False)
    together, single = read_metrics(tmp_path / "mixed"), read_metrics(tmp_path / "alone")
    np.testing.assert_array_equal(together["radius_um"][:, 1], 2.2)
    np.testing.assert_array_equal(together["speed_bl_per_s"][:, 2], 1.0)
    assert np.ptp(together["reward"][:, 1]) > 0, "a constant reward cannot tell members apart"
    np.testing.assert_allclose(single["reward"][:, 0], together["reward"][:, 1], rtol=1e-4)
    np.testing.assert_allclose(single["entropy"][:, 0], together["entropy"][:, 1], rtol=1e-4)
    # The members really differ: another member's rewards are not these.
    assert not np.allclose(together["reward"][:, 0], together["reward"][:, 1], rtol=1e-2)
    payload = _checkpoint(tmp_path / "mixed", 1)
    assert payload["config"]["task"]["radius_um"] == 2.2
    assert payload["config"]["task"]["speed_bl_per_s"] == 4.0
    assert payload["seed"] == 12
    reference = _checkpoint(tmp_path / "alone", 0)
    for key, value in reference["state_dict"].items():
        torch.testing.assert_close(payload["state_dict"][key], value, rtol=1e-4, atol=1e-6)


def test_members_are_validated() -> None:
    from taichi_capillary.training import Member

    with pytest.raises(ConfigError, match="population"):
        _config(population=2, members=(Member(1.4, 2.5, seed=1),))
    with pytest.raises(ConfigError, match="radius_um"):
        Member(-1.0, 2.5, seed=1)
    config = _config(population=1, members=({"radius_um": 3.0, "speed_bl_per_s": 5,
                                             "seed": 7},))
    assert config.resolved_members() == (Member(3.0, 5.0, seed=7),)
    assert config.member_task(0).radius_um == 3.0
