"""bfloat16 matrix products in the PPO update (``PPOConfig.matmul_dtype``): close to float32,
gradients in the same direction, parameters stay float32, reproducible bit for bit (also across
thread counts); and the default float32 forward is exactly the plain layer-by-layer computation."""

from __future__ import annotations

import pytest
import torch
from test_rl_population import single_torch_thread  # noqa: F401  (autouse fixture)

from rl import (
    MATMUL_DTYPES,
    SHUFFLE_STREAM,
    PopulationActorCritic,
    PPOConfig,
    Rollout,
    log_prob_and_entropy,
    make_optimiser,
    member_generators,
    normalise_advantages,
    ppo_loss,
    ppo_update,
)

# the trainer's sizes: 128-wide layers, 100 samples per member and minibatch, 4 actions
POPULATION, SAMPLES, ACTIONS = 3, 100, 4


def fixed_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    """Observations of the trainer's scale (O(0.1)-O(1)), actions, advantages and returns."""
    generator = torch.Generator().manual_seed(seed)
    shape = (POPULATION, SAMPLES)
    return {
        "observations": 0.5 * torch.randn(*shape, 1, generator=generator),
        "actions": torch.randint(0, ACTIONS, shape, generator=generator),
        "old_log_probs": torch.full(shape, -1.386),
        "advantages": torch.randn(shape, generator=generator),
        "returns": torch.randn(shape, generator=generator),
    }


def loss_and_gradients(model: PopulationActorCritic, batch: dict[str, torch.Tensor],
                       matmul_dtype: torch.dtype | None):
    """The PPO loss [P] of ``batch`` and each member's gradient, flattened over all parameters."""
    model.zero_grad(set_to_none=True)
    logits = model.actor(batch["observations"], matmul_dtype=matmul_dtype)
    values = model.critic(batch["observations"], matmul_dtype=matmul_dtype)
    log_probs, entropy = log_prob_and_entropy(logits, batch["actions"])
    loss, _ = ppo_loss(log_probs, batch["old_log_probs"],
                       normalise_advantages(batch["advantages"]), entropy, values,
                       batch["returns"], clip=0.2, value_coef=0.5, entropy_coef=0.02,
                       huber_delta=1.0)
    loss.sum().backward()
    gradients = torch.cat([p.grad.reshape(POPULATION, -1) for p in model.parameters()], dim=1)
    return loss.detach(), gradients


def trained_model() -> PopulationActorCritic:
    """A model whose parameters are not at initialisation (biases non-zero, heads not tiny), as
    after some training: a few float32 Adam steps on the fixed batch."""
    model = PopulationActorCritic(POPULATION, 1, ACTIONS, seeds=[1, 2, 3])
    optimiser = torch.optim.Adam(model.parameters(), lr=0.01)
    for step in range(20):
        loss_and_gradients(model, fixed_batch(100 + step), None)
        optimiser.step()
    return model


def test_bfloat16_loss_is_close_to_float32_and_gradients_point_the_same_way():
    model = trained_model()
    batch = fixed_batch()
    loss32, gradient32 = loss_and_gradients(model, batch, None)
    loss16, gradient16 = loss_and_gradients(model, batch, torch.bfloat16)
    # bfloat16 keeps 8 significant bits: a few parts in 1,000 on the loss
    # (measured: loss within 4e-5, cosine >= 0.99993, norm ratio within 0.002)
    torch.testing.assert_close(loss16, loss32, rtol=0, atol=2e-4)
    cosine = torch.nn.functional.cosine_similarity(gradient16, gradient32, dim=1)
    assert (cosine > 0.9995).all(), cosine
    ratio = gradient16.norm(dim=1) / gradient32.norm(dim=1)
    assert ((ratio - 1).abs() < 0.01).all(), ratio
    assert not torch.equal(gradient16, gradient32)  # the option does change the arithmetic
    assert all(p.grad.dtype == torch.float32 for p in model.parameters())


def test_bfloat16_forward_outputs_are_float32_and_close():
    model = trained_model()
    observations = fixed_batch()["observations"]
    for network in (model.actor, model.critic):
        exact = network(observations)
        rounded = network(observations, matmul_dtype=torch.bfloat16)
        assert rounded.dtype == torch.float32 and rounded.shape == exact.shape
        scale = exact.abs().max()
        assert (rounded - exact).abs().max() < 1e-2 * scale  # measured <= 4.4e-3


