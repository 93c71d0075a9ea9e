"""Training across system resets (``reset_every_episodes``): the value bootstrapped at the end of
an episode is the critic's value of the state the episode ended in, not of the fresh start, and
a run killed and resumed across resets has the same history."""

from __future__ import annotations

import pytest
import torch
from training_helpers import metric_rows, small_train_config

from taichi_capillary.training import TrainConfig, Trainer


def _config(reset_every: int, **changes) -> TrainConfig:
    return small_train_config({"reset_every_episodes": reset_every}, **changes)


_rows = metric_rows


def test_bootstrap_value_is_the_critic_of_the_observation_before_the_reset(default_scene,
                                                                          tmp_path) -> None:
    trainer = Trainer(_config(reset_every=1, episodes=3), tmp_path / "run", default_scene)
    env, engine, task = trainer.env, trainer.env.engine, trainer.config.task
    record: dict[str, torch.Tensor] = {}
    checked: list[int] = []
    step, reset, collect = env.step, engine.reset, trainer.collect_episode

    def recording_step(actions):
        record["previous"] = env._previous.clone()  # f at the decision before
        return step(actions)

    def recording_reset(mask=None):
        # called by the reset rule at the episode end: f where the old systems ended
        record["ended_at"] = task.concentration_scale * engine.robot_concentration().clone()
        return reset(mask)

    def checking_collect():
        rollout, result = collect()
        assert result["resets"].tolist() == [1, 1]  # each member's env was reset
        # The observation the old systems ended with, o = w [f(end) - f(decision before)],
        # from the engine, not from the env's info; the critic is the one that acted (the
        # update follows the collection).
        final = task.observation_weight * (record["ended_at"] - record["previous"])
        with torch.no_grad():
            expected = trainer.model.critic(final.reshape(2, 3, 1))
            fresh = trainer.model.critic(trainer.observation.reshape(2, 3, 1))
        assert torch.equal(trainer.observation, torch.zeros_like(trainer.observation))
        # the same numbers through the same float32 operations: exactly equal
        assert torch.equal(rollout.last_value, expected), (rollout.last_value, expected)
        # the test can tell: bootstrapping from the fresh start gives other values (the
        # observations are small, so the values differ by 1e-6 to 1e-3)
        assert bool((rollout.last_value != fresh).all()), (rollout.last_value, fresh)
        assert (rollout.last_value - fresh).abs().max() > 1e-5, (rollout.last_value, fresh)
        checked.append(trainer.episode)
        return rollout, result

    env.step, engine.reset, trainer.collect_episode = (recording_step, recording_reset,
                                                       checking_collect)
    trainer.train(progress=False)
    assert checked == [0, 1, 2]


class _Killed(Exception):
    pass


@pytest.mark.parametrize("reset_every", [1, 3])
def test_killed_training_resumes_across_resets_with_the_same_history(default_scene, tmp_path,
                                                                     reset_every) -> None:
    # Resets at every episode end (1), or after episodes 2 and 5 only (3): the state saved
    # after episode 2 (of 0..4) holds an env two episodes into its system, and the resumed run
    # must reset it after the next episode.
    full = tmp_path / "full"
    Trainer(_config(reset_every), full, default_scene).train(progress=False)
    out = tmp_path / "resumed"
    trainer = Trainer(_config(reset_every), out, default_scene)
    run_episode = trainer.run_episode

    def dying_run_episode():
        if trainer.episode == 3:  # killed during episode 3; the resume state is from 2
            raise _Killed
        return run_episode()

    trainer.run_episode = dying_run_episode
    with pytest.raises(_Killed):
        trainer.train(progress=False)
    Trainer(_config(reset_every), out, default_scene).train(progress=False)
    rows = _rows(full)
    resets = [int(r["system_resets"]) for r in rows]
    expected = [1] * 10 if reset_every == 1 else [0, 0, 0, 0, 1, 1, 0, 0, 0, 0]
    assert resets == expected  # the resets happened where the rule puts them
    assert _rows(out) == rows
    for member in range(2):
        saved = torch.load(out / "checkpoints" / f"member_{member:03d}.pt", weights_only=False)
        reference = torch.load(full / "checkpoints" / f"member_{member:03d}.pt",
                               weights_only=False)
        assert saved["episode"] == reference["episode"]
        for key, value in reference["state_dict"].items():
            assert torch.equal(saved["state_dict"][key], value)
