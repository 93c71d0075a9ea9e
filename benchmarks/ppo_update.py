"""Cost of one population PPO update against P separate single-member updates, same run.

The trainer calls ``ppo_update`` once per episode (T = 40 decisions x B = 10 robots = 400 samples
per member) for P = 30 members, 10,000 times per run. This script times, on random data of that
shape, one update of the whole population for several epoch/minibatch schedules, and the
reference: the same schedule run as P separate populations of one (what P independent processes
would each do, serialised). It also times action sampling for one decision. Ratios > 1 mean the
population is faster. Numbers are min over repeats (``--repeats``) with ``--threads`` torch
threads, in CPU time of this process by default (``--clock``), which a busy shared machine
disturbs far less than wall time.

A second table (``--sections precision``) compares, for the trainer's schedule (4 epochs x 4
minibatches) and the paper's (20 x 1), the update with float32 matrix products against
``PPOConfig(matmul_dtype="bfloat16")``, and against the code before (the reference: the forward
pass with out-of-place ReLUs, gradient norms by pow + sum), at each of ``--precision-threads``.
The variants alternate within each of ``--rounds`` rounds, so a burst of load from neighbours
hits them alike; it prints the median and range over rounds of wall and CPU (process) time per
update, and ratios of medians against float32 at the same thread count.

``OMP_WAIT_POLICY`` is PASSIVE unless set, as in the ``capillary`` command. With PASSIVE and the
other core busy (load average printed at the end) the two threads of an OpenMP region can end up
taking turns on one core (CPU time = wall time, no gain over one thread): compare two-thread rows
only from a quiet machine, or set ``OMP_WAIT_POLICY=ACTIVE`` to see what the kernels can do.

Usage::

    python benchmarks/ppo_update.py                       # P=30, T=40, B=10, 1 thread
    python benchmarks/ppo_update.py --population 10 --threads 2 --device cuda
    python benchmarks/ppo_update.py --sections precision --precision-threads 1,2 --rounds 7
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import time
from collections.abc import Callable
from unittest import mock

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the capillary command does (cli.py)

import torch  # noqa: E402  (after OMP_WAIT_POLICY, which OpenMP reads when torch loads)

import rl.ppo  # noqa: E402
from rl import (  # noqa: E402
    ACTION_STREAM,
    SHUFFLE_STREAM,
    PopulationActorCritic,
    PopulationMLP,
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


def out_of_place_relu_forward(
    self: PopulationMLP, inputs: torch.Tensor, matmul_dtype: torch.dtype | None = None
) -> torch.Tensor:
    """``PopulationMLP.forward`` as it was before its ReLUs became in-place (the reference)."""
    hidden = inputs.reshape(self.population, -1, self.layer_sizes[0])
    last = len(self.weights) - 1
    for index, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
        hidden = torch.baddbmm(bias, hidden, weight)
        if index != last:
            hidden = torch.relu(hidden)
    outputs = hidden.reshape(self.population, *inputs.shape[1:-1], self.layer_sizes[-1])
    return outputs.squeeze(-1) if self.squeeze_output else outputs


def spread(seconds: list[float]) -> str:
    """``median [min, max]`` in milliseconds."""
    median, low, high = (1e3 * f(seconds) for f in (statistics.median, min, max))
    return f"{median:7.1f} [{low:5.1f},{high:6.1f}]"


def pow_sum_clip_grad_norm_per_member(
    parameters: list[torch.nn.Parameter], max_norm: float | None
) -> torch.Tensor:
    """``rl.ppo.clip_grad_norm_per_member`` as it was before it used ``vector_norm`` (reference)."""
    grads = [p.grad for p in parameters if p.grad is not None]
    norms = sum(g.pow(2).reshape(g.shape[0], -1).sum(dim=1) for g in grads).sqrt()
    if max_norm is not None:
        scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(scale.reshape(-1, *([1] * (g.dim() - 1))))
    return norms


def previous_code() -> contextlib.ExitStack:
    """A context in which the update runs the code before this comparison (the reference)."""
    stack = contextlib.ExitStack()
    stack.enter_context(mock.patch.object(PopulationMLP, "forward", out_of_place_relu_forward))
    stack.enter_context(mock.patch.object(rl.ppo, "clip_grad_norm_per_member",
                                          pow_sum_clip_grad_norm_per_member))
    return stack


def precision_table(seeds: list[int], rollout: Rollout, device: str, threads: list[int],
                    rounds: int, updates: int) -> None:
    """Wall and CPU time per update: float32, the previous code (out-of-place ReLU, pow + sum
    gradient norms), and bfloat16 matrix products, alternating within each round."""
    variants = {
        "float32, previous code": ({}, True),
        "float32 (default)": ({}, False),
        "bfloat16 matmuls": ({"matmul_dtype": "bfloat16"}, False),
    }
    schedules = {"4 epochs x 4 minibatches (trainer)": {"epochs": 4, "minibatches": 4},
                 "20 epochs x 1 minibatch (paper)": {"epochs": 20, "minibatches": 1}}
    print(f"\nprecision: P={len(seeds)}, {updates} update(s) per timing, median [min, max] "
          f"over {rounds} alternating rounds, ratio = float32 median / variant median")
    print(f"{'schedule':36s} {'threads':>7s} {'variant':38s} {'wall ms':>22s} "
          f"{'CPU ms':>22s} {'ratio wall':>10s} {'ratio CPU':>9s}")
    for schedule_name, schedule in schedules.items():
        closures = {}
        for name, (options, _) in variants.items():
            closures[name] = population_update(seeds, rollout, PPOConfig(**schedule, **options),
                                               device, False)
        wall = {(n, name): [] for n in threads for name in variants}
        cpu = {(n, name): [] for n in threads for name in variants}
        for round_index in range(rounds + 1):  # round 0 warms up (first oneDNN kernels)
            for n in threads:
                torch.set_num_threads(n)
                for name, (_, previous) in variants.items():
                    patch = previous_code() if previous else contextlib.nullcontext()
                    with patch:
                        start_wall, start_cpu = time.perf_counter(), time.process_time()
                        for _ in range(updates):
                            closures[name]()
                        if device == "cuda":
                            torch.cuda.synchronize()
                        spent_wall = (time.perf_counter() - start_wall) / updates
                        spent_cpu = (time.process_time() - start_cpu) / updates
                    if round_index > 0:
                        wall[n, name].append(spent_wall)
                        cpu[n, name].append(spent_cpu)
        for n in threads:
            reference_wall = statistics.median(wall[n, "float32 (default)"])
            reference_cpu = statistics.median(cpu[n, "float32 (default)"])
            for name in variants:
                w, c = wall[n, name], cpu[n, name]
                print(f"{schedule_name:36s} {n:7d} {name:38s} {spread(w)} {spread(c)} "
                      f"{reference_wall / statistics.median(w):9.2f}x "
                      f"{reference_cpu / statistics.median(c):8.2f}x")
    print(f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}; load average at end "
          f"{os.getloadavg()[0]:.2f}")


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
    parser.add_argument("--sections", default="population,precision",
                        help="comma-separated tables to print: population, precision (both)")
    parser.add_argument("--precision-threads", default="1,2",
                        help="torch thread counts of the precision table (default 1,2)")
    parser.add_argument("--rounds", type=int, default=7,
                        help="alternating rounds of the precision table (default 7)")
    parser.add_argument("--updates", type=int, default=2,
                        help="updates per timing in the precision table (default 2)")
    args = parser.parse_args()
    sections = {name.strip() for name in args.sections.split(",")}
    unknown = sections - {"population", "precision"}
    if unknown:
        parser.error(f"unknown sections {sorted(unknown)}; choose population and/or precision")
    global CLOCK
    clock = args.clock or ("wall" if args.device == "cuda" else "process")
    CLOCK = CLOCKS[clock]
    torch.set_num_threads(args.threads)
    seeds = list(range(args.population))
    rollout = random_rollout(args.population, args.steps, args.batch, args.device)
    if "population" in sections:
        population_table(args, seeds, rollout, clock)
    if "precision" in sections:
        precision_table(seeds, rollout, args.device,
                        [int(n) for n in args.precision_threads.split(",")], args.rounds,
                        args.updates)


def population_table(args: argparse.Namespace, seeds: list[int], rollout: Rollout,
                     clock: str) -> None:
    """Population update against P separate updates, and action sampling (first table)."""
    torch.set_num_threads(args.threads)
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
