"""Statistical physics of the engine against closed forms (docs/model.md#particles), and wall
safety.

The first two checks use 3 % bands (standard errors 0.4-0.7 %). The diffusion-coefficient check
estimates D_t and D_r themselves (D_r = -ln<cos dtheta> / t at D_r t = 1, where a band on
<cos dtheta> is a band on D_r, not on a number close to 1) from independent environments, with
a band of three standard errors of the sample (0.8-1.2 %), so a 3 % error in either fails.
"""

import numpy as np
import pytest
import torch

from taichi_capillary.analytic import brownian
from taichi_capillary.geometry import Geometry
from taichi_capillary.particles import ParticleEngine, SystemConfig


def _displacement(engine, start):
    """Displacements [E, N, 2] since ``start`` (x by minimum image, y unwrapped)."""
    now = engine.position_unwrapped_um()
    delta = now - start
    delta[..., 0] -= engine.width_um * torch.round(delta[..., 0] / engine.width_um)
    return delta


def test_free_diffusion_msd_and_orientation_correlation_match_closed_forms(taichi_cpu):
    # idle robots (a = 1 µm) and passive RBCs (a = 1.5 µm), no walls, no flow, no interactions
    config = SystemConfig(n_robots=100, rbc_count=100, wca_epsilon_kt=0.0)
    engine = ParticleEngine(config, None, None, None, 200)  # 20,000 robots and 20,000 RBCs
    engine.set_env_parameters(radius_um=torch.full((200,), 1.0), speed_bl_per_s=0.0)
    engine.reset()
    start = engine.position_unwrapped_um()
    theta0 = engine.orientation_rad.clone()
    robots = slice(0, 100)
    rbcs = slice(100, 200)
    d_robot = brownian.translational_diffusion_um2_per_s(1.0)
    d_rbc = brownian.translational_diffusion_um2_per_s(1.5)
    dr_robot = brownian.rotational_diffusion_per_s(1.0)
    assert engine.translational_diffusion_um2_per_s[0, 0] == pytest.approx(d_robot)
    elapsed = 0
    for steps in (250, 250, 500):
        engine.advance(None, steps)
        elapsed += steps
        t = elapsed * config.dt_s
        squared = (_displacement(engine, start) ** 2).sum(-1)
        for part, diffusion in ((robots, d_robot), (rbcs, d_rbc)):
            msd = float(squared[:, part].mean())
            assert msd == pytest.approx(float(brownian.free_msd_um2(t, diffusion)), rel=0.03)
        correlation = float(torch.cos(engine.orientation_rad[:, robots] - theta0[:, robots]).mean())
        assert correlation == pytest.approx(float(brownian.orientation_correlation(t, dr_robot)),
                                            rel=0.03)
    # passive orientations are inert (not integrated by default)
    assert torch.equal(engine.orientation_rad[:, rbcs], theta0[:, rbcs])


def _estimate_with_standard_error(per_env: np.ndarray) -> tuple[float, float]:
    """Mean over independent environments and its standard error."""
    return float(per_env.mean()), float(per_env.std(ddof=1) / np.sqrt(len(per_env)))


def test_diffusion_coefficients_estimated_from_trajectories_match_stokes_einstein(taichi_cpu):
    # Idle robots of a = 0.5 µm (D_r = 1.53 /s) and passive RBCs of 1.5 µm, free (no walls, no
    # flow, no interactions); 1,200 environments with their own seeds, 150 robots and 50 RBCs
    # each: 180,000 robot and 60,000 RBC samples at t = 0.66 s (D_r t = 1.01). The standard
    # errors are about 0.4 % (D_r), 0.25 % (D_t robots) and 0.4 % (D_t RBCs).
    temperature, viscosity = 310.15, 0.89e-3
    config = SystemConfig(n_robots=150, rbc_count=50, wca_epsilon_kt=0.0, rbc_radius_um=1.5,
                          temperature_k=temperature, viscosity_pa_s=viscosity, dt_s=0.002)
    n_envs = 1200
    engine = ParticleEngine(config, None, None, None, n_envs)
    engine.set_env_parameters(radius_um=torch.full((n_envs,), 0.5), speed_bl_per_s=0.0)
    engine.reset()
    start = engine.position_unwrapped_um()
    theta0 = engine.orientation_rad.clone()
    engine.advance(None, 330)
    t = 330 * config.dt_s
    squared = (_displacement(engine, start) ** 2).sum(-1).numpy()
    cosine = torch.cos(engine.orientation_rad[:, :150] - theta0[:, :150]).numpy()
    # D_r = -ln<cos dtheta> / t; standard error by the delta method from the env means
    mean_cos, se_cos = _estimate_with_standard_error(cosine.mean(axis=1))
    estimates = {"D_r robots": (-np.log(mean_cos) / t, se_cos / (mean_cos * t),
                                brownian.rotational_diffusion_per_s(0.5, viscosity_pa_s=viscosity,
                                                                    temperature_k=temperature))}
    for name, part, radius in (("D_t robots", slice(0, 150), 0.5),
                               ("D_t RBCs", slice(150, 200), 1.5)):
        msd, se_msd = _estimate_with_standard_error(squared[:, part].mean(axis=1))
        estimates[name] = (msd / (4 * t), se_msd / (4 * t),
                           brownian.translational_diffusion_um2_per_s(
                               radius, viscosity_pa_s=viscosity, temperature_k=temperature))
    for name, (estimate, standard_error, expected) in estimates.items():
        # the band must be narrow enough to catch a 3 % error (e.g. 300 K for 310.15 K) ...
        assert 3 * standard_error < 0.02 * expected, (name, standard_error / expected)
        # ... and the estimate within it
        assert abs(estimate - expected) < 3 * standard_error, (
            f"{name}: {estimate:.5g} vs {expected:.5g} (SE {standard_error:.2g}, "
            f"{(estimate / expected - 1) * 100:+.2f} %)")


