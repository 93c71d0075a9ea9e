"""Sweep throughput: trainings per hour, 1 vs 2 workers, and the projected cost of a preset.

Each worker is a process that trains one shard-sized mixed population (members spread over
the quick grid's radii and speeds) for a few timed episodes after a warm-up, then deploys the
members (``sweeps.shard.deploy_members``, as a shard does) after an untimed warm-up: a long
deployment of ``--deploy-s`` between two short ones of two recording intervals (the faster
short one counts). The difference between long and short is the steady rate, what a 2-h
deployment runs at; the short one less its steady part is the fixed cost (checkpoints,
engine set-up, metrics, writing). The benchmark runs one worker with all threads, then
``--workers`` workers with the threads split between them, at the same time, and reports

* member-episodes per second and paper-length (10,000-episode) trainings per hour,
* simulated deployment seconds per wall second (member-seconds/s), steady and fixed cost,
* particle-steps per second of the engine inside training (its ``simulation_s``) and of the
  deployment (steady, and a ``--deploy-s`` deployment as a whole), with their ratio (issue 16:
  a 2-h deployment at least at the engine's training-time rate), and the same ratio per
  CPU-second of the worker process (the training's ``env.step`` calls against the deployment's
  steady part), which other jobs on the machine disturb less,
* the scaling from 1 to W workers (same run, so the same machine state),
* the projected wall time of a preset (default ``paper``: 1,680 trainings of 10,000 episodes
  and 1,680 deployments of 2 h) on this machine and on M such machines.

    python benchmarks/sweep.py [--members 24] [--episodes 10] [--deploy-s 60] [--workers 2]

With ``PYTHONPATH`` set to another checkout the same script measures that checkout's library
(e.g. the code before a change, in a ``git worktree``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def worker(args: argparse.Namespace) -> None:
    """One process: train and deploy a shard-sized population, print timings as JSON."""
    import tempfile
    from pathlib import Path

    import torch

    from taichi_capillary.runtime import init_taichi, torch_device
    from taichi_capillary.scene import build_scene
    from taichi_capillary.sweeps import sweep_config
    from taichi_capillary.sweeps.shard import deploy_members, deployment_particle_steps
    from taichi_capillary.training import Member, Trainer, read_metrics

    torch.set_num_threads(args.threads)
    init_taichi(args.arch, threads=args.threads)
    sweep = sweep_config("quick", episodes=args.warmup + args.episodes,
                         deploy_duration_s=args.deploy_s, members_per_shard=args.members)
    plan = sweep.members()
    members = [Member(m["radius_um"], m["speed_bl_per_s"], seed=m["seed"] + args.index)
               for m in (plan * (args.members // len(plan) + 1))[: args.members]]
    config = sweep.shard_config(members)
    scene = build_scene(config.scene, arch=args.arch, progress=False)
    with tempfile.TemporaryDirectory() as folder:
        trainer = Trainer(config, Path(folder) / "train", scene, device=torch_device())
        trainer.train(progress=False, stop_after_episodes=args.warmup)
        # the process CPU time of the engine inside training (env.step, as simulation_s)
        engine_cpu = [0.0]
        step = trainer.env.step

        def timed_step(actions: torch.Tensor) -> tuple:
            tic = time.process_time()
            out = step(actions)
            engine_cpu[0] += time.process_time() - tic
            return out

        trainer.env.step = timed_step
        tic = time.perf_counter()
        trainer.train(progress=False)
        train_s = time.perf_counter() - tic
        simulation_s = float(np.nansum(read_metrics(Path(folder) / "train")["simulation_s"]
                                       [args.warmup:, 0]))
        # untimed warm-up (compiles what training did not), then a short deployment before
        # and after the long one: the faster of the two (other jobs only ever add time)
        short_s = 2 * sweep.deploy_record_every_s
        times, cpu = {}, {}
        for name, duration in (("warm-up", short_s), ("short", short_s),
                               ("long", sweep.deploy_duration_s), ("short again", short_s)):
            part = dataclasses.replace(sweep, deploy_duration_s=duration)
            tic, cpu_tic = time.perf_counter(), time.process_time()
            deploy_members(part, Path(folder) / "train", Path(folder) / f"deploy-{name}",
                           scene, torch_device())
            times[name] = time.perf_counter() - tic
            cpu[name] = time.process_time() - cpu_tic
        for spent in (times, cpu):
            spent["short"] = min(spent["short"], spent.pop("short again"))
    # particle-steps: a member's deployment (robots + RBCs), and a member-episode at the same
    # particle count (decisions x steps per decision)
    deploy_steps = deployment_particle_steps(sweep, scene.geometry)
    per_second = deploy_steps / sweep.deploy_duration_s
    episode_steps = per_second * sweep.task.decisions_per_episode * sweep.task.decision_interval_s
    member_s = args.members * (sweep.deploy_duration_s - short_s)
    # NaN when other jobs made the long deployment no slower than the short one
    steady = (member_s / (times["long"] - times["short"]) if times["long"] > times["short"]
              else float("nan"))
    train_steps = args.members * args.episodes * episode_steps
    print(json.dumps({"member_episodes": args.members * args.episodes, "train_s": train_s,
                      "member_deploy_s": args.members * args.deploy_s,
                      "deploy_s": times["long"], "steady_member_s_per_s": steady,
                      "deploy_fixed_s": times["short"] - args.members * short_s / steady,
                      "train_engine_steps_per_s": train_steps / simulation_s,
                      # per CPU-second of the worker process (all its threads)
                      "train_engine_steps_per_cpu_s": train_steps / engine_cpu[0],
                      "steady_steps_per_cpu_s": (member_s * per_second
                                                 / (cpu["long"] - cpu["short"])
                                                 if cpu["long"] > cpu["short"] else float("nan")),
                      "particle_steps_per_member_s": per_second}))


def launch(workers: int, threads: int, args: argparse.Namespace) -> dict[str, float]:
    """Run ``workers`` worker processes at once; aggregate rates."""
    commands = [[sys.executable, __file__, "--worker", "--index", str(k), "--threads",
                 str(threads), "--members", str(args.members), "--episodes",
                 str(args.episodes), "--warmup", str(args.warmup), "--deploy-s",
                 str(args.deploy_s), "--arch", args.arch] for k in range(workers)]
    processes = [subprocess.Popen(c, stdout=subprocess.PIPE, text=True) for c in commands]
    results = []
    for process in processes:
        stdout, _ = process.communicate()
        if process.returncode:
            raise SystemExit(f"worker failed ({process.returncode})")
        results.append(json.loads(stdout.strip().splitlines()[-1]))
    # Rates add up only while the workers overlap; the slowest worker bounds the phase.
    train = sum(r["member_episodes"] for r in results) / max(r["train_s"] for r in results)
    deploy = sum(r["member_deploy_s"] for r in results) / max(r["deploy_s"] for r in results)
    # the engine's rate inside training (simulation time only) and the deployment's rate, in
    # particle-steps per wall second summed over the workers
    engine = sum(r["train_engine_steps_per_s"] for r in results)
    deployment = deploy * results[0]["particle_steps_per_member_s"]
    steady = sum(r["steady_member_s_per_s"] for r in results)
    return {"workers": workers, "threads": threads, "member_episodes_per_s": train,
            "trainings_per_hour": train * 3600 / 10_000, "deploy_member_s_per_s": deploy,
            "train_engine_steps_per_s": engine, "deploy_steps_per_s": deployment,
            "steady_member_s_per_s": steady,
            "steady_steps_per_s": steady * results[0]["particle_steps_per_member_s"],
            "deploy_fixed_s": max(r["deploy_fixed_s"] for r in results),
            "cpu_ratio": float(np.median([r["steady_steps_per_cpu_s"]
                                          / r["train_engine_steps_per_cpu_s"] for r in results])),
            "members": sum(args.members for _ in results)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", type=int, default=24, help="members per shard")
    parser.add_argument("--episodes", type=int, default=10, help="timed episodes")
    parser.add_argument("--warmup", type=int, default=2, help="untimed episodes (compilation)")
    parser.add_argument("--deploy-s", type=float, default=60.0,
                        help="simulated seconds of the long timed deployment (the short one "
                             "is two recording intervals)")
    parser.add_argument("--workers", type=int, default=2, help="workers of the second case")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1,
                        help="threads of this machine to use")
    parser.add_argument("--preset", default="paper", help="preset whose cost is projected")
    parser.add_argument("--machines", type=int, default=8,
                        help="also project the cost on this many such machines")
    parser.add_argument("--arch", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--index", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return

    from taichi_capillary.sweeps import sweep_config

    one = launch(1, args.threads, args)
    many = launch(args.workers, max(1, args.threads // args.workers), args)
    best = max((one, many), key=lambda r: r["member_episodes_per_s"])
    for row in (one, many):
        print(f"{row['workers']} worker(s) x {row['threads']} thread(s): "
              f"{row['member_episodes_per_s']:.1f} member-episodes/s = "
              f"{row['trainings_per_hour']:.1f} paper-length trainings/h "
              f"({60 / row['trainings_per_hour']:.2f} min per training, target <= 2); "
              f"deployment {row['deploy_member_s_per_s']:.0f} simulated member-s per s")
        engine, steady = row["train_engine_steps_per_s"], row["steady_steps_per_s"]
        # a 2-h deployment of the same members: the fixed cost once, the rest at the steady rate
        member_s = row["members"] * 7200.0
        two_hours = steady * member_s / (row["deploy_fixed_s"] * row["steady_member_s_per_s"]
                                         + member_s)
        print(f"    particle-steps/s: engine while training {engine:.3g}; deployment steady "
              f"{steady:.3g} (ratio {steady / engine:.2f}, target >= 1), a 2-h deployment "
              f"{two_hours:.3g} (ratio {two_hours / engine:.2f}), this {args.deploy_s:g}-s one "
              f"as a whole {row['deploy_steps_per_s']:.3g} (ratio "
              f"{row['deploy_steps_per_s'] / engine:.2f})")
        if not steady > 0:
            print("    (the steady rate is unmeasured: other jobs slowed the short deployment "
                  "more than the long one; give a longer --deploy-s)")
        print(f"    deployment fixed cost {row['deploy_fixed_s']:.2f} s per shard (checkpoints, "
              "engine set-up, metrics, writing); per CPU-second of a worker (robust on a "
              f"shared machine) deployment steady / engine in training = {row['cpu_ratio']:.2f}")
    print(f"scaling 1 -> {args.workers} workers: training "
          f"{many['member_episodes_per_s'] / one['member_episodes_per_s']:.2f}x, deployment "
          f"{many['deploy_member_s_per_s'] / one['deploy_member_s_per_s']:.2f}x")
    preset = sweep_config(args.preset)
    trainings = len(preset.members())
    train_h = trainings * preset.episodes / best["member_episodes_per_s"] / 3600
    # a preset's deployments at the steady rate, plus the fixed cost of each shard's
    deploy_rate = max(one["steady_member_s_per_s"], many["steady_member_s_per_s"])
    shards = -(-trainings // preset.members_per_shard)
    deploy_h = (trainings * preset.deploy_duration_s / deploy_rate
                + shards * best["deploy_fixed_s"] / best["workers"]) / 3600
    total = train_h + deploy_h
    print(f"projected '{args.preset}' preset ({trainings} trainings x {preset.episodes} "
          f"episodes, {preset.deploy_duration_s:g} s deployments): training {train_h:.1f} h + "
          f"deployment {deploy_h:.1f} h = {total:.1f} h on this machine, "
          f"{total / args.machines:.1f} h on {args.machines} such machines")


if __name__ == "__main__":
    main()
