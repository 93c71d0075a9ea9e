"""A compact PPO library on PyTorch for populations of independent trainings.

Knows tensors and environments only: nothing here imports ``taichi_capillary`` or ``lbm``.
P members (e.g. 30 seeds of one grid cell) train side by side in one process: their networks are
stacked ([P, in, out] weights, batched matrix products), their experience is a :class:`Rollout`
[P, T, B, ...], and one :func:`ppo_update` with one Adam performs P separate PPO updates.

Typical loop::

    model = PopulationActorCritic(P, observation_dim=1, n_actions=4, seeds=seeds)
    optimiser = make_optimiser(model, config)
    action_generators = member_generators(seeds, ACTION_STREAM)
    rollout = Rollout.allocate(P, steps=40, batch=10, observation_dim=1)
    for episode in range(episodes):
        for t in range(40):
            actions, log_probs, values = model.act(obs, action_generators)
            obs_next, rewards = env.step(actions)
            rollout.record(t, obs, actions, log_probs, values, rewards)
            obs = obs_next
        rollout.record_last_value(model.critic(obs).detach())
        metrics = ppo_update(model, optimiser, rollout, config)
"""

from rl.networks import INITIALISATIONS, PopulationActorCritic, PopulationMLP
from rl.normalisation import PopulationObservationNormaliser
from rl.ppo import (
    MATMUL_DTYPES,
    METRICS,
    PPOConfig,
    clip_grad_norm_per_member,
    compute_gae,
    explained_variance,
    log_prob_and_entropy,
    make_optimiser,
    normalise_advantages,
    ppo_loss,
    ppo_update,
)
from rl.rollout import Rollout
from rl.sampling import (
    ACTION_STREAM,
    INITIALISATION_STREAM,
    SHUFFLE_STREAM,
    derive_seed,
    gumbel_argmax,
    member_generators,
    permutations,
    sample_actions,
)

__all__ = [
    "ACTION_STREAM",
    "INITIALISATIONS",
    "INITIALISATION_STREAM",
    "MATMUL_DTYPES",
    "METRICS",
    "SHUFFLE_STREAM",
    "PPOConfig",
    "PopulationActorCritic",
    "PopulationMLP",
    "PopulationObservationNormaliser",
    "Rollout",
    "clip_grad_norm_per_member",
    "compute_gae",
    "derive_seed",
    "explained_variance",
    "log_prob_and_entropy",
    "make_optimiser",
    "gumbel_argmax",
    "member_generators",
    "normalise_advantages",
    "permutations",
    "ppo_loss",
    "ppo_update",
    "sample_actions",
]
