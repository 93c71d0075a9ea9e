"""Stacked multilayer perceptrons: P independent networks evaluated as batched matrix products.

A population of P networks with the same architecture keeps each layer's weights in one tensor
[P, in, out] and its biases in [P, 1, out]; a forward pass over inputs [P, N, in] is one
``torch.baddbmm`` per layer. Member k only ever touches slice k, so its outputs and gradients are
those of a separate network (up to floating-point summation order inside the matrix product).

The matrix products can run in a lower precision than the parameters (``forward(...,
matmul_dtype=torch.bfloat16)``): weights, biases and activations are cast to that dtype layer by
layer (bfloat16 products accumulate in float32 inside oneDNN/cuBLAS; each layer's output is
rounded to bfloat16), the outputs are cast back, and gradients reach the parameters in their
own dtype. ``rl.PPOConfig.matmul_dtype`` uses it for the update.

Initialisation is per member and seeded by that member's own seed, so member k of a population
equals a population of one built with the same seed, whatever P is and whichever device is used
(weights are drawn on the CPU in float64, then cast and moved).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from rl.sampling import INITIALISATION_STREAM, GeneratorLike, derive_seed, sample_actions

INITIALISATIONS = ("orthogonal", "lecun_normal")
"""Weight initialisation schemes.

``orthogonal``: orthogonal matrices, gain sqrt(2) for ReLU hidden layers, a chosen gain for the
output layer (0.01 actor head, 1.0 critic head), zero biases -- the openai/baselines, CleanRL and
SB3 default. ``lecun_normal``: truncated normal with variance 1/fan_in, zero biases -- the flax
``Dense`` default used by the SwarmRL code the paper trained with.
"""


class PopulationMLP(nn.Module):
    """P independent ReLU multilayer perceptrons with stacked weights.

    Parameters are ``weights.{i}`` [P, in_i, out_i] and ``biases.{i}`` [P, 1, out_i]. They are
    created as zeros: call :meth:`initialise_member` for each member (``PopulationActorCritic``
    does this from the members' seeds).

    Args:
        population: Number of members P (>= 1).
        layer_sizes: Input size, hidden sizes and output size, e.g. ``(1, 128, 128, 4)``.
        squeeze_output: If true the output size must be 1 and it is dropped from the result
            (a value head returning [P, ...] instead of [P, ..., 1]).
        dtype: Parameter dtype.
        device: Parameter device.
    """

    def __init__(
        self,
        population: int,
        layer_sizes: Sequence[int],
        squeeze_output: bool = False,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        sizes = tuple(int(s) for s in layer_sizes)
        if population < 1:
            raise ValueError(f"population must be at least 1, got {population}")
        if len(sizes) < 2 or min(sizes) < 1:
            raise ValueError(
                f"layer_sizes must list at least an input and an output size, all >= 1; "
                f"got {tuple(layer_sizes)}"
            )
        if squeeze_output and sizes[-1] != 1:
            raise ValueError(f"squeeze_output needs an output size of 1, got {sizes[-1]}")
        self.population = int(population)
        self.layer_sizes = sizes
        self.squeeze_output = squeeze_output
        self.weights = nn.ParameterList(
            nn.Parameter(torch.zeros(population, n_in, n_out, dtype=dtype, device=device))
            for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True)
        )
        self.biases = nn.ParameterList(
            nn.Parameter(torch.zeros(population, 1, n_out, dtype=dtype, device=device))
            for n_out in sizes[1:]
        )

    @torch.no_grad()
    def initialise_member(
        self,
        member: int,
        generator: torch.Generator,
        scheme: str = "orthogonal",
        output_gain: float = 1.0,
        hidden_gain: float = math.sqrt(2.0),
    ) -> None:
        """Draw member ``member``'s weights from ``generator`` (a CPU generator); biases become 0.

        Layers are drawn in order, first to last, in float64 on the CPU, then cast to the
        parameter dtype and device, so the result depends on the generator state only.

        Args:
            member: Index k in [0, P).
            generator: CPU ``torch.Generator``; it is advanced by the draws.
            scheme: One of :data:`INITIALISATIONS`.
            output_gain: Gain of the last layer for ``orthogonal`` (ignored otherwise).
            hidden_gain: Gain of the hidden layers for ``orthogonal`` (ignored otherwise).
        """
        if scheme not in INITIALISATIONS:
            raise ValueError(f"unknown initialisation {scheme!r}; choose one of {INITIALISATIONS}")
        last = len(self.weights) - 1
        for index, weight in enumerate(self.weights):
            n_in, n_out = weight.shape[1:]
            drawn = torch.empty(n_out, n_in, dtype=torch.float64)  # torch's [out, in] convention
            if scheme == "orthogonal":
                gain = output_gain if index == last else hidden_gain
                nn.init.orthogonal_(drawn, gain=gain, generator=generator)
            else:
                # truncated at two standard deviations, rescaled so the variance is 1/fan_in
                std = math.sqrt(1.0 / n_in) / 0.87962566103423978
                nn.init.trunc_normal_(drawn, std=std, a=-2 * std, b=2 * std, generator=generator)
            weight[member].copy_(drawn.T)
            self.biases[index][member].zero_()

    def forward(
        self, inputs: torch.Tensor, matmul_dtype: torch.dtype | None = None
    ) -> torch.Tensor:
        """Evaluate all members: inputs [P, *batch, in] -> outputs [P, *batch, out].

        Member k sees only ``inputs[k]``. With ``squeeze_output`` the result is [P, *batch].

        Args:
            inputs: [P, *batch, in], in the parameters' dtype.
            matmul_dtype: Dtype of the matrix products and of the hidden activations (e.g.
                ``torch.bfloat16``); ``None`` = the parameters' dtype (exact path). The outputs
                are in the parameters' dtype either way.
        """
        if inputs.dim() < 2 or inputs.shape[0] != self.population:
            raise ValueError(
                f"inputs must be [population={self.population}, ..., {self.layer_sizes[0]}], "
                f"got shape {tuple(inputs.shape)}"
            )
        if inputs.shape[-1] != self.layer_sizes[0]:
            raise ValueError(
                f"last input dimension must be {self.layer_sizes[0]} (the observation size), "
                f"got shape {tuple(inputs.shape)}"
            )
        if inputs.dtype != self.weights[0].dtype:
            raise ValueError(
                f"inputs are {inputs.dtype} but the parameters are {self.weights[0].dtype}: "
                "cast the observations (or build the model with that dtype)"
            )
        compute_dtype = inputs.dtype if matmul_dtype is None else matmul_dtype
        batch_shape = inputs.shape[1:-1]
        hidden = inputs.reshape(self.population, -1, self.layer_sizes[0]).to(compute_dtype)
        last = len(self.weights) - 1
        for index, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            # .to() is the identity when the dtype already matches (the default path)
            hidden = torch.baddbmm(bias.to(compute_dtype), hidden, weight.to(compute_dtype))
            if index != last:
                # in place: baddbmm keeps its matrix inputs for backward, not its output, and
                # ReLU's backward needs only its result; saves writing a fresh activation
                hidden = torch.relu_(hidden)
        outputs = hidden.to(inputs.dtype).reshape(
            self.population, *batch_shape, self.layer_sizes[-1]
        )
        return outputs.squeeze(-1) if self.squeeze_output else outputs


class PopulationActorCritic(nn.Module):
    """Separate actor and critic ReLU MLPs for each of P independent trainings.

    Member k's actor and critic are initialised from ``seeds[k]`` alone (actor first, then
    critic, from one generator seeded by ``derive_seed(seeds[k], INITIALISATION_STREAM)``), so
    member k equals ``PopulationActorCritic(1, ..., seeds=[seeds[k]])`` exactly.

    Args:
        population: Number of members P.
        observation_dim: Size of one observation.
        n_actions: Number of discrete actions (>= 2).
        hidden: Hidden layer sizes, shared by actor and critic (paper: ``(128, 128)``,
            docs/model.md#learning).
        seeds: One non-negative integer seed per member.
        initialisation: One of :data:`INITIALISATIONS` (default ``orthogonal``: gain sqrt(2)
            hidden, 0.01 actor head so the first policy is nearly uniform, 1.0 critic head).
        dtype: Parameter dtype.
        device: Parameter device.
    """

    def __init__(
        self,
        population: int,
        observation_dim: int,
        n_actions: int,
        hidden: Sequence[int] = (128, 128),
        seeds: Sequence[int] | None = None,
        initialisation: str = "orthogonal",
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        if seeds is None:
            raise ValueError(
                f"seeds is required: pass one integer seed per member (population={population})"
            )
        seeds = tuple(int(s) for s in seeds)
        if len(seeds) != population:
            raise ValueError(f"got {len(seeds)} seeds for a population of {population}")
        if n_actions < 2:
            raise ValueError(f"n_actions must be at least 2, got {n_actions}")
        hidden = tuple(int(h) for h in hidden)
        self.population = int(population)
        self.observation_dim = int(observation_dim)
        self.n_actions = int(n_actions)
        self.hidden = hidden
        self.seeds = seeds
        self.initialisation = initialisation
        self.actor = PopulationMLP(
            population, (observation_dim, *hidden, n_actions), dtype=dtype, device=device
        )
        self.critic = PopulationMLP(
            population, (observation_dim, *hidden, 1), squeeze_output=True, dtype=dtype,
            device=device,
        )
        for member, seed in enumerate(seeds):
            generator = torch.Generator(device="cpu")
            generator.manual_seed(derive_seed(seed, INITIALISATION_STREAM))
            self.actor.initialise_member(member, generator, initialisation, output_gain=0.01)
            self.critic.initialise_member(member, generator, initialisation, output_gain=1.0)

    @torch.no_grad()
    def act(
        self, observations: torch.Tensor, generator: GeneratorLike
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample actions for a batch of observations, without building a graph.

        Args:
            observations: [P, *batch, observation_dim].
            generator: One ``torch.Generator`` for all members (one draw, fastest) or one per
                member (``rl.member_generators(seeds, ACTION_STREAM, device)``): then member k's
                actions are exactly those of a population of one with the same seed.

        Returns:
            ``(actions, log_probs, values)``, each [P, *batch]; actions are int64.
        """
        logits = self.actor(observations)
        actions = sample_actions(logits, generator)
        log_probs = torch.log_softmax(logits, dim=-1).gather(-1, actions.unsqueeze(-1))
        return actions, log_probs.squeeze(-1), self.critic(observations)

    def member_state_dict(self, member: int) -> dict[str, torch.Tensor]:
        """A copy of member ``member``'s parameters, without the population axis.

        Keys are those of ``state_dict()`` (``actor.weights.0``, ...); values are detached
        clones, safe to keep as a best-so-far checkpoint or to save with ``torch.save``.
        """
        self._check_member(member)
        return {name: value[member].detach().clone() for name, value in self.state_dict().items()}

    @torch.no_grad()
    def load_member_state_dict(self, member: int, state: dict[str, torch.Tensor]) -> None:
        """Overwrite member ``member``'s parameters with ``state`` (from ``member_state_dict``).

        The other members are untouched. Raises ``ValueError`` on missing or unexpected keys and
        on shape mismatches (e.g. a checkpoint of a different architecture).
        """
        self._check_member(member)
        own = self.state_dict()
        missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
        if missing or unexpected:
            raise ValueError(
                f"member state does not match this model: missing keys {missing}, unexpected "
                f"keys {unexpected}; was it saved from a model with the same hidden sizes?"
            )
        for name, target in own.items():
            value = state[name]
            if tuple(value.shape) != tuple(target.shape[1:]):
                raise ValueError(
                    f"{name}: member state has shape {tuple(value.shape)}, this model expects "
                    f"{tuple(target.shape[1:])}"
                )
            target[member].copy_(value)

    def _check_member(self, member: int) -> None:
        if not 0 <= member < self.population:
            raise IndexError(f"member must be in [0, {self.population}), got {member}")
