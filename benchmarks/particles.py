"""Particle-engine throughput, measured in one run on this machine, with ratios.

(a) the Taichi engine in the training configuration: 10 robots (a = 1.4 µm, 2.5 body lengths/s,
    random actions every 50 steps) + RBCs at 15 % of the lumen in the default bed, walls, flow
    at 10 % of the swim speed, batched over 64 environments;
(b) the same physics as a vectorised PyTorch step (all pairs per env, gathers for the grids,
    torch.randn noise), same configuration;
(c) the Taichi engine in a wall-free periodic box (WCA only) and a JAX-MD Brownian simulation
    (``simulate.brownian``, WCA pair energy, periodic box, vmapped over the environments, 50
    steps per jitted call) at the same particle count.

(e) with ``--baseline REV``: case (a) for this tree against the engine of git revision REV
    (``git archive`` into a temporary folder, imported through PYTHONPATH), each in its own
    subprocess, alternating rounds; prints the median ratio this tree / REV of the rates per CPU
    second of the process (wall rates swing by 2x on a shared machine), issue 16's target being
    >= 1.7 (>= 4e7 particle-steps/s where REV did 2.3e7).

Usage: ``python benchmarks/particles.py [--envs 64] [--calls 20] [--threads 2] [--skip-jax]
[--baseline HEAD --rounds 3]``.
Prints particle-steps per second for each case and the ratios; nothing here is a test.
"""

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch


def measure(run_call, particle_steps_per_call: int, calls: int,
            repeats: int = 3) -> tuple[float, float]:
    """Best-of-``repeats`` particle-steps per second over ``calls`` calls (after one warm-up),
    and the cores used in that repeat (process CPU time / wall time)."""
    run_call()
    best, cores = math.inf, 0.0
    for _ in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        for _ in range(calls):
            run_call()
        wall = time.perf_counter() - start
        if wall < best:
            best, cores = wall, (time.process_time() - cpu) / wall
    return particle_steps_per_call * calls / best, cores


def taichi_case(config, geometry, flow, n_envs: int,
                calls: int) -> tuple[float, float, object]:
    from taichi_capillary.particles import ParticleEngine

    engine = ParticleEngine(config, geometry, flow, None, n_envs)
    engine.reset()
    generator = torch.Generator().manual_seed(0)

    def call():
        actions = torch.randint(0, 4, (n_envs, config.n_robots), generator=generator,
                                dtype=torch.int32)
        engine.advance(actions, 50)

    # best of 10 short repeats (~0.4 s each): this shared machine has slow phases of seconds
    rate, cores = measure(call, n_envs * engine.n_particles * 50, calls, repeats=10)
    return rate, cores, engine


class TorchReference:
    """The engine's physics as batched PyTorch tensor operations (float32, all pairs)."""

    def __init__(self, engine):
        self.e = engine
        self.pos = engine.position_um.to(torch.float32).clone()
        self.theta = engine.orientation_rad.to(torch.float32).clone()
        self.params = engine._params.clone()
        self.env = engine._env_params.clone()
        grid = engine._grid
        self.ny, self.nx = grid.shape[:2]
        self.grid = torch.cat([grid[..., :3], engine._normal], -1).reshape(-1, 5)
        self.inv_dx = 1.0 / engine.dx_um
        self.generator = torch.Generator().manual_seed(1)
        cfg = engine.config
        self.eps, self.extra = cfg.wca_epsilon_kt, cfg.force_extrapolation_fraction
        self.cap, self.push = cfg.displacement_cap_fraction, cfg.wall_pushback_fraction

    def lookup(self, pos):
        sx = (pos[..., 0] * self.inv_dx - 0.5).clamp(0, self.nx - 1)
        i0 = sx.long().clamp(max=self.nx - 2)
        tx = (sx - i0).unsqueeze(-1)
        sy = pos[..., 1] * self.inv_dx - 0.5
        j0f = torch.floor(sy)
        ty = (sy - j0f).unsqueeze(-1)
        j0 = j0f.long() % self.ny
        j1 = (j0 + 1) % self.ny
        g = self.grid
        row0, row1 = j0 * self.nx + i0, j1 * self.nx + i0
        return ((1 - tx) * (1 - ty) * g[row0] + tx * (1 - ty) * g[row0 + 1]
                + (1 - tx) * ty * g[row1] + tx * ty * g[row1 + 1])

    def step(self, actions):
        pos, theta, radius = self.pos, self.theta, self.params[..., 0]
        height = self.e.height_um
        d = pos[:, None, :, :] - pos[:, :, None, :]
        d[..., 1] -= height * torch.round(d[..., 1] / height)
        r2 = (d * d).sum(-1)
        cutoff = radius[:, :, None] + radius[:, None, :]
        sigma2 = cutoff * cutoff * 2 ** (-1 / 3)
        r2e = torch.maximum(r2, sigma2 * self.extra ** 2)
        s6 = (sigma2 / r2e) ** 3
        scale = 24 * self.eps * (2 * s6 * s6 - s6) / r2e * torch.sqrt(r2e / r2.clamp(min=1e-12))
        scale = torch.where((r2 < cutoff * cutoff) & (r2 > 0), scale, 0.0)
        force = -(scale.unsqueeze(-1) * d).sum(2)
        sample = self.lookup(pos)
        rw = radius * 2 ** (-1 / 6)
        dist = torch.maximum(sample[..., 0], rw * self.extra)
        s6w = (rw * rw / (dist * dist)) ** 3
        wall = torch.where(sample[..., 0] < radius, 24 * self.eps * (2 * s6w * s6w - s6w) / dist,
                           0.0)
        force += wall.unsqueeze(-1) * sample[..., 3:5]
        step = self.params[..., 1:2] * force
        n_robots = actions.shape[1]
        swim = self.env[:, 0:1] * (actions == 0)
        step[:, :n_robots, 0] += swim * torch.cos(theta[:, :n_robots])
        step[:, :n_robots, 1] += swim * torch.sin(theta[:, :n_robots])
        size = step.norm(dim=-1, keepdim=True)
        limit = (self.cap * radius).unsqueeze(-1)
        step = torch.where(size > limit, step * limit / size, step)
        noise = torch.randn(pos.shape[:2] + (3,), generator=self.generator)
        pos = pos + step + self.env[:, 2, None, None] * sample[..., 1:3] \
            + self.params[..., 2:3] * noise[..., :2]
        turn = self.env[:, 1:2] * ((actions == 1).float() - (actions == 2).float())
        theta[:, :n_robots] += turn + self.params[:, :n_robots, 3] * noise[:, :n_robots, 2]
        pos[..., 1] = torch.remainder(pos[..., 1], height)
        after = self.lookup(pos)
        inside = (after[..., 0] < self.push * radius).unsqueeze(-1)
        pos = torch.where(inside, pos + (self.push * radius - after[..., 0]).unsqueeze(-1)
                          * after[..., 3:5], pos)
        self.pos, self.theta = pos, theta


