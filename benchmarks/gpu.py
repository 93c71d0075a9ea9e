"""The CUDA path checked against the CPU and timed: particle engine, lattice Boltzmann, PPO
update, one training shard.

Each part runs once per arch in its own subprocess (Taichi is initialised once per process):
first on the CPU, then on CUDA when it is available. The CUDA result is compared with the CPU
one and both are timed; the script prints the differences, the timings and the CUDA / CPU
ratios. Without CUDA it runs the CPU parts (so the script itself stays exercised), says that the
GPU parts were skipped and exits with status 0. Nothing here is a test.

* engine: the training configuration (default bed, 10 robots + RBCs, walls, flow) for ``--envs``
  environments in the environment layout (one thread per env) on both archs: the same seeds
  give the same start, then ``--check-steps`` steps with fixed actions; the CUDA positions must
  agree with the CPU ones to ``--engine-atol`` µm (float32 forces and grids, contracted
  differently by the two compilers: trajectories drift apart slowly, so the check is short).
  Timed: particle-steps per second over ``advance(50)`` calls.
* particle: the same run in the particle-parallel layout (one thread per particle,
  ``particles/parallel.py``, what ``layout="auto"`` picks on CUDA) on CUDA, against the CPU
  environment layout (same check and bound); without CUDA the particle layout runs on the CPU
  instead (agreement and its speed against the environment layout there). ``--steps-per-launch``
  sets the steps unrolled per launch on CUDA.
* lbm: a straight channel solved on both archs (float64): the velocity fields must agree to
  1e-9 relative. Timed: the solve.
* ppo: one population PPO update (P = ``--population``, T = 40, B = 10) of identically seeded
  members on identical data: the parameters after the update must agree to 1e-4 relative.
  Timed: one update.
* training: a two-episode training shard of ``--population`` members (3 robots, few RBCs, 8
  decisions per episode); checks finite losses and the completion marker. Timed: per episode.

Usage: ``python benchmarks/gpu.py [--envs 64] [--population 30] [--threads 2]
[--steps-per-launch 8] [--parts engine,particle]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the capillary command does (cli.py)

PARTS = ("engine", "particle", "lbm", "ppo", "training")


# ----------------------------------------------------------------------------------------------
# Workers (one arch each, in a subprocess)
# ----------------------------------------------------------------------------------------------


def _synchronise(arch: str) -> None:
    import taichi as ti
    import torch

    ti.sync()
    if arch == "cuda":
        torch.cuda.synchronize()


def engine_worker(arch: str, args: argparse.Namespace, out: Path) -> dict:
    import torch

    from taichi_capillary.geometry import resolve_geometry
    from taichi_capillary.particles import ParticleEngine, SystemConfig, parallel
    from taichi_capillary.scene import cached_flow

    geometry = resolve_geometry(None)
    flow = cached_flow(geometry, depth_um=7.94, arch="cpu")
    if args.steps_per_launch:
        parallel.STEPS_PER_LAUNCH_CUDA = args.steps_per_launch
    layout = "particle" if args.worker == "particle" else "environment"
    tic = time.perf_counter()
    engine = ParticleEngine(SystemConfig(), geometry, flow, None, args.envs, device=arch,
                            layout=layout)
    engine.set_env_parameters(seed=torch.arange(args.envs) * 7919 + 3)
    engine.reset()
    start = engine.position_um.cpu().numpy().copy()  # on the CPU .cpu() is the live tensor
    generator = torch.Generator().manual_seed(0)
    fixed = torch.randint(0, 4, (args.envs, engine.n_robots), generator=generator,
                          dtype=torch.int32).to(arch)
    engine.advance(fixed, args.check_steps)
    np.savez(out, start=start, position=engine.position_um.cpu().numpy())
    first_call = time.perf_counter() - tic  # set-up, placement, compile, the check steps

    def call() -> None:
        actions = torch.randint(0, 4, (args.envs, engine.n_robots), generator=generator,
                                dtype=torch.int32).to(arch)
        engine.advance(actions, 50)

    call()
    _synchronise(arch)
    rates = []
    for _ in range(args.repeats):
        tic = time.perf_counter()
        for _ in range(args.calls):
            call()
        _synchronise(arch)
        rates.append(args.envs * engine.n_particles * 50 * args.calls
                     / (time.perf_counter() - tic))
    return {"rate": float(np.median(rates)), "n_particles": engine.n_particles,
            "layout": engine.layout, "first_call_s": first_call}


def lbm_worker(arch: str, args: argparse.Namespace, out: Path) -> dict:
    from taichi_capillary.flow import solve_flow
    from taichi_capillary.geometry import Geometry

    mask = np.zeros((96, 48), dtype=np.uint8)
    mask[:, 6:42] = 1
    geometry = Geometry(mask, 0.4, "channel")
    solve_flow(geometry, arch=arch, precision="f64", max_steps=200)  # compile
    tic = time.perf_counter()
    flow = solve_flow(geometry, arch=arch, precision="f64")
    seconds = time.perf_counter() - tic
    np.savez(out, velocity=np.asarray(flow.velocity))
    return {"seconds": seconds}


def ppo_worker(arch: str, args: argparse.Namespace, out: Path) -> dict:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from ppo_update import random_rollout

    from rl import (
        SHUFFLE_STREAM,
        PopulationActorCritic,
        PPOConfig,
        make_optimiser,
        member_generators,
        ppo_update,
    )

    seeds = list(range(args.population))
    rollout = random_rollout(args.population, 40, 10, arch)
    # the check: full-batch epochs (no shuffle, whose generators differ between devices)
    check = PPOConfig(epochs=4, minibatches=1)
    model = PopulationActorCritic(args.population, 1, 4, seeds=seeds, device=arch)
    ppo_update(model, make_optimiser(model, check), rollout, check)
    np.savez(out, **{name: value.detach().cpu().numpy()
                     for name, value in model.state_dict().items()})
    # the timing: the trainer's schedule (4 epochs of 4 minibatches)
    config = PPOConfig(epochs=4, minibatches=4)
    model = PopulationActorCritic(args.population, 1, 4, seeds=seeds, device=arch)
    optimiser = make_optimiser(model, config)
    generators = member_generators(seeds, SHUFFLE_STREAM, arch)
    ppo_update(model, optimiser, rollout, config, generators)
    best = float("inf")
    for _ in range(args.repeats):
        _synchronise_torch(arch)
        tic = time.perf_counter()
        ppo_update(model, optimiser, rollout, config, generators)
        _synchronise_torch(arch)
        best = min(best, time.perf_counter() - tic)
    return {"seconds": best}


def _synchronise_torch(arch: str) -> None:
    import torch

    if arch == "cuda":
        torch.cuda.synchronize()


def training_worker(arch: str, args: argparse.Namespace, out: Path) -> dict:
    from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
    from taichi_capillary.scene import build_scene
    from taichi_capillary.training import TrainConfig, Trainer, read_metrics

    scene = build_scene(progress=False)
    task = ChemotaxisConfig(n_robots=3, decisions_per_episode=8, system={"rbc_count": 8})
    with tempfile.TemporaryDirectory() as folder:
        config = TrainConfig(population=args.population, episodes=3, seed=5, task=task,
                             checkpoint_every_episodes=10)
        trainer = Trainer(config, folder, scene, device=arch)
        trainer.train(progress=False, stop_after_episodes=1)  # compile, warm caches
        tic = time.perf_counter()
        trainer.train(progress=False)
        seconds = (time.perf_counter() - tic) / 2
        table = read_metrics(folder)
        complete = (Path(folder) / "COMPLETE").exists()
    losses = np.asarray(table["policy_loss"], dtype=float)
    return {"seconds_per_episode": seconds, "complete": complete,
            "finite": bool(np.isfinite(losses).all())}


WORKERS = {"engine": engine_worker, "particle": engine_worker, "lbm": lbm_worker, "ppo": ppo_worker,
           "training": training_worker}


def worker_main(args: argparse.Namespace) -> None:
    import torch

    from taichi_capillary.runtime import init_taichi

    torch.set_num_threads(args.threads)
    init_taichi(args.arch, threads=args.threads if args.arch == "cpu" else None)
    result = WORKERS[args.worker](args.arch, args, Path(args.out))
    print("RESULT " + json.dumps(result))


# ----------------------------------------------------------------------------------------------
# Driver
# ----------------------------------------------------------------------------------------------


def run_part(part: str, arch: str, args: argparse.Namespace, folder: Path,
             worker: str | None = None) -> dict | None:
    """Run ``worker`` (default: the part's own; for the particle part on the CPU the
    environment layout, its reference) on ``arch`` in a subprocess."""
    if worker is None:
        worker = "engine" if (part, arch) == ("particle", "cpu") else part
    out = folder / f"{part}_{arch}_{worker}.npz"
    command = [sys.executable, __file__, "--worker", worker, "--arch", arch, "--out", str(out),
               "--envs", str(args.envs), "--population", str(args.population), "--threads",
               str(args.threads), "--calls", str(args.calls), "--repeats", str(args.repeats),
               "--check-steps", str(args.check_steps), "--steps-per-launch",
               str(args.steps_per_launch)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=args.timeout)
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    if done.returncode != 0 or not lines:
        print(f"  {part} on {arch} ({worker}) FAILED (exit {done.returncode}):\n"
              + (done.stdout[-1500:] + done.stderr[-3000:]).rstrip())
        return None
    result = json.loads(lines[-1][len("RESULT "):])
    result["arrays"] = dict(np.load(out)) if out.exists() else {}
    return result


def compare(part: str, cpu: dict, cuda: dict, args: argparse.Namespace) -> tuple[str, bool]:
    """(a line saying how far the CUDA result is from the CPU one, whether it is close)."""
    a, b = cpu["arrays"], cuda["arrays"]
    if part in ("engine", "particle"):
        start = float(np.abs(a["start"] - b["start"]).max())
        after = float(np.abs(a["position"] - b["position"]).max())
        ok = start == 0.0 and after <= args.engine_atol
        return (f"start identical: {start == 0.0}; after {args.check_steps} steps max |dx| "
                f"{after:.2e} µm (bound {args.engine_atol:g})"), ok
    if part == "lbm":
        scale = float(np.abs(a["velocity"]).max())
        difference = float(np.abs(a["velocity"] - b["velocity"]).max()) / scale
        return f"max |du| / max |u| = {difference:.2e} (bound 1e-9)", difference <= 1e-9
    if part == "ppo":
        worst = max(float(np.abs(a[k] - b[k]).max() / max(np.abs(a[k]).max(), 1e-12))
                    for k in a)
        return f"parameters after one update: max relative difference {worst:.2e}", worst < 1e-4
    ok = bool(cuda["complete"] and cuda["finite"])
    return f"completed {cuda['complete']}, finite losses {cuda['finite']}", ok


def timing_line(part: str, result: dict) -> str:
    if part in ("engine", "particle"):
        return (f"{result['rate']:.3g} particle-steps/s (N = {result['n_particles']}, "
                f"{result['layout']} layout; first call {result['first_call_s']:.1f} s)")
    if part == "training":
        return f"{result['seconds_per_episode']:.3f} s per episode"
    return f"{result['seconds']:.3f} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--population", type=int, default=30)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--calls", type=int, default=10, help="advance(50) calls per timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--check-steps", type=int, default=20)
    parser.add_argument("--engine-atol", type=float, default=1e-4)
    parser.add_argument("--steps-per-launch", type=int, default=0,
                        help="particle layout on CUDA: steps per launch (0: the default)")
    parser.add_argument("--timeout", type=int, default=1800, help="seconds per part and arch")
    parser.add_argument("--parts", default=",".join(PARTS))
    parser.add_argument("--worker", choices=PARTS, help=argparse.SUPPRESS)
    parser.add_argument("--arch", default="cpu", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker_main(args)
        return

    from taichi_capillary.runtime import cuda_available

    archs = ["cpu"] + (["cuda"] if cuda_available() else [])
    if len(archs) == 1:
        print("CUDA is not available here (torch.cuda.is_available() is False): running the "
              "CPU parts only; the CUDA checks and ratios are skipped.")
    failures = 0
    cuda_rates: dict[str, float | None] = {}
    with tempfile.TemporaryDirectory() as folder:
        for part in args.parts.split(","):
            print(f"[{part}]")
            if part == "particle" and len(archs) == 1:
                failures += particle_layout_on_cpu(args, Path(folder))
                continue
            results = {arch: run_part(part, arch, args, Path(folder)) for arch in archs}
            for arch, result in results.items():
                if result is None:
                    failures += 1
                else:
                    print(f"  {arch:>4}: {timing_line(part, result)}")
            if len(archs) == 2 and all(results.values()):
                line, ok = compare(part, results["cpu"], results["cuda"], args)
                failures += not ok
                ratio = _ratio(part, results["cpu"], results["cuda"])
                print(f"  cuda vs cpu: {line} -> {'OK' if ok else 'MISMATCH'}; "
                      f"cuda / cpu speed {ratio:.1f}x")
            cuda_rates[part] = (results.get("cuda") or {}).get("rate")
            if part == "particle" and cuda_rates.get("engine") and cuda_rates["particle"]:
                print("  cuda particle layout / cuda environment layout speed "
                      f"{cuda_rates['particle'] / cuda_rates['engine']:.1f}x")
    print("all parts ran" + (" and agree" if len(archs) == 2 else "")
          if failures == 0 else f"{failures} problem(s), see above")
    sys.exit(1 if failures else 0)


def particle_layout_on_cpu(args: argparse.Namespace, folder: Path) -> int:
    """Without CUDA: the particle layout on the CPU against the environment layout there
    (agreement and the speed ratio); returns the number of problems (0 or 1)."""
    reference = run_part("particle", "cpu", args, folder)
    particle = run_part("particle", "cpu", args, folder, worker="particle")
    if reference is None or particle is None:
        return 1
    for label, result in (("cpu environment", reference), ("cpu particle", particle)):
        print(f"  {label:>16}: {timing_line('particle', result)}")
    line, ok = compare("particle", reference, particle, args)
    print(f"  cpu particle vs cpu environment: {line} -> {'OK' if ok else 'MISMATCH'}; "
          f"particle / environment speed {particle['rate'] / reference['rate']:.2f}x (the "
          "particle layout is meant for GPUs)")
    return 0 if ok else 1


def _ratio(part: str, cpu: dict, cuda: dict) -> float:
    if part in ("engine", "particle"):
        return cuda["rate"] / cpu["rate"]
    key = "seconds_per_episode" if part == "training" else "seconds"
    return cpu[key] / cuda[key]


if __name__ == "__main__":
    main()
