"""PPO with the paper's hyperparameters learns trivial tasks to a stated level, every member."""

from __future__ import annotations

import copy

import pytest
import torch

from rl import (
    ACTION_STREAM,
    PopulationActorCritic,
    PPOConfig,
    Rollout,
    make_optimiser,
    member_generators,
    ppo_update,
)


@pytest.fixture(autouse=True)
def single_torch_thread():
    """These networks are tiny: one thread is faster and immune to a busy second core."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


MATMUL_DTYPES = pytest.mark.parametrize("matmul_dtype", [None, "bfloat16"],
                                        ids=["float32", "bfloat16_matmuls"])
"""Float32 (the default) and bfloat16 matrix products in the update (``PPOConfig.matmul_dtype``)."""


def bandit_best_arm_probability(
    seeds: list[int], matmul_dtype: str | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Arms pay 1 with probability (0.2, 0.5, 0.8, 0.3); each member's probability of the best
    arm (index 2) after 40 updates of 8 x 10 pulls each, and its entropy in the last update."""
    steps, batch = 8, 10
    config = PPOConfig(matmul_dtype=matmul_dtype)
    model = PopulationActorCritic(len(seeds), 1, 4, seeds=seeds)
    optimiser = make_optimiser(model, config)
    actions_rng = member_generators(seeds, ACTION_STREAM)
    payout_rng = member_generators(seeds, 5)
    payout = torch.tensor([0.2, 0.5, 0.8, 0.3])
    rollout = Rollout.allocate(len(seeds), steps, batch, 1)
    observations = torch.ones(len(seeds), batch, 1)
    for _ in range(40):
        for step in range(steps):
            actions, log_probs, values = model.act(observations, actions_rng)
            draws = torch.stack([torch.rand(batch, generator=g) for g in payout_rng])
            rewards = (draws < payout[actions]).float()
            rollout.record(step, observations, actions, log_probs, values, rewards)
        rollout.record_last_value(model.critic(observations).detach())
        metrics = ppo_update(model, optimiser, rollout, config)
    best = torch.softmax(model.actor(observations[:, :1]), dim=-1)[:, 0, 2].detach()
    return best, metrics["entropy"]


def test_four_armed_bernoulli_bandit_reaches_95_percent_best_arm():
    """Every member picks the best arm with probability >= 0.95 after 40 updates."""
    best, entropy = bandit_best_arm_probability([0, 1, 2], None)
    assert (best >= 0.95).all(), best
    assert (entropy < 0.5).all()


@pytest.mark.slow  # ~5 s per setting on a quiet 2-core machine, ~50 s under load
@MATMUL_DTYPES
def test_bandit_population_learns_alike_with_bfloat16_matmuls(matmul_dtype):
    """A distribution-level check, the same for both settings: over 12 members the mean best-arm
    probability after 40 updates is >= 0.95 and no member is below 0.8. (Member by member the
    bar of the test above is too strict to compare settings: with float32, 7 of seeds 0-39 end
    below 0.95 (min 0.907, mean 0.979); with bfloat16 matmuls 8 do (min 0.880, mean 0.972).)"""
    best, _ = bandit_best_arm_probability(list(range(12)), matmul_dtype)
    assert best.mean() >= 0.95 and (best >= 0.8).all(), best