def torch_case(engine, calls: int) -> float:
    reference = TorchReference(engine)
    generator = torch.Generator().manual_seed(2)

    def call():
        actions = torch.randint(0, 4, (engine.n_envs, engine.n_robots), generator=generator)
        for _ in range(50):
            reference.step(actions)

    return measure(call, engine.n_envs * engine.n_particles * 50, calls, repeats=2)[0]


def jax_md_case(engine, calls: int) -> float:
    import jax
    import jax.numpy as jnp
    from jax_md import simulate, smap, space

    width, height = engine.width_um, engine.height_um
    displacement, shift = space.periodic(jnp.array([width, height], dtype=jnp.float32))
    sigma = 2 * engine.config.rbc_radius_um * 2 ** (-1 / 6)
    cutoff = 2 * engine.config.rbc_radius_um

    def wca(dr):
        inside = (dr < cutoff) & (dr > 1e-6)
        safe = jnp.where(inside, dr, cutoff)
        s6 = (sigma / safe) ** 6
        return jnp.where(inside, 4.0 * (s6 * s6 - s6) + 1.0, 0.0)

    energy_fn = smap.pair(wca, space.metric(displacement))
    diffusion = float(engine.translational_diffusion_um2_per_s[0, -1])
    init_fn, apply_fn = simulate.brownian(energy_fn, shift, engine.config.dt_s, kT=1.0,
                                          gamma=1.0 / diffusion)
    start = jnp.asarray(engine.position_um.numpy(), dtype=jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), engine.n_envs)
    state = jax.vmap(init_fn)(keys, start)

    @jax.jit
    def fifty_steps(state):
        return jax.vmap(lambda s: jax.lax.fori_loop(0, 50, lambda i, x: apply_fn(x), s))(state)

    holder = {"state": state}

    def call():
        holder["state"] = fifty_steps(holder["state"])
        holder["state"].position.block_until_ready()

    return measure(call, engine.n_envs * engine.n_particles * 50, calls)[0]


_CASE_A = """
import sys, torch
envs, threads, calls = (int(value) for value in sys.argv[2:5])
from taichi_capillary.runtime import init_taichi
init_taichi("cpu", threads=threads)
torch.set_num_threads(threads)
from taichi_capillary.geometry import resolve_geometry
from taichi_capillary.particles import SystemConfig
from taichi_capillary.flow import DEFAULT_DEPTH_UM
from taichi_capillary.scene import cached_flow
sys.path.insert(0, {benchmarks!r})
from particles import taichi_case
geometry = resolve_geometry(None)
flow = cached_flow(geometry, depth_um=DEFAULT_DEPTH_UM, arch="cpu")
rate, cores, engine = taichi_case(SystemConfig(), geometry, flow, envs, calls)
print("RATE", rate, rate / cores)  # per wall second, per CPU second of the process
"""


