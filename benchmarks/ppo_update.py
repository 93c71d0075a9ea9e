"""Cost of one population PPO update against P separate single-member updates, same run.

The trainer calls ``ppo_update`` once per episode (T = 40 decisions x B = 10 robots = 400 samples
per member) for P = 30 members, 10,000 times per run. This script times, on random data of that
shape, one update of the whole population for several epoch/minibatch schedules, and the
reference: the same schedule run as P separate populations of one (what P independent processes
would each do, serialised). It also times action sampling for one decision. Ratios > 1 mean the
population is faster. Numbers are min over repeats (``--repeats``) with ``--threads`` torch
threads, in CPU time of this process by default (``--clock``), which a busy shared machine
disturbs far less than wall time.

Usage::

    python benchmarks/ppo_update.py                       # P=30, T=40, B=10, 1 thread
    python benchmarks/ppo_update.py --population 10 --threads 2 --device cuda
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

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


def random_rollout(population: int, steps: int, batch: int, device: str) -> Rollout:
    """A rollout of the trainer's shape with random contents (the cost does not depend on them)."""
    generator = torch.Generator().manual_seed(0)
    shape = (population, steps, batch)
    rollout = Rollout(
        observations=torch.randn(*shape, 1, generator=generator),
        actions=torch.randint(0, 4, shape, generator=generator),
        log_probs=torch.full(shape, -1.386),
        rewards=torch.rand(shape, generator=generator),
        values=torch.randn(shape, generator=generator),
        last_value=torch.randn(population, batch, generator=generator),
    )
    return Rollout(**{name: getattr(rollout, name).to(device) for name in
                      ("observations", "actions", "log_probs", "rewards", "values", "last_value")})


CLOCKS = {"process": time.process_time, "wall": time.perf_counter}
"""``process``: CPU seconds of this process (all its threads), robust to other jobs sharing the
cores; ``wall``: elapsed time (use it on a GPU, where the CPU mostly waits)."""
CLOCK = CLOCKS["process"]


def min_time(function: Callable[[], object], repeats: int, device: str) -> float:
    """Minimum time of ``function()`` on ``CLOCK`` over ``repeats`` calls, after a warm-up."""
    function()
    best = float("inf")
    for _ in range(repeats):
        if device == "cuda":
            torch.cuda.synchronize()
        start = CLOCK()
        function()
        if device == "cuda":
            torch.cuda.synchronize()
        best = min(best, CLOCK() - start)
    return best


def population_update(seeds: list[int], rollout: Rollout, config: PPOConfig, device: str,
                      shared_generator: bool) -> Callable[[], object]:
    """A closure doing one update of the whole population."""
    model = PopulationActorCritic(len(seeds), 1, 4, seeds=seeds, device=device)
    optimiser = make_optimiser(model, config)
    generator = (torch.Generator(device=device).manual_seed(0) if shared_generator
                 else member_generators(seeds, SHUFFLE_STREAM, device))
    return lambda: ppo_update(model, optimiser, rollout, config, generator)


def separate_updates(seeds: list[int], rollout: Rollout, config: PPOConfig,
                     device: str) -> Callable[[], object]:
    """A closure doing P updates of populations of one (the reference)."""
    members = []
    for member, seed in enumerate(seeds):
        model = PopulationActorCritic(1, 1, 4, seeds=[seed], device=device)
        one = Rollout(**{name: getattr(rollout, name)[member : member + 1] for name in
                         ("observations", "actions", "log_probs", "rewards", "values",
                          "last_value")})
        members.append((model, make_optimiser(model, config), one,
                        member_generators([seed], SHUFFLE_STREAM, device)))

    def run() -> None:
        for model, optimiser, one, generator in members:
            ppo_update(model, optimiser, one, config, generator)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--population", type=int, default=30, help="members P (default 30)")
    parser.add_argument("--steps", type=int, default=40, help="decisions per update T (40)")
    parser.add_argument("--batch", type=int, default=10, help="robots pooled per member B (10)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats, min taken (5)")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="torch device")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default=None,
                        help="process (CPU time, default on cpu) or wall (default on cuda)")
    args = parser.parse_args()
    global CLOCK
    clock = args.clock or ("wall" if args.device == "cuda" else "process")
    CLOCK = CLOCKS[clock]
    torch.set_num_threads(args.threads)
    seeds = list(range(args.population))
    rollout = random_rollout(args.population, args.steps, args.batch, args.device)
    schedules = {
        "20 epochs x 1 minibatch (default)": PPOConfig(epochs=20, minibatches=1),
        "10 epochs x 1 minibatch": PPOConfig(epochs=10, minibatches=1),
        "4 epochs x 4 minibatches": PPOConfig(epochs=4, minibatches=4),
        "4 epochs x 4 minibatches, clip 0.5": PPOConfig(epochs=4, minibatches=4,
                                                        max_grad_norm=0.5),
    }
    print(f"P={args.population} T={args.steps} B={args.batch} "
          f"({args.steps * args.batch} samples/member), torch {torch.__version__}, "
          f"{args.threads} thread(s), device {args.device}, {clock} time, min of {args.repeats}")
    print(f"{'schedule':38s} {'population':>12s} {'P separate':>12s} {'ratio':>7s} "
          f"{'shared-gen pop':>15s}")
    for name, config in schedules.items():
        population = min_time(population_update(seeds, rollout, config, args.device, False),
                              args.repeats, args.device)
        shared = min_time(population_update(seeds, rollout, config, args.device, True),
                          args.repeats, args.device)
        separate = min_time(separate_updates(seeds, rollout, config, args.device),
                            max(1, args.repeats // 2), args.device)
        shared_text = f"{shared * 1e3:12.1f} ms" if config.minibatches > 1 else f"{'-':>15s}"
        print(f"{name:38s} {population * 1e3:9.1f} ms {separate * 1e3:9.1f} ms "
              f"{separate / population:6.1f}x {shared_text}")

    observations = rollout.observations[:, 0]
    model = PopulationActorCritic(args.population, 1, 4, seeds=seeds, device=args.device)
    per_member = member_generators(seeds, ACTION_STREAM, args.device)
    shared = torch.Generator(device=args.device).manual_seed(0)
    singles = [(PopulationActorCritic(1, 1, 4, seeds=[s], device=args.device), g)
               for s, g in zip(seeds, per_member, strict=True)]
    act_shared = min_time(lambda: model.act(observations, shared), 20 * args.repeats,
                          args.device)
    act_members = min_time(lambda: model.act(observations, per_member), 20 * args.repeats,
                           args.device)
    act_separate = min_time(
        lambda: [m.act(observations[k : k + 1], [g]) for k, (m, g) in enumerate(singles)],
        5 * args.repeats, args.device)
    print(f"act, one decision: shared generator {act_shared * 1e6:.0f} us, per-member "
          f"generators {act_members * 1e6:.0f} us, P separate {act_separate * 1e6:.0f} us "
          f"(ratio separate/shared {act_separate / act_shared:.1f}x, "
          f"separate/per-member {act_separate / act_members:.1f}x)")


if __name__ == "__main__":
    main()
