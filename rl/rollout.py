"""The experience of one update for a population: tensors [P, T, B, ...].

P members, T decisions, B agents pooled per member (e.g. the 10 robots of one environment sharing
one actor and one critic). The rollout is preallocated once and filled in place, one decision at
a time, so the training loop never reallocates.
"""

from __future__ import annotations

import dataclasses

import torch


@dataclasses.dataclass(frozen=True)
class Rollout:
    """Experience of P members over T decisions of B agents each.

    The fields are tensors filled in place (the dataclass is frozen: the tensors are fixed, not
    their contents).
    """

    observations: torch.Tensor
    """Observations before each decision, [P, T, B, observation_dim]."""
    actions: torch.Tensor
    """Actions taken (int64 indices), [P, T, B]."""
    log_probs: torch.Tensor
    """Log-probability of each action under the policy that took it, [P, T, B]."""
    rewards: torch.Tensor
    """Reward received after each decision, [P, T, B]."""
    values: torch.Tensor
    """Critic's value of each observation when the decision was taken, [P, T, B]."""
    last_value: torch.Tensor
    """Critic's value of the observation after the last decision (bootstrap), [P, B]."""
    terminated: torch.Tensor | None = None
    """Optional bool [P, T, B]: true where the decision ended the episode for good (no
    bootstrap through it). ``None`` means no terminations, which is the chemotaxis task: the
    environment is not reset at episode ends and the last value is always bootstrapped."""

    def __post_init__(self) -> None:
        if self.observations.dim() != 4:
            raise ValueError(
                "observations must be [population, steps, batch, observation_dim], got shape "
                f"{tuple(self.observations.shape)}"
            )
        shape = tuple(self.observations.shape[:3])
        for name in ("actions", "log_probs", "rewards", "values"):
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"{name} must have shape {shape} (P, T, B), got {got}")
        if tuple(self.last_value.shape) != (shape[0], shape[2]):
            raise ValueError(
                f"last_value must have shape {(shape[0], shape[2])} (P, B), "
                f"got {tuple(self.last_value.shape)}"
            )
        if self.actions.dtype != torch.int64:
            raise ValueError(f"actions must be int64 indices, got {self.actions.dtype}")
        if self.terminated is not None and (
            tuple(self.terminated.shape) != shape or self.terminated.dtype != torch.bool
        ):
            raise ValueError(
                f"terminated must be a bool tensor of shape {shape}, got "
                f"{self.terminated.dtype} {tuple(self.terminated.shape)}"
            )

    @classmethod
    def allocate(
        cls,
        population: int,
        steps: int,
        batch: int,
        observation_dim: int,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        with_terminations: bool = False,
    ) -> Rollout:
        """A zero-filled rollout to be filled with :meth:`record` and :meth:`record_last_value`.

        Args:
            population: Number of members P.
            steps: Decisions per update T.
            batch: Agents pooled per member B.
            observation_dim: Size of one observation.
            dtype: Floating dtype of observations, log-probabilities, rewards and values.
            device: Device of all tensors.
            with_terminations: Allocate a ``terminated`` mask (all false) as well.
        """
        if min(population, steps, batch, observation_dim) < 1:
            raise ValueError(
                "population, steps, batch and observation_dim must all be >= 1, got "
                f"{(population, steps, batch, observation_dim)}"
            )

        def zeros(*shape: int) -> torch.Tensor:
            return torch.zeros(shape, dtype=dtype, device=device)

        size = (population, steps, batch)
        return cls(
            observations=zeros(*size, observation_dim),
            actions=torch.zeros(size, dtype=torch.int64, device=device),
            log_probs=zeros(*size),
            rewards=zeros(*size),
            values=zeros(*size),
            last_value=zeros(population, batch),
            terminated=(
                torch.zeros(size, dtype=torch.bool, device=device) if with_terminations else None
            ),
        )

    @property
    def population(self) -> int:
        """Number of members P."""
        return self.observations.shape[0]

    @property
    def steps(self) -> int:
        """Decisions per update T."""
        return self.observations.shape[1]

    @property
    def batch(self) -> int:
        """Agents pooled per member B."""
        return self.observations.shape[2]

    @torch.no_grad()
    def record(
        self,
        step: int,
        observations: torch.Tensor,
        actions: torch.Tensor,
        log_probs: torch.Tensor,
        values: torch.Tensor,
        rewards: torch.Tensor,
        terminated: torch.Tensor | None = None,
    ) -> None:
        """Copy decision ``step``'s tensors ([P, B, ...] each) into the rollout, in place."""
        if not 0 <= step < self.steps:
            raise IndexError(f"step must be in [0, {self.steps}), got {step}")
        self.observations[:, step].copy_(observations)
        self.actions[:, step].copy_(actions)
        self.log_probs[:, step].copy_(log_probs)
        self.values[:, step].copy_(values)
        self.rewards[:, step].copy_(rewards)
        if terminated is not None:
            if self.terminated is None:
                raise ValueError("this rollout has no terminated mask: allocate it with "
                                 "with_terminations=True")
            self.terminated[:, step].copy_(terminated)

    @torch.no_grad()
    def record_last_value(self, values: torch.Tensor) -> None:
        """Copy the critic's values [P, B] of the observation after the last decision."""
        self.last_value.copy_(values)
