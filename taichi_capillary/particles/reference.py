"""NumPy reference of one engine step (float64), written independently of the kernels.

Same physics and the same random numbers (the Philox twin and the same counters), vectorised
over environments and particles with all pairs instead of neighbour lists. Used by the tests to
check one step of ``advance_kernel`` on small systems.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taichi_capillary.particles.forces import pair_force_numpy, wca_force_magnitude_numpy
from taichi_capillary.particles.rng import (
    normal_pair_numpy,
    philox4x32_numpy,
    split_u64_numpy,
)
from taichi_capillary.particles.walls import sample_grid_numpy, sample_normal_numpy


@dataclass
class StepInputs:
    """Everything one step needs, as NumPy arrays (copied from an engine)."""

    position: np.ndarray  # [E, N, 2]
    orientation: np.ndarray  # [E, N]
    params: np.ndarray  # [E, N, 4]: radius, D_t dt, sqrt(2 D_t dt), sqrt(2 D_r dt)
    env_params: np.ndarray  # [E, 4]: swim step, turn step, flow step, unused
    actions: np.ndarray  # [E, n_robots]
    seed: np.ndarray  # [E]
    step: np.ndarray  # [E]
    grid: np.ndarray  # [ny, nx, 4]
    normal: np.ndarray  # [ny, nx, 2]
    n_robots: int
    width: float
    height: float
    dx: float
    periodic_x: bool
    has_walls: bool
    has_grid: bool
    epsilon: float
    extrapolation: float
    cap_fraction: float
    pushback_fraction: float
    rotate_passive: bool


def inputs_from_engine(engine, actions) -> StepInputs:
    """Snapshot an engine's state and settings for :func:`reference_step`."""
    cfg = engine.config
    robots = max(engine.n_robots, 1)
    acts = np.full((engine.n_envs, robots), 3) if actions is None else np.asarray(actions)
    return StepInputs(
        position=engine.position_um.cpu().numpy().astype(np.float64),
        orientation=engine.orientation_rad.cpu().numpy().astype(np.float64),
        params=engine._params.cpu().numpy().astype(np.float64),
        env_params=engine._env_params.cpu().numpy().astype(np.float64),
        actions=acts, seed=engine._seed.cpu().numpy(), step=engine.step.cpu().numpy(),
        grid=engine._grid.cpu().numpy(), normal=engine._normal.cpu().numpy(),
        n_robots=engine.n_robots, width=engine.width_um, height=engine.height_um,
        dx=engine.dx_um, periodic_x=bool(engine.periodic_x), has_walls=bool(engine.has_walls),
        has_grid=bool(engine.has_grid), epsilon=cfg.wca_epsilon_kt,
        extrapolation=cfg.force_extrapolation_fraction,
        cap_fraction=cfg.displacement_cap_fraction,
        pushback_fraction=cfg.wall_pushback_fraction,
        rotate_passive=cfg.rbc_rotational_diffusion)


def reference_noise(seed: np.ndarray, step: np.ndarray, n_particles: int, n_robots: int,
                    rotate_passive: bool) -> np.ndarray:
    """Standard normals [E, N, 3] (x, y, theta) that the engine uses at ``step``.

    Robots (and every particle when passive rotation is on): Philox counter
    (step lo, step hi, particle, 0) keyed by the env's seed, words 0-1 -> x, y and words 2-3
    -> theta (cos branch).
    Passive particles otherwise: one call per pair of ranks r = 2k, 2k+1 (r = index - n_robots),
    counter (step lo, step hi, 2^31 | k, 0); words 0-1 for the even rank, 2-3 for the odd.
    """
    n_envs = len(seed)
    out = np.zeros((n_envs, n_particles, 3))
    key_lo, key_hi = split_u64_numpy(seed)
    step_lo, step_hi = split_u64_numpy(step)
    env = np.zeros(n_envs, dtype=np.uint32)  # the env enters through its seed only
    key = np.stack([key_lo, key_hi], axis=-1)[:, None, :]
    single = np.arange(n_particles) if rotate_passive else np.arange(n_robots)
    if len(single):
        counter = np.stack(np.broadcast_arrays(step_lo[:, None], step_hi[:, None],
                                               single[None, :].astype(np.uint32),
                                               env[:, None]), axis=-1)
        words = philox4x32_numpy(counter, key)
        gx, gy = normal_pair_numpy(words[..., 0], words[..., 1])
        gt, _ = normal_pair_numpy(words[..., 2], words[..., 3])
        out[:, single, 0], out[:, single, 1], out[:, single, 2] = gx, gy, gt
    if not rotate_passive and n_particles > n_robots:
        ranks = np.arange(n_particles - n_robots)
        pair = (ranks >> 1).astype(np.uint32) | np.uint32(0x80000000)
        counter = np.stack(np.broadcast_arrays(step_lo[:, None], step_hi[:, None],
                                               pair[None, :], env[:, None]), axis=-1)
        words = philox4x32_numpy(counter, key)
        odd = (ranks % 2 == 1)[None, :]
        first = np.where(odd, words[..., 2], words[..., 0])
        second = np.where(odd, words[..., 3], words[..., 1])
        gx, gy = normal_pair_numpy(first, second)
        out[:, n_robots:, 0], out[:, n_robots:, 1] = gx, gy
    return out


