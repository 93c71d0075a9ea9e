"""Seeds, per-member random streams and categorical sampling for a population of trainings.

A population of P independent trainings lives in one process. For member k of a population to
behave exactly like a population of one run with the same seed, every random draw that member k
makes must come from a stream that depends on its own seed only. This module provides:

* :func:`derive_seed` -- one integer per (member seed, stream) pair, hashed through
  ``numpy.random.SeedSequence`` so that streams of adjacent seeds are not correlated;
* :func:`member_generators` -- one ``torch.Generator`` per member for one stream;
* :func:`sample_actions` -- Gumbel-max sampling of a categorical distribution from logits, with
  either one shared generator (one launch, fast, but member k's draws depend on P) or one
  generator per member (P launches, and member k draws exactly what a population of one would).

Stream numbers used by this library: :data:`INITIALISATION_STREAM` for network weights,
:data:`ACTION_STREAM` is a suggestion for the caller's action sampling and
:data:`SHUFFLE_STREAM` for minibatch permutations.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

INITIALISATION_STREAM = 0
"""Stream number of the per-member network initialisation."""
ACTION_STREAM = 1
"""Stream number suggested for per-member action sampling."""
SHUFFLE_STREAM = 2
"""Stream number suggested for per-member minibatch permutations in ``ppo_update``."""

GeneratorLike = torch.Generator | Sequence[torch.Generator]
"""One generator shared by all members, or one generator per member."""


def derive_seed(seed: int, stream: int) -> int:
    """An independent 63-bit seed for random stream ``stream`` of the run seeded ``seed``.

    Args:
        seed: The run's (member's) seed, a non-negative integer.
        stream: Which stream of that run (e.g. :data:`ACTION_STREAM`), a non-negative integer.

    Returns:
        A non-negative integer suitable for ``torch.Generator.manual_seed``.
    """
    if seed < 0 or stream < 0:
        raise ValueError(f"seed and stream must be non-negative integers, got {seed}, {stream}")
    state = np.random.SeedSequence([int(seed), int(stream)]).generate_state(1, dtype=np.uint64)
    return int(state[0] >> np.uint64(1))


def member_generators(
    seeds: Sequence[int], stream: int, device: torch.device | str = "cpu"
) -> list[torch.Generator]:
    """One seeded ``torch.Generator`` per member for random stream ``stream``.

    Args:
        seeds: The members' seeds, one per member.
        stream: Which stream (e.g. :data:`ACTION_STREAM` or :data:`SHUFFLE_STREAM`).
        device: Device the generators draw on; it must be the device of the tensors they fill.

    Returns:
        A list of ``len(seeds)`` generators; generator k depends only on ``seeds[k]`` and
        ``stream``.
    """
    generators = []
    for seed in seeds:
        generator = torch.Generator(device=device)
        generator.manual_seed(derive_seed(int(seed), stream))
        generators.append(generator)
    return generators


def _uniforms(
    shape: Sequence[int], generator: GeneratorLike, dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    """Uniforms in [0, 1) of ``shape`` = [P, ...] from one shared or P per-member generators."""
    if isinstance(generator, torch.Generator):
        return torch.rand(tuple(shape), generator=generator, dtype=dtype, device=device)
    if len(generator) != shape[0]:
        raise ValueError(
            f"got {len(generator)} generators for a population of {shape[0]}: pass one "
            "torch.Generator shared by all members or exactly one per member"
        )
    return torch.stack(
        [
            torch.rand(tuple(shape[1:]), generator=g, dtype=dtype, device=device)
            for g in generator
        ]
    )


def sample_actions(logits: torch.Tensor, generator: GeneratorLike) -> torch.Tensor:
    """Draw one action per row of ``logits`` by the Gumbel-max trick.

    ``argmax(logits + g)`` with ``g = -log(-log U)``, ``U ~ Uniform[0, 1)``, is distributed as
    ``Categorical(softmax(logits))``. The draw takes one (or P) ``torch.rand`` calls and no
    ``torch.distributions`` object, which is the cheap path at the small batches of a rollout.

    Args:
        logits: Unnormalised log-probabilities [P, ..., n_actions].
        generator: One generator for the whole population, or one per member (sequence of
            length P). Per-member generators make member k's actions independent of P.

    Returns:
        Actions as int64 indices, shape ``logits.shape[:-1]``.
    """
    return gumbel_argmax(logits, _uniforms(logits.shape, generator, logits.dtype,
                                           logits.device))


def gumbel_argmax(logits: torch.Tensor, uniforms: torch.Tensor) -> torch.Tensor:
    """The Gumbel-max draw of :func:`sample_actions` from given uniforms in [0, 1) of the shape
    of ``logits`` (for callers that draw them otherwise, e.g. ahead of time): int64 actions
    ``argmax(logits - log(-log U))`` over the last axis."""
    tiny = torch.finfo(logits.dtype).tiny
    gumbel = -torch.log(-torch.log(uniforms.clamp_min(tiny)))
    return torch.argmax(logits + gumbel, dim=-1)


def permutations(
    population: int, length: int, generator: GeneratorLike, device: torch.device
) -> torch.Tensor:
    """One random permutation of ``range(length)`` per member, shape [P, length].

    Args:
        population: Number of members P.
        length: Length of each permutation.
        generator: One shared generator (one launch: argsort of uniforms) or one per member
            (``torch.randperm`` per member: member k's permutation is independent of P).
        device: Device of the result.

    Returns:
        int64 tensor [P, length]; each row is a permutation.
    """
    if isinstance(generator, torch.Generator):
        keys = torch.rand((population, length), generator=generator, device=device)
        return torch.argsort(keys, dim=1)
    if len(generator) != population:
        raise ValueError(
            f"got {len(generator)} generators for a population of {population}: pass one "
            "torch.Generator shared by all members or exactly one per member"
        )
    return torch.stack([torch.randperm(length, generator=g, device=device) for g in generator])
