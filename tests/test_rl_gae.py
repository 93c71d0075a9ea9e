"""GAE of ``rl.compute_gae`` against a naive Python loop and a three-step example by hand."""

from __future__ import annotations

import pytest
import torch

from rl import compute_gae


@pytest.fixture(autouse=True)
def single_torch_thread():
    """These networks are tiny: one thread is faster and immune to a busy second core."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def naive_gae(rewards, values, last_value, gamma, lam, terminated=None):
    """Scalar Python GAE of one trajectory (lists of floats), written from the definition."""
    steps = len(rewards)
    terminated = terminated or [False] * steps
    advantages = [0.0] * steps
    for t in range(steps):
        # A_t = sum_l (gamma lam)^l delta_{t+l}, truncated at the first termination
        total, weight = 0.0, 1.0
        for u in range(t, steps):
            next_value = last_value if u == steps - 1 else values[u + 1]
            alive = 0.0 if terminated[u] else 1.0
            delta = rewards[u] + gamma * alive * next_value - values[u]
            total += weight * delta
            if terminated[u]:
                break
            weight *= gamma * lam
        advantages[t] = total
    returns = [a + v for a, v in zip(advantages, values, strict=True)]
    return advantages, returns


def test_gae_three_steps_matches_hand_computation():
    # gamma = lam = 0.5: delta = (1.0, -1.5, 5.0); A_2 = 5, A_1 = -1.5 + 0.25 * 5 = -0.25,
    # A_0 = 1 + 0.25 * (-0.25) = 0.9375; returns = A + V.
    rewards = torch.tensor([[1.0, 0.0, 2.0]], dtype=torch.float64)
    values = torch.tensor([[0.5, 1.0, -1.0]], dtype=torch.float64)
    last_value = torch.tensor([4.0], dtype=torch.float64)
    advantages, returns = compute_gae(rewards, values, last_value, 0.5, 0.5, time_dim=1)
    expected_advantages = torch.tensor([[0.9375, -0.25, 5.0]], dtype=torch.float64)
    torch.testing.assert_close(advantages, expected_advantages)
    torch.testing.assert_close(returns, torch.tensor([[1.4375, 0.75, 4.0]], dtype=torch.float64))


def test_gae_termination_stops_bootstrap_and_carry_by_hand():
    # terminated after step 1: delta_1 = 0 - 1 = -1, A_1 = -1; A_0 = 1 + 0.25 * (-1) = 0.75.
    rewards = torch.tensor([[1.0, 0.0, 2.0]], dtype=torch.float64)
    values = torch.tensor([[0.5, 1.0, -1.0]], dtype=torch.float64)
    terminated = torch.tensor([[False, True, False]])
    advantages, _ = compute_gae(
        rewards, values, torch.tensor([4.0], dtype=torch.float64), 0.5, 0.5, terminated=terminated
    )
    torch.testing.assert_close(advantages, torch.tensor([[0.75, -1.0, 5.0]], dtype=torch.float64))


@pytest.mark.parametrize("with_terminations", [False, True])
def test_gae_matches_naive_loop_on_population_rollout(with_terminations):
    generator = torch.Generator().manual_seed(0)
    population, steps, batch = 3, 7, 4
    rewards = torch.randn(population, steps, batch, generator=generator, dtype=torch.float64)
    values = torch.randn(population, steps, batch, generator=generator, dtype=torch.float64)
    last_value = torch.randn(population, batch, generator=generator, dtype=torch.float64)
    terminated = (
        torch.rand(population, steps, batch, generator=generator) < 0.3
        if with_terminations else None
    )
    advantages, returns = compute_gae(
        rewards, values, last_value, 0.99, 0.95, time_dim=1, terminated=terminated
    )
    for p in range(population):
        for b in range(batch):
            expected_a, expected_r = naive_gae(
                rewards[p, :, b].tolist(), values[p, :, b].tolist(), last_value[p, b].item(),
                0.99, 0.95, None if terminated is None else terminated[p, :, b].tolist(),
            )
            torch.testing.assert_close(advantages[p, :, b], torch.tensor(expected_a).double())
            torch.testing.assert_close(returns[p, :, b], torch.tensor(expected_r).double())


def test_gae_time_axis_position_does_not_change_result():
    generator = torch.Generator().manual_seed(1)
    rewards = torch.randn(2, 5, 3, generator=generator)
    values = torch.randn(2, 5, 3, generator=generator)
    last_value = torch.randn(2, 3, generator=generator)
    reference, _ = compute_gae(rewards, values, last_value, 0.9, 0.8, time_dim=1)
    time_first, _ = compute_gae(
        rewards.movedim(1, 0), values.movedim(1, 0), last_value, 0.9, 0.8, time_dim=0
    )
    time_last, _ = compute_gae(
        rewards.movedim(1, -1), values.movedim(1, -1), last_value, 0.9, 0.8, time_dim=-1
    )
    torch.testing.assert_close(time_first.movedim(0, 1), reference, rtol=0, atol=0)
    torch.testing.assert_close(time_last.movedim(-1, 1), reference, rtol=0, atol=0)


def test_gae_limits_lambda_zero_is_td_error_and_lambda_one_is_discounted_return():
    generator = torch.Generator().manual_seed(2)
    rewards = torch.randn(1, 6, 2, generator=generator, dtype=torch.float64)
    values = torch.randn(1, 6, 2, generator=generator, dtype=torch.float64)
    last_value = torch.randn(1, 2, generator=generator, dtype=torch.float64)
    gamma = 0.9
    td, _ = compute_gae(rewards, values, last_value, gamma, 0.0)
    next_values = torch.cat([values[:, 1:], last_value[:, None]], dim=1)
    torch.testing.assert_close(td, rewards + gamma * next_values - values)
    _, returns = compute_gae(rewards, values, last_value, gamma, 1.0)
    discounts = gamma ** torch.arange(6, dtype=torch.float64)
    expected_first = (discounts[:, None] * rewards[0]).sum(0) + gamma**6 * last_value[0]
    torch.testing.assert_close(returns[0, 0], expected_first)


def test_gae_rejects_mismatched_last_value_shape():
    with pytest.raises(ValueError, match="last_value must have shape"):
        compute_gae(torch.zeros(2, 5, 3), torch.zeros(2, 5, 3), torch.zeros(2, 5), 0.99, 0.95)
