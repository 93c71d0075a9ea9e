"""Tethers of blockage particles to anchor points: engine steps against the NumPy reference,
the equipartition variance kT/k of a tethered particle, the force balance of a tether against a
drift, and a tether that breaks for good beyond its reach."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from test_particles_blockages import _blocked_engine

from taichi_capillary.particles import ParticleEngine, SystemConfig
from taichi_capillary.particles.forces import tether_force_numpy
from taichi_capillary.particles.reference import reference_inputs, reference_step

TETHERS = {"tether_stiffness_kt_per_um2": 20.0, "tether_reach_um": 0.3}


def test_tether_force_pulls_back_linearly_and_vanishes_beyond_the_reach() -> None:
    dx = np.array([0.1, -0.3, 0.0, 0.6, 0.2])
    dy = np.array([0.0, 0.4, -0.5, 0.0, 0.1])
    fx, fy, holds = tether_force_numpy(dx, dy, [True, True, True, True, False], 20.0, 0.5)
    np.testing.assert_allclose(fx, [-2.0, 6.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(fy, [0.0, -8.0, 10.0, 0.0, 0.0])
    assert holds.tolist() == [True, True, True, False, False]  # 0.6 > reach; one was broken


def test_engine_steps_with_tethers_match_the_numpy_reference(taichi_cpu) -> None:
    engine, geometry, flow = _blocked_engine(**TETHERS)
    engine.attach_tethers(torch.tensor([True, True, True, True, True, False]))
    blockages = engine.species_slices()["blockage"]
    anchor = engine.position_um.numpy().copy()
    tethered = np.zeros(anchor.shape[:2], dtype=bool)
    tethered[:, blockages] = [True] * 5 + [False]
    actions = torch.tensor([[0, 1], [2, 0]], dtype=torch.int32)
    for _ in range(40):
        inputs = reference_inputs(
            engine.config, geometry, flow, position_um=engine.position_um.numpy(),
            orientation_rad=engine.orientation_rad.numpy(), step=engine.step.numpy(),
            actions=actions.numpy(), seed=np.array([7, 2**35 + 1]), anchor_um=anchor,
            tethered=tethered)
        expected = reference_step(inputs)
        engine.advance(actions, 1)
        np.testing.assert_allclose(engine.position_um.numpy(), expected["position"], atol=2e-5)
        tethered = expected["tethered"]
        np.testing.assert_array_equal(engine.tethered_blockages().numpy(),
                                      tethered[:, blockages])
    broken = ~tethered[:, blockages][:, :5]
    assert broken.any() and not broken.all()  # the 0.3 um reach: some broke, some held
    # the tethers act: without them the same step differs visibly
    free, *_ = _blocked_engine(**TETHERS)
    held, *_ = _blocked_engine(**TETHERS)
    held.attach_tethers()
    held.position_um[:, blockages, 0] += 0.04  # stretched 0.04 um (within the reach)
    free.position_um[:, blockages, 0] += 0.04
    for engine in (held, free):
        engine.positions_changed()
        engine.advance(actions, 1)
    pull = (held.position_um - free.position_um)[:, blockages, 0].numpy()
    mobility_dt = reference_inputs(held.config, geometry, flow, position_um=anchor,
                                   orientation_rad=np.zeros(anchor.shape[:2]), step=[0, 0],
                                   actions=None).mobility_dt[0, -1]
    np.testing.assert_allclose(pull, -mobility_dt * 20.0 * 0.04, rtol=1e-3)


def _open_box_tether(n_envs: int, stiffness: float, reach: float, flow_scale: float,
                     ) -> tuple[ParticleEngine, float]:
    """One tethered blockage per env in a periodic open box with a uniform flow along x;
    returns the engine and the drift speed (µm/s) the flow gives it."""
    config = SystemConfig(n_robots=0, rbc_count=0, n_blockages=1,
                          tether_stiffness_kt_per_um2=stiffness, tether_reach_um=reach,
                          open_box_width_um=40.0, open_box_height_um=30.0)
    velocity = np.zeros((75, 100, 2), dtype=np.float32)
    velocity[..., 0] = 1.0
    flow = SimpleNamespace(velocity=velocity, dx_um=0.4)
    engine = ParticleEngine(config, None, flow, None, n_envs)
    engine.set_env_parameters(radius_um=1.0, speed_bl_per_s=5.0, flow_scale=flow_scale,
                              seed=torch.arange(n_envs) + 11)
    engine.set_blockage_start(np.array([[20.0, 15.0]]))
    engine.reset()
    engine.attach_tethers()
    return engine, flow_scale * 5.0 * 2.0 * 1.0


def _diffusion_um2_per_s(config: SystemConfig) -> float:
    inputs = reference_inputs(config, None, None, position_um=np.full((1, 1, 2), 5.0),
                              orientation_rad=np.zeros((1, 1)), step=[0], actions=None)
    return float(inputs.mobility_dt[0, 0] / config.dt_s)


def test_a_tethered_particle_fluctuates_with_the_equipartition_variance(taichi_cpu) -> None:
    stiffness = 20.0
    engine, _ = _open_box_tether(256, stiffness, 10.0, 0.0)
    relaxation_steps = 1.0 / (_diffusion_um2_per_s(engine.config) * stiffness
                              * engine.config.dt_s)
    engine.advance(None, int(5 * relaxation_steps))
    samples = []
    for _ in range(60):  # spaced by ~1.5 relaxation times: nearly independent
        engine.advance(None, int(1.5 * relaxation_steps))
        samples.append(engine.position_um[:, 0].numpy() - [20.0, 15.0])
    offsets = np.concatenate(samples)
    # <dx^2> = <dy^2> = kT / k (Euler-Maruyama adds k D dt / 2 ~ 0.4 %); 15,360 samples
    np.testing.assert_allclose(offsets.var(axis=0), 1.0 / stiffness, rtol=0.05)
    np.testing.assert_allclose(offsets.mean(axis=0), 0.0, atol=0.01)
    assert engine.tethered_blockages().all()


@pytest.mark.parametrize("holds", [True, False])
def test_a_tether_holds_a_drift_below_its_strength_and_breaks_for_good_above(taichi_cpu,
                                                                          holds) -> None:
    stiffness, reach = 20.0, 2.0
    # drift / (D k) = 0.5 um (held at a quarter of the reach) or 4 um (beyond it)
    config = SystemConfig(n_blockages=1, tether_stiffness_kt_per_um2=stiffness)
    wanted = (0.5 if holds else 4.0) * _diffusion_um2_per_s(config) * stiffness
    engine, drift = _open_box_tether(128, stiffness, reach, wanted / 10.0)
    engine.advance(None, 2500)  # 5 s: many relaxation times (1 / (D k) ~ 0.2 s)
    if holds:
        offsets = []
        for _ in range(40):  # 40 samples 0.4 s apart per env: sigma of the mean ~0.004 um
            engine.advance(None, 200)
            offsets.append(engine.position_um[:, 0, 0].numpy() - 20.0)
        assert engine.tethered_blockages().all()
        balance = drift / (_diffusion_um2_per_s(engine.config) * stiffness)
        np.testing.assert_allclose(np.mean(offsets), balance, rtol=0.05)  # 0.025 um
    else:
        assert not engine.tethered_blockages().any()
        before = engine.position_um[:, 0, 0].numpy().copy()
        engine.advance(None, 500)  # broken for good: it drifts freely with the flow now
        assert not engine.tethered_blockages().any()
        travelled = (engine.position_um[:, 0, 0].numpy() - before) % 40.0  # < 40 um in 1 s
        np.testing.assert_allclose(travelled.mean(), drift * 1.0, rtol=0.05)


def test_a_tether_across_the_periodic_seam_takes_the_minimum_image(taichi_cpu) -> None:
    config = SystemConfig(n_robots=0, rbc_count=0, n_blockages=1,
                          tether_stiffness_kt_per_um2=20.0, tether_reach_um=2.0,
                          open_box_width_um=40.0, open_box_height_um=30.0)
    # reach 2 um = 9 sigma of the thermal spread sqrt(kT / k) = 0.22 um (at 1 um, 4.5 sigma, a
    # tether broke in 11 of 50 seed sets); without the minimum image |dx| ~ 40 um breaks them all
    engine = ParticleEngine(config, None, None, None, 64)
    engine.set_env_parameters(seed=torch.arange(64) + 5)
    engine.set_blockage_start(np.array([[39.95, 29.95]]))  # at the corner of both seams
    engine.reset()
    engine.attach_tethers()
    engine.advance(None, 500)  # 1 s: half the particles cross each seam, held all the same
    assert engine.tethered_blockages().all()
    x = engine.position_um[:, 0, 0].numpy()
    assert (x < 1.0).any() and (x > 39.0).any()


def test_tethers_are_released_by_a_reset_and_checked_when_attached(taichi_cpu) -> None:
    engine, *_ = _blocked_engine(**TETHERS)
    with pytest.raises(ValueError, match="n_blockages"):
        engine.attach_tethers(torch.ones(5, dtype=torch.bool))
    with pytest.raises(ValueError, match="n_blockages"):
        engine.attach_tethers(torch.ones((3, 6), dtype=torch.bool))
    engine.attach_tethers()
    engine.reset(torch.tensor([1, 0]))
    assert engine.tethered_blockages().tolist() == [[False] * 6, [True] * 6]
    anchors = engine._anchor.clone()
    engine.position_um[1, -6:] += 0.1  # env 1 drifted: re-attaching env 0 must not move its anchors
    engine.attach_tethers(torch.tensor([True] * 5 + [False]), env_mask=torch.tensor([1, 0]))
    assert engine.tethered_blockages().tolist() == [[True] * 5 + [False], [True] * 6]
    np.testing.assert_array_equal(engine._anchor[1].numpy(), anchors[1].numpy())
    untethered, *_ = _blocked_engine()
    with pytest.raises(ValueError, match="tether_stiffness_kt_per_um2"):
        untethered.attach_tethers()