def test_eight_state_chain_learns_to_walk_right_at_optimal_rate(matmul_dtype=None):
    """States 0..7, actions left/right (walls at 0), reward 1 on reaching 7, which terminates and
    restarts at 0: the optimum is 1/7 reward per step, a random walk earns about 1/49. After 15
    updates of 21 steps x 10 walkers, every member goes right with probability >= 0.95 in every
    state and the last three updates earn >= 95 % of the optimum."""
    seeds, states, steps, batch = [0, 1, 2], 8, 21, 10
    config = PPOConfig(matmul_dtype=matmul_dtype)
    model = PopulationActorCritic(len(seeds), states, 2, seeds=seeds)
    optimiser = make_optimiser(model, config)
    actions_rng = member_generators(seeds, ACTION_STREAM)
    rollout = Rollout.allocate(len(seeds), steps, batch, states, with_terminations=True)
    one_hot = torch.eye(states)
    position = torch.zeros(len(seeds), batch, dtype=torch.long)
    reward_rates = []
    for _ in range(15):
        for step in range(steps):
            observations = one_hot[position]
            actions, log_probs, values = model.act(observations, actions_rng)
            position = (position + 2 * actions - 1).clamp(0, states - 1)
            arrived = position == states - 1
            rollout.record(step, observations, actions, log_probs, values, arrived.float(),
                           arrived)
            position = torch.where(arrived, 0, position)
        rollout.record_last_value(model.critic(one_hot[position]).detach())
        ppo_update(model, optimiser, rollout, config)
        reward_rates.append(rollout.rewards.mean(dim=(1, 2)))
    right = torch.softmax(model.actor(one_hot[: states - 1].expand(len(seeds), -1, -1)), -1)
    assert (right[..., 1] >= 0.95).all(), right[..., 1]
    recent = torch.stack(reward_rates[-3:]).mean(0)
    assert (recent >= 0.95 / (states - 1)).all(), recent


def _chain_rollout(seeds: list[int], states: int = 8, steps: int = 21, batch: int = 10):
    """A fresh population and one rollout of it on the eight-state chain."""
    model = PopulationActorCritic(len(seeds), states, 2, seeds=seeds)
    actions_rng = member_generators(seeds, ACTION_STREAM)
    rollout = Rollout.allocate(len(seeds), steps, batch, states, with_terminations=True)
    one_hot = torch.eye(states)
    position = torch.zeros(len(seeds), batch, dtype=torch.long)
    for step in range(steps):
        observations = one_hot[position]
        actions, log_probs, values = model.act(observations, actions_rng)
        position = (position + 2 * actions - 1).clamp(0, states - 1)
        arrived = position == states - 1
        rollout.record(step, observations, actions, log_probs, values, arrived.float(), arrived)
        position = torch.where(arrived, 0, position)
    rollout.record_last_value(model.critic(one_hot[position]).detach())
    return model, rollout


BFLOAT16_UNIT_ROUNDOFF = 2.0 ** -8
"""u of bfloat16 (8 significand bits)."""


@pytest.mark.parametrize("seeds", [[0, 1, 2], [3, 4, 5], [6, 7, 8, 9]])
def test_bfloat16_gradient_is_float32_within_its_precision(seeds):
    """The bfloat16 option rounds each layer's input and weights to bfloat16 in the forward and
    the backward products: at most 4 roundings per layer, 12 for the 3 layers, so to first order
    the loss gradient of an update is the float32 one within 12 u (u = 2^-8), whatever kernels
    the CPU's instruction set selects (measured here: 1.4-2.6 u). One plain gradient step
    (SGD, lr 1, one epoch of one minibatch) from the same parameters and rollout compares them;
    float32 against itself is exact."""
    model, rollout = _chain_rollout(seeds)
    steps = {}
    for name, matmul_dtype in (("float32", None), ("again", None), ("bfloat16", "bfloat16")):
        member = copy.deepcopy(model)
        before = [p.detach().clone() for p in member.parameters()]
        optimiser = torch.optim.SGD(member.parameters(), lr=1.0)
        ppo_update(member, optimiser, rollout,
                   PPOConfig(matmul_dtype=matmul_dtype, epochs=1, minibatches=1))
        steps[name] = torch.cat([(p.detach() - b).flatten()
                                 for p, b in zip(member.parameters(), before, strict=True)])
    reference = steps["float32"]
    assert torch.equal(steps["again"], reference)
    error = float((steps["bfloat16"] - reference).norm() / reference.norm())
    assert 0 < error <= 12 * BFLOAT16_UNIT_ROUNDOFF, error