def test_default_forward_is_the_plain_layer_by_layer_computation_bit_for_bit():
    """In-place ReLUs and the dtype handling change nothing in float32 (outputs and gradients)."""
    model = trained_model()
    observations = fixed_batch()["observations"]
    for network in (model.actor, model.critic):
        hidden = observations
        for index, (weight, bias) in enumerate(zip(network.weights, network.biases,
                                                   strict=True)):
            hidden = torch.baddbmm(bias, hidden, weight)
            if index < len(network.weights) - 1:
                hidden = torch.relu(hidden)
        plain = hidden.squeeze(-1) if network.squeeze_output else hidden
        plain_gradients = torch.autograd.grad(plain.square().sum(), list(network.parameters()))
        output = network(observations)
        gradients = torch.autograd.grad(output.square().sum(), list(network.parameters()))
        assert torch.equal(output, plain)
        for gradient, plain_gradient in zip(gradients, plain_gradients, strict=True):
            assert torch.equal(gradient, plain_gradient)


def train_bfloat16(seeds: list[int], updates: int = 2,
                   matmul_dtype: str | None = "bfloat16") -> dict[str, torch.Tensor]:
    """``updates`` PPO updates at the trainer's sizes (400 samples per member), in bfloat16
    unless ``matmul_dtype`` says otherwise."""
    config = PPOConfig(epochs=2, minibatches=4, max_grad_norm=0.5, matmul_dtype=matmul_dtype)
    generator = torch.Generator().manual_seed(5)
    shape = (len(seeds), 40, 10)
    observations = torch.randn(*shape, 1, generator=generator)
    actions = torch.randint(0, ACTIONS, shape, generator=generator)
    rewards = torch.rand(shape, generator=generator)
    model = PopulationActorCritic(len(seeds), 1, ACTIONS, seeds=seeds)
    optimiser = make_optimiser(model, config)
    shuffle = member_generators(seeds, SHUFFLE_STREAM)
    for _ in range(updates):
        with torch.no_grad():
            log_p = torch.log_softmax(model.actor(observations), -1)
            rollout = Rollout(
                observations=observations, actions=actions, rewards=rewards,
                log_probs=log_p.gather(-1, actions[..., None]).squeeze(-1),
                values=model.critic(observations), last_value=model.critic(observations[:, 0]),
            )
        metrics = ppo_update(model, optimiser, rollout, config, shuffle)
        assert all(torch.isfinite(value).all() for name, value in metrics.items()
                   if name != "explained_variance")
    return model.state_dict()


def test_bfloat16_training_is_bitwise_reproducible_with_one_or_two_threads():
    """As the float32 path (tests/test_rl_population.py): same seeds, same parameters, whatever
    the thread count (oneDNN splits these batched products over the batch, not the sums)."""
    seeds = [3, 7, 11]
    torch.set_num_threads(1)
    one = train_bfloat16(seeds)
    torch.set_num_threads(2)
    two, again = train_bfloat16(seeds), train_bfloat16(seeds)
    initial = PopulationActorCritic(len(seeds), 1, ACTIONS, seeds=seeds).state_dict()
    for name in one:
        assert one[name].dtype == torch.float32, name  # master weights stay float32
        assert torch.equal(one[name], two[name]), name
        assert torch.equal(two[name], again[name]), name
    assert (one["actor.weights.1"] - initial["actor.weights.1"]).abs().max() > 1e-3


def test_float32_matmul_dtype_is_the_default_path_bit_for_bit():
    """``matmul_dtype="float32"`` through ``ppo_update`` trains exactly as the default."""
    named = train_bfloat16([3, 7], matmul_dtype="float32")
    default = train_bfloat16([3, 7], matmul_dtype=None)
    for name, value in default.items():
        assert torch.equal(named[name], value), name


def test_matmul_dtype_is_validated_and_defaults_to_the_parameters_dtype():
    assert PPOConfig().matmul_dtype is None
    assert MATMUL_DTYPES == ("float32", "bfloat16")
    assert PPOConfig(matmul_dtype="bfloat16").matmul_dtype == "bfloat16"
    for wrong in ("float16", "bf16", "half", torch.bfloat16):
        with pytest.raises(ValueError, match="matmul_dtype"):
            PPOConfig(matmul_dtype=wrong)
