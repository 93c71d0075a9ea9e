"""Policies that map observations [envs, robots, 1] to actions [envs, robots] during deployment.

``LearnedPolicy`` wraps trained members (one or more), ``RunAndRotatePolicy`` translates when the
observation is positive and rotates otherwise, ``RandomPolicy`` draws uniform actions.

A learned member acts exactly as it would if it were deployed alone: it samples from its own
generator, seeded from (deployment seed, the member's training seed), and sees its observations
through its own frozen normalisation statistics (the checkpoint's ``observation_normaliser``;
members trained without normalisation see the raw observations).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from rl.sampling import gumbel_argmax
from taichi_capillary.envs.chemotaxis import ACTION_NAMES, Action

OBSERVATION_DIM = 1
"""Size of one observation of the chemotaxis task."""
PREFETCH_CALLS = 64
"""Calls' worth of uniforms a ``LearnedPolicy`` on the CPU draws at once from each member's
generator (one draw per member every ``PREFETCH_CALLS`` calls instead of one per call)."""
NORMALISER_KEYS = ("count", "mean", "variance", "clip", "eps")
"""Keys of a checkpoint's ``observation_normaliser`` record (``rl.PopulationObservationNormaliser``
statistics of one member, frozen)."""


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
        return torch.where(positive,
                           torch.full_like(positive, Action.TRANSLATE, dtype=torch.int64),
                           torch.full_like(positive, Action.ROTATE_CCW, dtype=torch.int64))


class LearnedPolicy:
    """Trained members acting on consecutive blocks of environments.

    Environments are ordered member-major: with M members and R repeats, environment
    ``m * R + r`` runs member m. Member m samples its actions from its own generator, seeded by
    ``derive_seed(derive_seed(member_seeds[m], seed), ACTION_STREAM)``, and normalises its
    observations with ``normalisers[m]`` (None: raw observations), so its actions do not depend
    on which other members are deployed beside it.

    Args:
        model: a ``PopulationActorCritic`` with M members.
        repeats: environments per member (R).
        seed: the deployment seed.
        names: the members' names (M).
        member_seeds: the members' training seeds (their identity), M non-negative integers.
        normalisers: per member, None or a checkpoint's ``observation_normaliser`` record
            ``{"count", "mean", "variance", "clip", "eps"}``; default: none.
        device: torch device of the observations.
    """

    def __init__(self, model: Any, repeats: int, seed: int, names: list[str],
                 member_seeds: Sequence[int],
                 normalisers: Sequence[dict[str, Any] | None] | None = None,
                 device: str = "cpu") -> None:
        from rl.sampling import ACTION_STREAM, derive_seed, member_generators

        self.model = model.to(device)
        self.repeats = repeats
        self.names = names
        self.member_seeds = [int(s) for s in member_seeds]
        if len(member_seeds) != len(names):
            raise ValueError(f"got {len(member_seeds)} member seeds for {len(names)} members")
        normalisers = list(normalisers) if normalisers is not None else [None] * len(names)
        if len(normalisers) != len(names):
            raise ValueError(f"got {len(normalisers)} normalisers for {len(names)} members")
        self.generators = member_generators(
            [derive_seed(int(s), int(seed)) for s in member_seeds], ACTION_STREAM, device)
        self.normalised = [n is not None for n in normalisers]
        shift, scale, clip = [], [], []
        for record in normalisers:
            if record is None:  # identity: (x - 0) / 1, no clipping
                shift.append([0.0] * OBSERVATION_DIM)
                scale.append([1.0] * OBSERVATION_DIM)
                clip.append(math.inf)
            else:
                shift.append([float(v) for v in record["mean"]])
                # as PopulationObservationNormaliser.forward: sqrt(variance + eps) in float64
                scale.append([math.sqrt(float(v) + float(record["eps"]))
                              for v in record["variance"]])
                clip.append(float(record["clip"]))
        options = {"dtype": torch.float64, "device": device}
        self._mean = torch.tensor(shift, **options)[:, None, :]    # [M, 1, dim]
        self._scale = torch.tensor(scale, **options)[:, None, :]   # [M, 1, dim]
        self._clip = torch.tensor(clip, **options)[:, None, None]  # [M, 1, 1]
        # uniforms drawn ahead from the members' CPU generators, [M, drawn], and how many of
        # each row are used
        self._prefetch = torch.device(device).type == "cpu"
        self._uniforms: torch.Tensor | None = None
        self._used = 0

    @property
    def members(self) -> int:
        return len(self.names)

    def normalise(self, member_obs: torch.Tensor) -> torch.Tensor:
        """Observations [M, agents, dim] as each member's networks see them."""
        if not any(self.normalised):
            return member_obs
        dtype = member_obs.dtype
        mean, scale = self._mean.to(dtype), self._scale.to(dtype)
        clip = self._clip.to(dtype)
        return torch.maximum(torch.minimum((member_obs - mean) / scale, clip), -clip)

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Actions [envs, robots] for observations [envs, robots, 1]: the actions
        ``model.act`` samples (the actor's logits, Gumbel-max with the members' generators as
        ``rl.sample_actions``), without the critic's values and the log-probabilities, which
        deployment does not use."""
        envs, robots, _ = observation.shape
        member_obs = observation.reshape(self.members, self.repeats * robots, OBSERVATION_DIM)
        with torch.inference_mode():
            logits = self.model.actor(self.normalise(member_obs))
            actions = gumbel_argmax(logits, self._next_uniforms(tuple(logits.shape[1:]),
                                                                logits.dtype))
        return actions.reshape(envs, robots)

    def _next_uniforms(self, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
        """Uniforms [M, *shape], member m's the next ones of its generator: what
        ``torch.rand(shape, generator=generators[m])`` gives now. On the CPU they come from
        draws made ``PREFETCH_CALLS`` calls ahead: a CPU generator fills ``torch.rand``
        serially, so its stream does not depend on how the draws are split."""
        if not self._prefetch:
            return torch.stack([torch.rand(shape, generator=g, dtype=dtype,
                                           device=g.device) for g in self.generators])
        count = math.prod(shape)
        buffer = self._uniforms
        if buffer is not None and buffer.dtype != dtype:
            raise ValueError(f"the policy's observations changed dtype ({buffer.dtype} to "
                             f"{dtype}) between calls; its generators' streams depend on it")
        left = 0 if buffer is None else buffer.shape[1] - self._used
        if left < count:
            drawn = torch.stack([torch.rand(max(count - left, count * PREFETCH_CALLS),
                                            generator=g, dtype=dtype)
                                 for g in self.generators])
            self._uniforms = (drawn if buffer is None or left == 0
                              else torch.cat([buffer[:, self._used:], drawn], dim=1))
            self._used = 0
        uniforms = self._uniforms[:, self._used:self._used + count]
        self._used += count
        # contiguous, like the stacked draws: the elementwise ops then run the same loops
        return uniforms.reshape(self.members, *shape).contiguous()


def check_normaliser(record: Any, where: str) -> dict[str, Any] | None:
    """A checkpoint's ``observation_normaliser`` record, validated (None stays None)."""
    if record is None:
        return None
    fix = ("it must be None or {'count': float, 'mean': [float], 'variance': [float], "
           "'clip': float, 'eps': float} as written by 'capillary train' with "
           "observation_normalisation = true")
    if not isinstance(record, dict):
        raise ValueError(f"{where}: observation_normaliser is a {type(record).__name__}, not a "
                         f"dict; {fix}")
    missing = [key for key in NORMALISER_KEYS if key not in record]
    if missing:
        raise ValueError(f"{where}: observation_normaliser lacks {missing}; {fix}")
    for key in ("mean", "variance"):
        values = record[key]
        if not isinstance(values, (list, tuple)) or len(values) != OBSERVATION_DIM:
            raise ValueError(f"{where}: observation_normaliser {key} must have "
                             f"{OBSERVATION_DIM} value(s) (one per observation entry), got "
                             f"{values!r}")
    if not all(math.isfinite(float(v)) for v in record["mean"]):
        raise ValueError(f"{where}: observation_normaliser mean must be finite, got "
                         f"{record['mean']!r}")
    if not all(math.isfinite(float(v)) and float(v) >= 0 for v in record["variance"]):
        raise ValueError(f"{where}: observation_normaliser variance must be finite and >= 0, "
                         f"got {record['variance']!r}")
    for key in ("clip", "eps"):
        if not float(record[key]) > 0:
            raise ValueError(f"{where}: observation_normaliser {key} must be positive, got "
                             f"{record[key]!r}")
    return dict(record)


