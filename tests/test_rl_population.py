"""A population of trainings equals separate trainings with the same seeds, and is reproducible."""

from __future__ import annotations

import pytest
import torch

from rl import (
    ACTION_STREAM,
    SHUFFLE_STREAM,
    PopulationActorCritic,
    PPOConfig,
    Rollout,
    make_optimiser,
    member_generators,
    ppo_update,
)

STEPS, BATCH, OBSERVATION_DIM, ACTIONS = 6, 5, 2, 3
SCHEDULES = {
    "full_batch_paper_default": PPOConfig(epochs=4),
    "minibatched_clipped": PPOConfig(epochs=3, minibatches=4, max_grad_norm=0.3),
    "minibatched_raw_advantages": PPOConfig(epochs=2, minibatches=3, normalize_advantages=False),
}


@pytest.fixture(autouse=True)
def single_torch_thread():
    """These networks are tiny: one thread is faster and immune to a busy second core."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def fixed_data(seed: int, updates: int, dtype: torch.dtype):
    """Observations, actions and rewards of one member for ``updates`` updates, from its seed."""
    generator = torch.Generator().manual_seed(1000 + seed)
    shape = (updates, STEPS, BATCH)
    return (
        torch.randn(*shape, OBSERVATION_DIM, generator=generator, dtype=dtype),
        torch.randint(0, ACTIONS, shape, generator=generator),
        torch.randn(*shape, generator=generator, dtype=dtype),
        torch.randn(updates, BATCH, OBSERVATION_DIM, generator=generator, dtype=dtype),
    )


def train_on_fixed_data(seeds, config, updates, dtype):
    """``updates`` PPO updates of a population on fixed per-member data; the final state."""
    model = PopulationActorCritic(len(seeds), OBSERVATION_DIM, ACTIONS, hidden=(16, 16),
                                  seeds=seeds, dtype=dtype)
    optimiser = make_optimiser(model, config)
    shuffle = member_generators(seeds, SHUFFLE_STREAM)
    data = [fixed_data(seed, updates, dtype) for seed in seeds]
    history = []
    for update in range(updates):
        observations, actions, rewards, final = (
            torch.stack([member[i][update] for member in data]) for i in range(4)
        )
        with torch.no_grad():
            log_probs = torch.log_softmax(model.actor(observations), -1)
            rollout = Rollout(
                observations=observations, actions=actions,
                log_probs=log_probs.gather(-1, actions[..., None]).squeeze(-1),
                rewards=rewards, values=model.critic(observations),
                last_value=model.critic(final),
            )
        history.append(ppo_update(model, optimiser, rollout, config, shuffle))
    return model.state_dict(), history


@pytest.mark.parametrize("schedule", sorted(SCHEDULES))
@pytest.mark.parametrize(
    ("dtype", "tolerance"), [(torch.float64, 1e-12), (torch.float32, 2e-5)], ids=["f64", "f32"]
)
def test_population_of_two_equals_two_separate_runs(schedule, dtype, tolerance):
    config = SCHEDULES[schedule]
    # the metrics are held as tightly as the parameters in f64; in f32 as before
    metric_rtol, metric_atol = (tolerance, tolerance) if dtype == torch.float64 else (1e-4, 1e-5)
    pair_state, pair_history = train_on_fixed_data([3, 7], config, updates=3, dtype=dtype)
    for member, seed in enumerate([3, 7]):
        alone_state, alone_history = train_on_fixed_data([seed], config, updates=3, dtype=dtype)
        for name, value in alone_state.items():
            torch.testing.assert_close(pair_state[name][member], value[0], rtol=tolerance,
                                       atol=tolerance, msg=f"{schedule} {name}")
        for pair_metrics, alone_metrics in zip(pair_history, alone_history, strict=True):
            for name, value in alone_metrics.items():
                torch.testing.assert_close(pair_metrics[name][member], value[0],
                                           rtol=metric_rtol, atol=metric_atol,
                                           equal_nan=True)
    moved = pair_state["actor.weights.0"] - PopulationActorCritic(
        2, OBSERVATION_DIM, ACTIONS, hidden=(16, 16), seeds=[3, 7], dtype=dtype
    ).state_dict()["actor.weights.0"]
    assert moved.abs().max() > 1e-3  # the updates did change the parameters


def train_on_policy(seeds, config, updates):
    """On-policy training in float64 on a toy task (reward 1 for action = sign of obs[0])."""
    model = PopulationActorCritic(len(seeds), OBSERVATION_DIM, ACTIONS, hidden=(16, 16),
                                  seeds=seeds, dtype=torch.float64)
    optimiser = make_optimiser(model, config)
    actions_rng = member_generators(seeds, ACTION_STREAM)
    environment_rng = member_generators(seeds, 9)
    shuffle = member_generators(seeds, SHUFFLE_STREAM)
    rollout = Rollout.allocate(len(seeds), STEPS, BATCH, OBSERVATION_DIM, dtype=torch.float64)

    def observe():
        return torch.stack([torch.randn(BATCH, OBSERVATION_DIM, generator=g, dtype=torch.float64)
                            for g in environment_rng])

    observations = observe()
    for _ in range(updates):
        for step in range(STEPS):
            actions, log_probs, values = model.act(observations, actions_rng)
            rewards = (actions == (observations[..., 0] > 0).long()).double()
            rollout.record(step, observations, actions, log_probs, values, rewards)
            observations = observe()
        rollout.record_last_value(model.critic(observations).detach())
        ppo_update(model, optimiser, rollout, config, shuffle)
    return model.state_dict()


def test_on_policy_population_training_equals_separate_runs():
    config = SCHEDULES["minibatched_clipped"]
    pair = train_on_policy([3, 7], config, updates=3)
    for member, seed in enumerate([3, 7]):
        alone = train_on_policy([seed], config, updates=3)
        for name, value in alone.items():
            torch.testing.assert_close(pair[name][member], value[0], rtol=1e-12, atol=1e-12)


def test_same_seed_gives_bitwise_identical_training_with_one_or_two_threads():
    """At the trainer's sizes (128-wide layers, 400 samples per member), where matrix products
    and reductions are big enough for torch to split them across threads."""
    seeds, config = [3, 7], PPOConfig(epochs=1, minibatches=2, max_grad_norm=0.5)
    generator = torch.Generator().manual_seed(5)
    shape = (len(seeds), 40, 10)
    observations = torch.randn(*shape, 1, generator=generator)
    actions = torch.randint(0, 4, shape, generator=generator)
    rewards = torch.rand(shape, generator=generator)

    def train():
        model = PopulationActorCritic(len(seeds), 1, 4, seeds=seeds)
        optimiser = make_optimiser(model, config)
        shuffle = member_generators(seeds, SHUFFLE_STREAM)
        for _ in range(2):
            with torch.no_grad():
                log_p = torch.log_softmax(model.actor(observations), -1)
                rollout = Rollout(
                    observations=observations, actions=actions, rewards=rewards,
                    log_probs=log_p.gather(-1, actions[..., None]).squeeze(-1),
                    values=model.critic(observations), last_value=model.critic(observations[:, 0]),
                )
            ppo_update(model, optimiser, rollout, config, shuffle)
        return model.state_dict()

    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = train()
        torch.set_num_threads(2)
        two, again = train(), train()
    finally:
        torch.set_num_threads(threads)
    for name in one:
        assert torch.equal(one[name], two[name]), name
        assert torch.equal(two[name], again[name]), name


def test_minibatching_without_generator_is_rejected_with_a_fix():
    model = PopulationActorCritic(1, 1, 4, hidden=(8,), seeds=[0])
    rollout = Rollout.allocate(1, 4, 2, 1)
    config = PPOConfig(minibatches=2)
    with pytest.raises(ValueError, match="member_generators"):
        ppo_update(model, make_optimiser(model, config), rollout, config)


def reference_member_update(model, member, rollout, config, epochs):
    """Full-batch PPO for one member written independently: nn.Linear networks, a Python GAE
    loop, torch.distributions.Categorical, smooth_l1 (= Huber at delta 1) and its own Adam."""

    def linear_stack(network):
        layers = []
        for index, (weight, bias) in enumerate(zip(network.weights, network.biases, strict=True)):
            layer = torch.nn.Linear(weight.shape[1], weight.shape[2], dtype=torch.float64)
            with torch.no_grad():
                layer.weight.copy_(weight[member].T)
                layer.bias.copy_(bias[member, 0])
            layers.append(layer)
            if index < len(network.weights) - 1:
                layers.append(torch.nn.ReLU())
        return torch.nn.Sequential(*layers)

    actor, critic = linear_stack(model.actor), linear_stack(model.critic)
    optimiser = torch.optim.Adam([*actor.parameters(), *critic.parameters()],
                                 lr=config.learning_rate, eps=config.adam_eps)
    rewards, values = rollout.rewards[member], rollout.values[member]  # [T, B]
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in reversed(range(steps)):
        next_value = rollout.last_value[member] if t == steps - 1 else values[t + 1]
        running = rewards[t] + config.gamma * next_value - values[t] + (
            config.gamma * config.gae_lambda * running)
        advantages[t] = running
    returns = (advantages + values).flatten()
    advantages = advantages.flatten()
    advantages = (advantages - advantages.mean()) / (advantages.std(correction=0) + 1e-8)
    observations = rollout.observations[member].reshape(-1, rollout.observations.shape[-1])
    actions = rollout.actions[member].flatten()
    old = rollout.log_probs[member].flatten()
    for _ in range(epochs):
        distribution = torch.distributions.Categorical(logits=actor(observations))
        ratio = (distribution.log_prob(actions) - old).exp()
        clipped = ratio.clamp(1 - config.clip, 1 + config.clip)
        policy = -torch.min(ratio * advantages, clipped * advantages).mean()
        value = torch.nn.functional.smooth_l1_loss(critic(observations).squeeze(-1), returns)
        loss = policy + config.value_coef * value - config.entropy_coef * distribution.entropy(
        ).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return actor, critic


def test_update_equals_independent_single_network_reference():
    seeds, config = [4, 9], PPOConfig(epochs=3)
    model = PopulationActorCritic(2, OBSERVATION_DIM, ACTIONS, hidden=(8, 8), seeds=seeds,
                                  dtype=torch.float64)
    observations, actions, rewards, final = (
        torch.stack([fixed_data(seed, 1, torch.float64)[i][0] for seed in seeds])
        for i in range(4)
    )
    with torch.no_grad():
        log_probs = torch.log_softmax(model.actor(observations), -1)
        rollout = Rollout(
            observations=observations, actions=actions,
            log_probs=log_probs.gather(-1, actions[..., None]).squeeze(-1) + 0.1 * rewards,
            rewards=rewards, values=model.critic(observations), last_value=model.critic(final),
        )
    references = [reference_member_update(model, k, rollout, config, 3) for k in range(2)]
    metrics = ppo_update(model, make_optimiser(model, config), rollout, config)
    assert (metrics["clip_fraction"] > 0).all()  # the perturbed old log-probs exercise clipping
    for member, (actor, critic) in enumerate(references):
        for network, reference in ((model.actor, actor), (model.critic, critic)):
            linears = [layer for layer in reference if isinstance(layer, torch.nn.Linear)]
            for weight, bias, layer in zip(network.weights, network.biases, linears, strict=True):
                torch.testing.assert_close(weight[member], layer.weight.T.detach())
                torch.testing.assert_close(bias[member, 0], layer.bias.detach())