def baseline_ratio(revision: str, args: argparse.Namespace) -> None:
    """(e): case (a) here and at ``revision``, alternating subprocesses; median ratio."""
    root = Path(__file__).resolve().parents[1]
    script = _CASE_A.format(benchmarks=str(Path(__file__).resolve().parent))
    with tempfile.TemporaryDirectory() as folder, tempfile.TemporaryDirectory() as empty:
        archive = subprocess.run(["git", "-C", str(root), "archive", revision],
                                 capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)
        trees = {"this tree": str(root), revision: folder}
        rates: dict[str, list[float]] = {name: [] for name in trees}
        for round_ in range(args.rounds):
            for name, path in (trees.items() if round_ % 2 == 0 else
                               reversed(list(trees.items()))):
                environment = dict(os.environ, PYTHONPATH=path)
                done = subprocess.run(
                    [sys.executable, "-c", script, "x", str(args.envs), str(args.threads),
                     str(args.calls)], capture_output=True, text=True, env=environment,
                    cwd=empty)  # not the archive: "python -c" imports from its cwd first
                line = [x for x in done.stdout.splitlines() if x.startswith("RATE")]
                if done.returncode or not line:
                    raise SystemExit(f"{name} failed:\n{done.stderr[-3000:]}")
                wall_rate, cpu_rate = (float(x) for x in line[0].split()[1:3])
                rates[name].append(cpu_rate)
                print(f"    round {round_ + 1}: {name}: {wall_rate:.3g} particle-steps per wall "
                      f"second, {cpu_rate:.3g} per CPU second")
    here = sorted(rates["this tree"])[len(rates["this tree"]) // 2]
    there = sorted(rates[revision])[len(rates[revision]) // 2]
    ratios = sorted(a / b for a, b in zip(rates["this tree"], rates[revision], strict=True))
    print(f"(e) training config, this tree / {revision}, per CPU second of the process (robust "
          f"to the other jobs of a shared machine): median {here:.3g} / {there:.3g}; "
          f"median per-round ratio {ratios[len(ratios) // 2]:.2f}x (target >= 1.7x: "
          f"{'met' if ratios[len(ratios) // 2] >= 1.7 else 'NOT met'})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--calls", type=int, default=20, help="advance(50) calls per timing")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip-jax", action="store_true")
    parser.add_argument("--baseline", help="git revision to compare case (a) against (e)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds for (e)")
    args = parser.parse_args()
    if args.baseline:
        baseline_ratio(args.baseline, args)
        return
    torch.set_num_threads(args.threads)
    from taichi_capillary.flow import DEFAULT_DEPTH_UM
    from taichi_capillary.geometry import resolve_geometry
    from taichi_capillary.particles import SystemConfig
    from taichi_capillary.runtime import init_taichi
    from taichi_capillary.scene import cached_flow

    init_taichi("cpu", threads=args.threads)
    geometry = resolve_geometry(None)
    flow = cached_flow(geometry, depth_um=DEFAULT_DEPTH_UM, arch="cpu")
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start; "
          f"threads {args.threads}")
    config = SystemConfig()
    rate_a, cores_a, engine = taichi_case(config, geometry, flow, args.envs, args.calls)
    print(f"(a) taichi, training config: E={args.envs}, N={engine.n_particles} "
          f"({engine.n_robots} robots + {engine.n_rbc} RBCs), walls + flow: "
          f"{rate_a:.3g} particle-steps/s, {cores_a:.2f} cores busy (CPU time / wall)")
    counters = {k: int(v.sum()) for k, v in engine.counters.items()}
    print(f"    safety counters after the timing: {counters}")
    rate_b = torch_case(engine, max(1, args.calls // 10))
    print(f"(b) vectorised PyTorch reference, same physics: {rate_b:.3g} particle-steps/s "
          f"-> taichi / torch = {rate_a / rate_b:.1f}x")
    box = SystemConfig(rbc_count=engine.n_rbc, open_box_width_um=engine.width_um,
                       open_box_height_um=engine.height_um, rbc_area_fraction=0.15)
    rate_c, _, open_engine = taichi_case(box, None, None, args.envs, args.calls)
    print(f"(c) taichi, open periodic box, WCA only, same N and E: {rate_c:.3g} particle-steps/s")
    if not args.skip_jax:
        try:
            rate_d = jax_md_case(open_engine, max(2, args.calls // 4))
            print(f"    JAX-MD simulate.brownian, same box, N, E (vmap + fori_loop, jit): "
                  f"{rate_d:.3g} particle-steps/s -> taichi / JAX-MD = {rate_c / rate_d:.1f}x")
        except ImportError as error:
            print(f"    JAX-MD not available ({error}); pip install jax-md")
    print(f"target (a) >= 2e7 particle-steps/s: {'met' if rate_a >= 2e7 else 'NOT met'} "
          f"({rate_a / 2e7:.2f} of it); ESPResSo peer (notes, same machine type): 3.3e6 tuned, "
          f"1 process -> (a) / ESPResSo = {rate_a / 3.3e6:.1f}x")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