def test_active_brownian_msd_matches_closed_form(taichi_cpu):
    config = SystemConfig(n_robots=200, rbc_count=0, wca_epsilon_kt=0.0)
    n_envs = 100
    engine = ParticleEngine(config, None, None, None, n_envs)
    engine.set_env_parameters(radius_um=torch.full((n_envs,), 1.0), speed_bl_per_s=2.5)
    engine.reset()
    start = engine.position_unwrapped_um()
    actions = torch.zeros((n_envs, 200), dtype=torch.int32)
    d_t = brownian.translational_diffusion_um2_per_s(1.0)
    d_r = brownian.rotational_diffusion_per_s(1.0)
    elapsed = 0
    for steps in (100, 400, 500):
        engine.advance(actions, steps)
        elapsed += steps
        t = elapsed * config.dt_s
        msd = float((_displacement(engine, start) ** 2).sum(-1).mean())
        expected = float(brownian.active_brownian_msd_um2(t, d_t, d_r, 5.0))
        assert msd == pytest.approx(expected, rel=0.03)
    # at the last time, losing the rotational decorrelation (v^2 t^2 + 4 D_t t) would be 10 %
    # off, so the 3 % check above can tell the two apart
    assert abs(25.0 * t * t + 4 * d_t * t - expected) > 0.09 * expected


def test_no_particle_centre_enters_a_wall_in_a_long_run_of_small_fast_robots(default_flow):
    geometry = Geometry(default_flow.mask.astype(np.uint8), float(default_flow.dx_um))
    config = SystemConfig(n_robots=10)  # RBCs at 15 % of the lumen
    n_envs = 8
    engine = ParticleEngine(config, geometry, default_flow, None, n_envs)
    engine.set_env_parameters(radius_um=torch.full((n_envs,), 0.5), speed_bl_per_s=5.0,
                              flow_scale=0.1, seed=torch.arange(100, 100 + n_envs))
    engine.reset()
    generator = torch.Generator().manual_seed(0)
    lowest = np.inf
    for _ in range(200):  # 10,000 steps = 20 s, new random actions every 50 steps
        actions = torch.randint(0, 4, (n_envs, 10), generator=generator, dtype=torch.int32)
        engine.advance(actions, 50)
        distance = engine.signed_distance_at(engine.position_um)
        lowest = min(lowest, float((distance / engine.radius_um.numpy()).min()))
        assert np.all(distance > 0), "a particle centre is inside a wall"
    counters = {name: int(value.sum()) for name, value in engine.counters.items()}
    particle_steps = n_envs * engine.n_particles * 10_000
    # The WCA wall force, not the push-back (at 0.3 a), holds the particles off: at 0.5 a the
    # wall energy is ~4,000 kT, and the swimming robots balance their swim force near 0.95 a.
    # Measured: 0.80 at these samples, 0.78 over every step of this run, where the robots'
    # wall contacts are sub-stepped (with plain 2 ms steps, max_substeps = 1: 0.66 and 0.57,
    # one Brownian kick of the 0.5 µm robots being 0.09 a per standard deviation).
    assert lowest > 0.7, f"lowest d/a = {lowest:.3f}; counters = {counters}"
    assert counters["wall_pushbacks"] <= 1e-5 * particle_steps
    assert counters["neighbour_list_overflows"] == 0
    assert np.isfinite(engine.position_um.numpy()).all()


@pytest.mark.slow
def test_no_particle_enters_a_wall_in_a_very_long_run(default_flow):
    geometry = Geometry(default_flow.mask.astype(np.uint8), float(default_flow.dx_um))
    n_envs = 16
    engine = ParticleEngine(SystemConfig(n_robots=10), geometry, default_flow, None, n_envs)
    engine.set_env_parameters(radius_um=torch.linspace(0.5, 3.0, n_envs), speed_bl_per_s=5.0)
    engine.reset()
    generator = torch.Generator().manual_seed(1)
    for _ in range(4000):  # 200,000 steps = 400 s
        actions = torch.randint(0, 4, (n_envs, 10), generator=generator, dtype=torch.int32)
        engine.advance(actions, 50)
        assert np.all(engine.signed_distance_at(engine.position_um) > 0)
    pushbacks = int(engine.counters["wall_pushbacks"].sum())
    assert pushbacks <= 1e-5 * n_envs * engine.n_particles * 200_000
