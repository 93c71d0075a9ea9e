"""Policies that map observations [envs, robots, 1] to actions [envs, robots] during deployment.

``LearnedPolicy`` wraps trained members (one or more), ``RunAndRotatePolicy`` translates when the
observation is positive and rotates otherwise, ``RandomPolicy`` draws uniform actions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from taichi_capillary.envs.chemotaxis import ACTION_NAMES

TRANSLATE, ROTATE_CCW, ROTATE_CW, IDLE = range(len(ACTION_NAMES))


class RandomPolicy:
    """Uniform random actions from a seeded generator."""

    name = "random"

    def __init__(self, seed: int, device: str = "cpu") -> None:
        self.generator = torch.Generator(device=device).manual_seed(int(seed))

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        shape = observation.shape[:-1]
        return torch.randint(0, len(ACTION_NAMES), shape, generator=self.generator,
                             device=observation.device)


class RunAndRotatePolicy:
    """Translate while the observation is positive, otherwise rotate counter-clockwise."""

    name = "run-and-rotate"

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        positive = observation[..., 0] > 0
        return torch.where(positive, torch.full_like(positive, TRANSLATE, dtype=torch.int64),
                           torch.full_like(positive, ROTATE_CCW, dtype=torch.int64))


class LearnedPolicy:
    """Trained members acting on consecutive blocks of environments.

    Environments are ordered member-major: with M members and R repeats, environment
    ``m * R + r`` runs member m. Actions are sampled from each member's policy.
    """

    def __init__(self, model: Any, repeats: int, seed: int, names: list[str],
                 device: str = "cpu") -> None:
        self.model = model.to(device)
        self.repeats = repeats
        self.generator = torch.Generator(device=device).manual_seed(int(seed))
        self.names = names

    @property
    def members(self) -> int:
        return len(self.names)

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        envs, robots, _ = observation.shape
        member_obs = observation.reshape(self.members, self.repeats * robots, 1)
        with torch.no_grad():
            actions, _, _ = self.model.act(member_obs, self.generator)
        return actions.reshape(envs, robots)


def load_checkpoints(paths: list[Path]) -> tuple[Any, list[dict[str, Any]]]:
    """A population model holding the given member checkpoints, and their payloads."""
    from rl import PopulationActorCritic

    if not paths:
        raise FileNotFoundError("no checkpoints given")
    payloads = []
    for path in paths:
        if not Path(path).exists():
            raise FileNotFoundError(f"checkpoint {path} does not exist")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as error:  # noqa: BLE001 - any unreadable file gets the same message
            raise ValueError(f"{path} is not a checkpoint written by 'capillary train' "
                             f"({type(error).__name__}: {error})") from None
        missing = {"state_dict", "config", "seed", "member"} - set(payload if isinstance(
            payload, dict) else {})
        if missing:
            raise ValueError(f"{path} is not a member checkpoint of 'capillary train' "
                             f"(missing {sorted(missing)})")
        payloads.append(payload)
    hidden = tuple(payloads[0]["config"]["hidden"])
    model = PopulationActorCritic(population=len(payloads), observation_dim=1,
                                  n_actions=len(ACTION_NAMES), hidden=hidden,
                                  seeds=[int(p["seed"]) for p in payloads])
    for member, payload in enumerate(payloads):
        model.load_member_state_dict(member, payload["state_dict"])
    return model, payloads