def _minimum_image(delta: np.ndarray, period: float, periodic: bool) -> np.ndarray:
    if not periodic:
        return delta
    return delta - period * np.round(delta / period)


def reference_step(inputs: StepInputs) -> dict[str, np.ndarray]:
    """One Euler–Maruyama step; returns position, orientation, y_shift, capped, pushed."""
    s = inputs
    pos = s.position.copy()
    n_envs, n = pos.shape[:2]
    radius = s.params[..., 0]
    # pair forces: all pairs, minimum image
    dx = _minimum_image(pos[:, None, :, 0] - pos[:, :, None, 0], s.width, s.periodic_x)
    dy = _minimum_image(pos[:, None, :, 1] - pos[:, :, None, 1], s.height, True)
    cutoff = radius[:, :, None] + radius[:, None, :]
    fx, fy = pair_force_numpy(dx, dy, cutoff, s.epsilon, s.extrapolation)
    eye = np.eye(n, dtype=bool)[None]
    force = np.stack([np.where(eye, 0.0, fx).sum(-1), np.where(eye, 0.0, fy).sum(-1)], -1)
    # wall force and flow at the current positions
    flow = np.zeros_like(pos)
    if s.has_grid:
        sampled = sample_grid_numpy(s.grid, pos[..., 0], pos[..., 1], s.dx, s.periodic_x)
        normal = sample_normal_numpy(s.normal, pos[..., 0], pos[..., 1], s.dx, s.periodic_x)
        flow = sampled[..., 1:3]
        if s.has_walls:
            push = wca_force_magnitude_numpy(sampled[..., 0], radius, s.epsilon,
                                             s.extrapolation)
            force += push[..., None] * normal
    step = s.params[..., 1:2] * force
    theta = s.orientation.copy()
    turn = np.zeros_like(theta)
    robots = s.n_robots
    if robots:
        act = s.actions[:, :robots]
        swim = s.env_params[:, 0:1] * (act == 0)
        step[:, :robots, 0] += swim * np.cos(theta[:, :robots])
        step[:, :robots, 1] += swim * np.sin(theta[:, :robots])
        turn[:, :robots] = s.env_params[:, 1:2] * ((act == 1).astype(float) - (act == 2))
    size = np.linalg.norm(step, axis=-1)
    cap = s.cap_fraction * radius
    capped = size > cap
    step *= np.where(capped, cap / np.maximum(size, 1e-300), 1.0)[..., None]
    noise = reference_noise(s.seed, s.step, n, robots, s.rotate_passive)
    pos = pos + step + s.env_params[:, 2, None, None] * flow + s.params[..., 2:3] * noise[..., :2]
    rotate = np.zeros(n, dtype=bool)
    rotate[:robots] = True
    if s.rotate_passive:
        rotate[:] = True
    theta = np.where(rotate[None], theta + turn + s.params[..., 3] * noise[..., 2], theta)
    y_shift = np.floor(pos[..., 1] / s.height).astype(int)
    pos[..., 1] -= y_shift * s.height
    if s.periodic_x:
        pos[..., 0] -= np.floor(pos[..., 0] / s.width) * s.width
    pushed = np.zeros((n_envs, n), dtype=bool)
    if s.has_walls:
        distance = sample_grid_numpy(s.grid[..., 0], pos[..., 0], pos[..., 1], s.dx, False)
        normal = sample_normal_numpy(s.normal, pos[..., 0], pos[..., 1], s.dx, False)
        pushed = distance < s.pushback_fraction * radius
        out = np.where(pushed, s.pushback_fraction * radius - distance, 0.0)
        pos += out[..., None] * normal
        shift = np.floor(pos[..., 1] / s.height).astype(int)
        pos[..., 1] -= shift * s.height
        y_shift += shift
    return {"position": pos, "orientation": theta, "y_shift": y_shift, "capped": capped,
            "pushed": pushed}
