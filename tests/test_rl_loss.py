"""The PPO loss and its parts against values worked out by hand and independent formulas."""

from __future__ import annotations

import math

import pytest
import torch

from rl import (
    PPOConfig,
    clip_grad_norm_per_member,
    explained_variance,
    log_prob_and_entropy,
    normalise_advantages,
    ppo_loss,
)

F64 = torch.float64


@pytest.fixture(autouse=True)
def single_torch_thread():
    """These networks are tiny: one thread is faster and immune to a busy second core."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def hand_case():
    """One member, four samples chosen to hit every branch (clip = 0.2, delta = 1).

    sample  ratio  A     min(rA, clip(r)A)       values - returns   Huber
    1       1.5    +1    min(1.5, 1.2) = 1.2     +0.5 (quadratic)   0.125
    2       0.5    -1    min(-0.5, -0.8) = -0.8  -2.0 (linear)      1.5
    3       0.5    +2    min(1.0, 1.6) = 1.0     0.0                0.0
    4       1.0    -0.5  -0.5                    +3.0 (linear)      2.5
    L_clip = 0.9 / 4 = 0.225; L_huber = 4.125 / 4 = 1.03125; S = mean(1, .5, .25, .25) = 0.5
    loss = -0.225 + 0.5 * 1.03125 - 0.02 * 0.5 = 0.280625
    """
    old = torch.tensor([[-1.0, -0.7, -2.0, -0.3]], dtype=F64)
    ratio = torch.tensor([[1.5, 0.5, 0.5, 1.0]], dtype=F64)
    log_probs = (old + ratio.log()).requires_grad_()
    advantages = torch.tensor([[1.0, -1.0, 2.0, -0.5]], dtype=F64)
    returns = torch.tensor([[1.0, 2.0, -1.0, 0.0]], dtype=F64)
    values = (returns + torch.tensor([[0.5, -2.0, 0.0, 3.0]], dtype=F64)).requires_grad_()
    entropy = torch.tensor([[1.0, 0.5, 0.25, 0.25]], dtype=F64, requires_grad=True)
    return log_probs, old, advantages, entropy, values, returns


def run_loss(case):
    return ppo_loss(*case, clip=0.2, value_coef=0.5, entropy_coef=0.02, huber_delta=1.0)


def test_ppo_loss_value_matches_hand_computation():
    loss, metrics = run_loss(hand_case())
    torch.testing.assert_close(loss, torch.tensor([0.280625], dtype=F64))
    torch.testing.assert_close(metrics["policy_loss"], torch.tensor([-0.225], dtype=F64))
    torch.testing.assert_close(metrics["value_loss"], torch.tensor([1.03125], dtype=F64))
    torch.testing.assert_close(metrics["entropy"], torch.tensor([0.5], dtype=F64))
    torch.testing.assert_close(metrics["clip_fraction"], torch.tensor([0.75], dtype=F64))
    kl = ((0.5 - math.log(1.5)) + 2 * (-0.5 - math.log(0.5)) + 0.0) / 4
    torch.testing.assert_close(metrics["approx_kl"], torch.tensor([kl], dtype=F64))


def test_ppo_loss_clipped_samples_get_no_policy_gradient_on_either_side():
    case = hand_case()
    loss, _ = run_loss(case)
    loss.sum().backward()
    log_probs, values, entropy = case[0], case[4], case[3]
    # d loss / d log_prob_i = -r_i A_i / 4 when unclipped, 0 when clipped (samples 1 and 2)
    expected = torch.tensor([[0.0, 0.0, -0.5 * 2.0 / 4, -1.0 * -0.5 / 4]], dtype=F64)
    torch.testing.assert_close(log_probs.grad, expected)
    # Huber gradient: residual inside delta, +-delta outside; times value_coef / 4
    clipped_residual = torch.tensor([[0.5, -1.0, 0.0, 1.0]], dtype=F64)
    torch.testing.assert_close(values.grad, 0.5 / 4 * clipped_residual)
    torch.testing.assert_close(entropy.grad, torch.full((1, 4), -0.02 / 4, dtype=F64))


def test_ppo_loss_members_are_independent_means():
    first = hand_case()
    second = [t.detach().flip(1) * 0.7 for t in hand_case()]
    stacked = [torch.cat([a.detach(), b]) for a, b in zip(first, second, strict=True)]
    loss, metrics = run_loss(stacked)
    loss_first, _ = run_loss([t.detach() for t in first])
    loss_second, _ = run_loss(second)
    torch.testing.assert_close(loss, torch.cat([loss_first, loss_second]))
    assert metrics["approx_kl"].shape == (2,)


def test_log_prob_and_entropy_match_closed_forms():
    logits = torch.tensor([[[0.0, 0.0, 0.0, 0.0], [math.log(3.0), 0.0, -50.0, -50.0]]], dtype=F64)
    actions = torch.tensor([[2, 0]])
    log_probs, entropy = log_prob_and_entropy(logits, actions)
    # uniform over 4: log(1/4), entropy ln 4; second row ~ (3/4, 1/4): entropy of a coin
    expected = torch.tensor([[math.log(0.25), math.log(0.75)]], dtype=F64)
    torch.testing.assert_close(log_probs, expected)
    coin = -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    torch.testing.assert_close(entropy, torch.tensor([[math.log(4.0), coin]], dtype=F64))


def test_normalise_advantages_per_member_zero_mean_unit_std():
    advantages = torch.tensor([[1.0, 2.0, 3.0, 4.0], [10.0, 10.0, 30.0, 30.0]], dtype=F64)
    normalised = normalise_advantages(advantages)
    # member 0: mean 2.5, population std sqrt(1.25); member 1: mean 20, std 10
    expected_0 = (advantages[0] - 2.5) / (math.sqrt(1.25) + 1e-8)
    torch.testing.assert_close(normalised[0], expected_0)
    torch.testing.assert_close(normalised[1], torch.tensor([-1.0, -1.0, 1.0, 1.0], dtype=F64))


def test_explained_variance_perfect_constant_and_degenerate():
    returns = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [5.0, 5.0, 5.0]], dtype=F64)
    values = torch.tensor([[1.0, 2.0, 3.0], [2.0, 2.0, 2.0], [0.0, 1.0, 2.0]], dtype=F64)
    result = explained_variance(values, returns)
    assert result[0].item() == 1.0 and result[1].item() == 0.0 and math.isnan(result[2].item())


def test_clip_grad_norm_per_member_matches_torch_on_each_member():
    generator = torch.Generator().manual_seed(0)
    grads = [torch.randn(3, 4, 5, generator=generator), torch.randn(3, 1, 5, generator=generator)]
    grads[0][1] *= 1e-3  # member 1 is below the threshold and must be left alone
    stacked = [torch.nn.Parameter(torch.zeros_like(g)) for g in grads]
    for parameter, grad in zip(stacked, grads, strict=True):
        parameter.grad = grad.clone()
    norms = clip_grad_norm_per_member(stacked, max_norm=0.5)
    for member in range(3):
        separate = [torch.nn.Parameter(torch.zeros_like(g[member])) for g in grads]
        for parameter, grad in zip(separate, grads, strict=True):
            parameter.grad = grad[member].clone()
        norm = torch.nn.utils.clip_grad_norm_(separate, max_norm=0.5)
        torch.testing.assert_close(norms[member], norm)
        for parameter, single in zip(stacked, separate, strict=True):
            torch.testing.assert_close(parameter.grad[member], single.grad)


@pytest.mark.parametrize(
    ("field", "value"),
    [("clip", 0.0), ("gamma", 1.5), ("epochs", 0), ("minibatches", 2.5), ("max_grad_norm", -1.0),
     ("learning_rate", float("nan")), ("entropy_coef", -0.1)],
)
def test_ppo_config_rejects_invalid_values_with_field_name(field, value):
    with pytest.raises(ValueError, match=f"PPOConfig.{field}"):
        PPOConfig(**{field: value})


def test_ppo_config_defaults_are_the_papers():
    config = PPOConfig()
    assert (config.learning_rate, config.clip, config.gamma, config.gae_lambda) == (
        0.002, 0.2, 0.99, 0.95)
    assert (config.value_coef, config.entropy_coef) == (0.5, 0.02)
