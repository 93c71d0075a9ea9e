"""Running observation normalisation, one set of statistics per member (optional extra).

The paper feeds the scaled concentration difference to the networks as it is; this module is the
switch docs/model.md#learning asks for when that is not enough (a ReLU MLP fed inputs of order
1e-3 sits at its biases). Each member keeps its own running mean and variance of everything it
has seen (Chan et al.'s parallel update of Welford's algorithm), so members stay independent, and
normalises as ``clamp((x - mean) / sqrt(var + eps), -clip, clip)``. Freeze it (stop calling
:meth:`~PopulationObservationNormaliser.update`) for deployment and save it with the policy.
"""

from __future__ import annotations

import torch
from torch import nn


class PopulationObservationNormaliser(nn.Module):
    """Per-member running mean/variance of observations [P, ..., observation_dim].

    Buffers (saved in ``state_dict``): ``count`` [P] (float64), ``mean`` and ``variance``
    [P, observation_dim] (float64, population variance). Before any update the mean is 0 and
    the variance 1, so normalisation is the identity (up to clipping).

    Args:
        population: Number of members P.
        observation_dim: Size of one observation.
        clip: Normalised values are clamped to [-clip, clip].
        eps: Added to the variance before the square root.
        device: Device of the statistics.
    """

    def __init__(
        self,
        population: int,
        observation_dim: int,
        clip: float = 10.0,
        eps: float = 1e-8,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        if population < 1 or observation_dim < 1:
            raise ValueError(
                f"population and observation_dim must be >= 1, got {population}, "
                f"{observation_dim}"
            )
        if not clip > 0 or not eps > 0:
            raise ValueError(f"clip and eps must be positive, got {clip}, {eps}")
        self.population = int(population)
        self.observation_dim = int(observation_dim)
        self.clip = float(clip)
        self.eps = float(eps)
        options = {"dtype": torch.float64, "device": device}
        self.register_buffer("count", torch.zeros(population, **options))
        self.register_buffer("mean", torch.zeros(population, observation_dim, **options))
        self.register_buffer("variance", torch.ones(population, observation_dim, **options))

    def _check(self, observations: torch.Tensor) -> None:
        if (
            observations.dim() < 2
            or observations.shape[0] != self.population
            or observations.shape[-1] != self.observation_dim
        ):
            raise ValueError(
                f"observations must be [population={self.population}, ..., "
                f"{self.observation_dim}], got shape {tuple(observations.shape)}"
            )

    @torch.no_grad()
    def update(self, observations: torch.Tensor) -> None:
        """Fold a batch [P, ..., observation_dim] into each member's statistics."""
        self._check(observations)
        batch = observations.reshape(self.population, -1, self.observation_dim).double()
        batch_count = float(batch.shape[1])
        batch_mean = batch.mean(dim=1)
        batch_variance = batch.var(dim=1, correction=0)
        total = self.count + batch_count
        delta = batch_mean - self.mean
        old_weight = (self.count / total).unsqueeze(1)
        new_weight = (batch_count / total).unsqueeze(1)
        merged_mean = self.mean + delta * new_weight
        merged_variance = (
            old_weight * self.variance + new_weight * batch_variance
            + delta.square() * old_weight * new_weight
        )
        # on the first update old_weight = 0: the prior (0, 1) drops out exactly
        self.mean.copy_(merged_mean)
        self.variance.copy_(merged_variance)
        self.count.copy_(total)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """Normalise [P, ..., observation_dim] with each member's statistics (same dtype out)."""
        self._check(observations)
        shape = (self.population,) + (1,) * (observations.dim() - 2) + (self.observation_dim,)
        mean = self.mean.reshape(shape).to(observations.dtype)
        scale = (self.variance + self.eps).sqrt().reshape(shape).to(observations.dtype)
        return ((observations - mean) / scale).clamp(-self.clip, self.clip)

    def member_state_dict(self, member: int) -> dict[str, torch.Tensor]:
        """A copy of member ``member``'s statistics (keys ``count``, ``mean``, ``variance``)."""
        if not 0 <= member < self.population:
            raise IndexError(f"member must be in [0, {self.population}), got {member}")
        return {name: value[member].clone() for name, value in self.state_dict().items()}

    @torch.no_grad()
    def load_member_state_dict(self, member: int, state: dict[str, torch.Tensor]) -> None:
        """Overwrite member ``member``'s statistics with ``state`` (from member_state_dict)."""
        if not 0 <= member < self.population:
            raise IndexError(f"member must be in [0, {self.population}), got {member}")
        own = self.state_dict()
        if set(state) != set(own):
            raise ValueError(f"normaliser state needs keys {sorted(own)}, got {sorted(state)}")
        for name, target in own.items():
            if tuple(state[name].shape) != tuple(target.shape[1:]):
                raise ValueError(
                    f"{name}: shape {tuple(state[name].shape)}, expected {tuple(target.shape[1:])}"
                )
            target[member].copy_(state[name])