def drop_legacy_source(config: dict[str, Any], where: str) -> dict[str, Any]:
    """A checkpoint's training configuration without the retired ``task.source_um``.

    Older versions kept a copy of the source in the task, used only to score deployments; the
    scene's ``sources_um`` (the field the robots were trained on) is now the only one. The key
    is dropped; if it disagreed with the scene's sources, that is said (a ``UserWarning``),
    since deployments of those versions were scored against the wrong point.
    """
    from taichi_capillary.scene import SceneConfig

    task = dict(config.get("task", {}))
    if "source_um" not in task:
        return config
    legacy = tuple(float(v) for v in task.pop("source_um"))
    scene_sources = config.get("scene", {}).get("sources_um", SceneConfig().sources_um)
    sources = [tuple(float(v) for v in s) for s in scene_sources]
    if not any(math.dist(legacy, s) < 1e-6 for s in sources):
        warnings.warn(
            f"{where}: its configuration has task.source_um = {legacy}, which older versions "
            f"used to score deployments, but the chemical field it was trained on had its "
            f"source(s) at scene.sources_um = {sources}. task.source_um is ignored: distances "
            "are measured to the field's sources (deployments scored by older versions used "
            "the wrong point)", UserWarning, stacklevel=2)
    return {**config, "task": task}


def load_checkpoints(paths: list[Path]) -> tuple[Any, list[dict[str, Any]]]:
    """A population model holding the given member checkpoints, and their payloads.

    The payloads are checked (``observation_normaliser``) and cleaned of retired keys
    (``drop_legacy_source``)."""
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
        payload["config"] = drop_legacy_source(payload["config"], f"checkpoint {path}")
        payload["observation_normaliser"] = check_normaliser(
            payload.get("observation_normaliser"), str(path))
        payloads.append(payload)
    hidden = tuple(payloads[0]["config"]["hidden"])
    model = PopulationActorCritic(population=len(payloads), observation_dim=1,
                                  n_actions=len(ACTION_NAMES), hidden=hidden,
                                  seeds=[int(p["seed"]) for p in payloads])
    for member, payload in enumerate(payloads):
        model.load_member_state_dict(member, payload["state_dict"])
    return model, payloads
