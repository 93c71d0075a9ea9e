"""Stacked population networks: per-member maths, seeding, sampling and member checkpoints."""

from __future__ import annotations

import math

import pytest
import torch

from rl import (
    ACTION_STREAM,
    PopulationActorCritic,
    PopulationMLP,
    member_generators,
    permutations,
    sample_actions,
)


@pytest.fixture(autouse=True)
def single_torch_thread():
    """These networks are tiny: one thread is faster and immune to a busy second core."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_stacked_forward_equals_per_member_matrix_products():
    model = PopulationActorCritic(3, observation_dim=2, n_actions=4, seeds=[0, 1, 2],
                                  dtype=torch.float64)
    observations = torch.randn(3, 5, 6, 2, dtype=torch.float64)
    logits = model.actor(observations)
    values = model.critic(observations)
    assert logits.shape == (3, 5, 6, 4) and values.shape == (3, 5, 6)
    for member in range(3):
        for network, output in ((model.actor, logits), (model.critic, values)):
            hidden = observations[member]
            for index, (weight, bias) in enumerate(
                zip(network.weights, network.biases, strict=True)
            ):
                hidden = hidden @ weight[member] + bias[member, 0]
                if index < len(network.weights) - 1:
                    hidden = hidden.clamp_min(0.0)
            expected = hidden.squeeze(-1) if network.squeeze_output else hidden
            torch.testing.assert_close(output[member], expected)


def test_member_initialisation_depends_on_its_own_seed_only():
    population = PopulationActorCritic(3, 1, 4, seeds=[5, 3, 7])
    for member, seed in enumerate([5, 3, 7]):
        alone = PopulationActorCritic(1, 1, 4, seeds=[seed])
        for name, value in alone.state_dict().items():
            assert torch.equal(population.state_dict()[name][member], value[0]), name
    assert not torch.equal(population.actor.weights[0][0], population.actor.weights[0][1])


@pytest.mark.parametrize(("network", "output_gain"), [("actor", 0.01), ("critic", 1.0)])
def test_orthogonal_initialisation_gains_and_zero_biases(network, output_gain):
    model = PopulationActorCritic(2, 3, 4, hidden=(16, 8), seeds=[0, 1], dtype=torch.float64)
    mlp = getattr(model, network)
    gains = [math.sqrt(2.0), math.sqrt(2.0), output_gain]
    for weight, bias, gain in zip(mlp.weights, mlp.biases, gains, strict=True):
        for member in range(2):
            matrix = weight[member] / gain  # [in, out]: the smaller side is orthonormal
            small = min(matrix.shape)
            gram = matrix.T @ matrix if matrix.shape[0] >= matrix.shape[1] else matrix @ matrix.T
            torch.testing.assert_close(gram, torch.eye(small, dtype=torch.float64))
        assert torch.count_nonzero(bias) == 0


def test_lecun_normal_initialisation_has_variance_one_over_fan_in():
    mlp = PopulationMLP(1, (400, 300, 2))
    mlp.initialise_member(0, torch.Generator().manual_seed(0), scheme="lecun_normal")
    weight = mlp.weights[0][0]
    assert abs(weight.var().item() * 400 - 1.0) < 0.02
    assert weight.abs().max().item() <= 2 / 0.87962566103423978 / 20 + 1e-6  # truncated at 2 sd


def test_member_checkpoint_round_trip_leaves_other_members_untouched():
    source = PopulationActorCritic(2, 1, 4, seeds=[11, 12])
    target = PopulationActorCritic(3, 1, 4, seeds=[0, 1, 2])
    before = {name: value.clone() for name, value in target.state_dict().items()}
    state = source.member_state_dict(1)
    target.load_member_state_dict(2, state)
    observations = torch.randn(3, 7, 1)
    torch.testing.assert_close(target.actor(observations)[2],
                               source.actor(observations[[0, 2]])[1], rtol=0, atol=0)
    for name, value in target.state_dict().items():
        assert torch.equal(value[:2], before[name][:2])
        assert torch.equal(value[2], state[name])
    state["actor.weights.0"] += 1.0  # the extracted state is a copy, not a view
    assert not torch.equal(target.state_dict()["actor.weights.0"][2], state["actor.weights.0"])


def test_member_checkpoint_rejects_other_architecture():
    small = PopulationActorCritic(1, 1, 4, hidden=(8, 8), seeds=[0])
    large = PopulationActorCritic(1, 1, 4, hidden=(16, 16), seeds=[0])
    with pytest.raises(ValueError, match="shape"):
        large.load_member_state_dict(0, small.member_state_dict(0))
    with pytest.raises(ValueError, match="missing keys"):
        PopulationActorCritic(1, 1, 4, hidden=(8,), seeds=[0]).load_member_state_dict(
            0, small.member_state_dict(0))
    with pytest.raises(IndexError):
        small.member_state_dict(1)


def test_gumbel_max_sampling_frequencies_match_softmax():
    probabilities = torch.tensor([0.1, 0.2, 0.3, 0.4])
    logits = probabilities.log().expand(2, 40_000, 4)
    actions = sample_actions(logits, torch.Generator().manual_seed(0))
    frequencies = torch.stack([torch.bincount(a, minlength=4) for a in actions]).float() / 40_000
    # binomial standard error <= 0.0025; 5 sigma
    assert (frequencies - probabilities).abs().max().item() < 0.0125


def test_per_member_generators_make_actions_independent_of_population_size():
    seeds = [3, 7]
    pair = PopulationActorCritic(2, 1, 4, seeds=seeds)
    observations = torch.randn(2, 10, 1)
    actions, log_probs, values = pair.act(observations, member_generators(seeds, ACTION_STREAM))
    for member, seed in enumerate(seeds):
        alone = PopulationActorCritic(1, 1, 4, seeds=[seed])
        single = alone.act(observations[member : member + 1],
                           member_generators([seed], ACTION_STREAM))
        assert torch.equal(single[0][0], actions[member])
        torch.testing.assert_close(single[1][0], log_probs[member])
        torch.testing.assert_close(single[2][0], values[member])


def test_act_log_probs_are_those_of_the_sampled_actions():
    model = PopulationActorCritic(2, 1, 4, seeds=[0, 1], initialisation="lecun_normal")
    observations = torch.randn(2, 50, 1)
    actions, log_probs, _ = model.act(observations, torch.Generator().manual_seed(0))
    expected = torch.log_softmax(model.actor(observations), -1).gather(-1, actions[..., None])
    torch.testing.assert_close(log_probs, expected.squeeze(-1).detach())


def test_permutations_are_permutations_and_per_member_reproducible():
    shared = permutations(3, 50, torch.Generator().manual_seed(0), torch.device("cpu"))
    per_member = permutations(3, 50, member_generators([1, 2, 3], 2), torch.device("cpu"))
    for rows in (shared, per_member):
        assert torch.equal(rows.sort(dim=1).values, torch.arange(50).expand(3, 50))
    alone = permutations(1, 50, member_generators([2], 2), torch.device("cpu"))
    assert torch.equal(alone[0], per_member[1])


def test_constructor_errors_say_what_is_wrong():
    with pytest.raises(ValueError, match="2 seeds for a population of 3"):
        PopulationActorCritic(3, 1, 4, seeds=[0, 1])
    with pytest.raises(ValueError, match="seeds is required"):
        PopulationActorCritic(3, 1, 4)
    model = PopulationActorCritic(2, 1, 4, seeds=[0, 1])
    with pytest.raises(ValueError, match="last input dimension must be 1"):
        model.actor(torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="population=2"):
        model.actor(torch.zeros(3, 5, 1))
    with pytest.raises(ValueError, match="3 generators for a population of 2"):
        model.act(torch.zeros(2, 5, 1), member_generators([0, 1, 2], ACTION_STREAM))
