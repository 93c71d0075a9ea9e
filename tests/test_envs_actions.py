"""The Action enum: its values are the engine's codes and each does what its name says."""

from __future__ import annotations

import math

import pytest
import torch

from taichi_capillary.deployment.policies import RunAndRotatePolicy
from taichi_capillary.envs.chemotaxis import ACTION_NAMES, Action
from taichi_capillary.particles import ParticleEngine, SystemConfig


def test_action_names_follow_the_codes() -> None:
    assert [int(a) for a in Action] == [0, 1, 2, 3]
    assert ACTION_NAMES == ("translate", "rotate_ccw", "rotate_cw", "idle")


def test_each_action_moves_a_noiseless_robot_as_named(taichi_cpu) -> None:
    # One robot per environment, no noise, no RBCs, no walls, no flow: over n steps TRANSLATE
    # moves it v n dt along its orientation, ROTATE_CCW / ROTATE_CW turn it by ±omega n dt,
    # IDLE leaves it where it is.
    config = SystemConfig(n_robots=1, rbc_count=0, temperature_k=0.0, wca_epsilon_kt=0.0)
    engine = ParticleEngine(config, None, None, None, n_envs=len(Action))
    engine.set_env_parameters(radius_um=torch.full((len(Action),), 1.0), speed_bl_per_s=2.5)
    engine.reset()
    start = engine.position_unwrapped_um().clone()
    theta = engine.orientation_rad[:, 0].clone().double()
    steps = 50
    actions = torch.tensor([[int(a)] for a in Action], dtype=torch.int32)
    engine.advance(actions, steps)
    moved = (engine.position_unwrapped_um() - start)[:, 0].double()
    turned = engine.orientation_rad[:, 0].double() - theta
    length_um = 2.5 * 2.0 * config.dt_s * steps  # v = 2.5 body lengths (2 µm) per second
    angle = config.rotation_rate_rad_s * config.dt_s * steps
    t = Action.TRANSLATE
    assert float(moved[t, 0]) == pytest.approx(length_um * math.cos(theta[t]), abs=1e-6)
    assert float(moved[t, 1]) == pytest.approx(length_um * math.sin(theta[t]), abs=1e-6)
    assert float(turned[Action.ROTATE_CCW]) == pytest.approx(angle, abs=1e-5)
    assert float(turned[Action.ROTATE_CW]) == pytest.approx(-angle, abs=1e-5)
    for still in (Action.ROTATE_CCW, Action.ROTATE_CW, Action.IDLE):
        assert float(moved[still].abs().max()) < 1e-9
    assert float(turned[Action.IDLE]) == 0.0 and float(turned[t]) == 0.0


def test_run_and_rotate_translates_on_positive_observations_only() -> None:
    observation = torch.tensor([[[0.5], [0.0], [-1e-3]]])
    actions = RunAndRotatePolicy()(observation)
    assert actions.tolist() == [[Action.TRANSLATE, Action.ROTATE_CCW, Action.ROTATE_CCW]]
