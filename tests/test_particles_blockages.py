"""Blockage particles (Lennard-Jones bonds) and the engine's run-time inputs: the bond force
against -dV/dr of the NumPy potential, engine steps with bonded clusters against the NumPy
reference, positions / blockage starts / flow / chemical field replaced during a run."""

import numpy as np
import pytest
import torch
from test_particles_engine import _channel

from taichi_capillary.envs.chemotaxis import ChemotaxisConfig, ChemotaxisEnv
from taichi_capillary.particles import ParticleEngine, SystemConfig
from taichi_capillary.particles.forces import (
    bond_force_numpy,
    evaluate_bond_force,
    lj_potential_numpy,
    pair_force_numpy,
)
from taichi_capillary.particles.reference import reference_inputs, reference_step
from taichi_capillary.sampling import bilinear_periodic_y_numpy


class _Grid:
    """Minimal stand-in for FlowField / ChemicalField (the engine reads these attributes)."""

    def __init__(self, dx_um, velocity=None, concentration=None, sources_um=None):
        self.dx_um = dx_um
        self.velocity = velocity
        self.concentration = concentration
        if sources_um is not None:
            self.sources_um = sources_um


CLUSTER_UM = np.array([[6.4, 8.0], [8.8, 8.0], [7.6, 10.08], [5.2, 10.2], [9.9, 10.3],
                       [7.4, 12.9]])
"""Six blockage centres in the channel (x in 3.2 .. 12.8 µm): pairs at the LJ minimum (2.4 µm),
compressed (2.3 µm) and stretched into the attractive range (2.6 .. 3.4 µm)."""


def _blocked_engine(epsilon=76.94, **system):
    geometry, flow = _channel()
    config = SystemConfig(n_robots=2, rbc_count=4, n_blockages=6, bond_epsilon_kt=epsilon,
                          **system)
    engine = ParticleEngine(config, geometry, flow, None, 2)
    engine.set_env_parameters(seed=torch.tensor([7, 2**35 + 1]))
    engine.set_blockage_start(CLUSTER_UM)
    engine.reset()
    return engine, geometry, flow


def _reference(engine, geometry, flow, actions):
    inputs = reference_inputs(
        engine.config, geometry, flow, position_um=engine.position_um.numpy(),
        orientation_rad=engine.orientation_rad.numpy(), step=engine.step.numpy(),
        actions=actions.numpy(), seed=np.array([7, 2**35 + 1]))
    return reference_step(inputs)


def test_bond_force_is_minus_the_derivative_of_the_shifted_potential(taichi_cpu):
    contact = 2.4  # two blockages of 1.2 µm
    sigma = contact * 2.0 ** (-1.0 / 6.0)
    cutoff = 2.5 * sigma
    r = np.linspace(0.75 * sigma, cutoff - 1e-3, 400)
    step = 1e-6
    derivative = (lj_potential_numpy(r + step, contact, 2.5, 76.94)
                  - lj_potential_numpy(r - step, contact, 2.5, 76.94)) / (2 * step)
    fx, fy = bond_force_numpy(-r, 0.0 * r, contact, 2.5, 76.94)  # j on the -x side of i
    np.testing.assert_allclose(fx, -derivative, rtol=1e-6, atol=1e-6)  # F_i = -dV/dx_i
    np.testing.assert_array_equal(fy, 0.0)
    # repulsive inside the minimum 2^(1/6) sigma = contact, attractive beyond
    assert np.all(fx[r < contact - 1e-3] > 0) and np.all(fx[r > contact + 1e-3] < 0)
    # shifted: continuous and zero at the cutoff; nothing beyond it
    assert lj_potential_numpy(cutoff - 1e-9, contact, 2.5, 76.94) == pytest.approx(0, abs=1e-6)
    beyond = np.array([cutoff + 1e-4, cutoff + 1.0, 40.0])
    np.testing.assert_array_equal(bond_force_numpy(beyond, 0.0 * beyond, contact)[0], 0.0)
    np.testing.assert_array_equal(lj_potential_numpy(beyond, contact), 0.0)
    # the Taichi function equals its NumPy twin, cut-off included
    dx = np.concatenate([r * 0.6, beyond * 0.6]).astype(np.float32)
    dy = np.concatenate([r * 0.8, beyond * 0.8]).astype(np.float32)
    out = np.zeros((len(dx), 2), dtype=np.float32)
    evaluate_bond_force(dx, dy, contact, 2.5, 76.94, 0.7, out)
    ex, ey = bond_force_numpy(dx, dy, contact, 2.5, 76.94, 0.7)
    np.testing.assert_allclose(out[:, 0], ex, rtol=2e-5, atol=1e-4)
    np.testing.assert_allclose(out[:, 1], ey, rtol=2e-5, atol=1e-4)
    assert np.all(out[len(r):] == 0.0)
    # below the hold (0.7 sigma) the force stays at its value there; it equals WCA inside
    # the WCA range (same 4 eps [(s/r)^12 - (s/r)^6] core)
    deep, _ = bond_force_numpy([-0.3 * sigma, -0.7 * sigma], [0.0, 0.0], contact, 2.5, 1.0)
    assert deep[0] == pytest.approx(deep[1])
    inside = np.linspace(0.8, 1.1, 7) * sigma
    np.testing.assert_allclose(bond_force_numpy(inside, 0 * inside, contact, 2.5, 3.0)[0],
                               pair_force_numpy(inside, 0 * inside, contact, 3.0)[0], rtol=1e-12)


def test_engine_steps_with_a_bonded_cluster_match_the_numpy_reference(taichi_cpu):
    engine, geometry, flow = _blocked_engine()
    blockages = engine.species_slices()["blockage"]
    assert blockages == slice(6, 12)
    np.testing.assert_array_equal(engine.position_um[:, blockages].numpy(),
                                  np.broadcast_to(CLUSTER_UM, (2, 6, 2)))
    np.testing.assert_allclose(engine.radius_um[:, blockages].numpy(), 1.2)
    actions = torch.tensor([[0, 1], [2, 0]], dtype=torch.int32)
    for _ in range(5):
        expected = _reference(engine, geometry, flow, actions)
        engine.advance(actions, 1)
        np.testing.assert_allclose(engine.position_um.numpy(), expected["position"], atol=2e-5)
        np.testing.assert_allclose(engine.orientation_rad.numpy(), expected["orientation"],
                                   atol=2e-6)
    # the bonds are far stronger than the tolerance: without them the step differs visibly
    weak, geometry, flow = _blocked_engine(epsilon=0.0)
    weak.advance(actions, 1)
    strong, *_ = _blocked_engine()
    strong.advance(actions, 1)
    assert float((weak.position_um - strong.position_um)[:, blockages].abs().max()) > 1e-2


def test_bonded_cluster_holds_together_and_an_unbonded_one_spreads(taichi_cpu):
    hexagon = np.array([[0.0, 0.0]] + [[2.4 * np.cos(k * np.pi / 3), 2.4 * np.sin(k * np.pi / 3)]
                                       for k in range(6)]) + [20.0, 15.0]
    spreads = {}
    for epsilon in (76.94, 0.0):
        config = SystemConfig(n_robots=0, rbc_count=0, n_blockages=7, bond_epsilon_kt=epsilon,
                              open_box_width_um=40.0, open_box_height_um=30.0)
        engine = ParticleEngine(config, None, None, None, 3)
        engine.set_blockage_start(hexagon)
        engine.reset()
        engine.advance(None, 10000)  # 20 s
        pos = engine.position_unwrapped_um().numpy()
        gap = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
        spreads[epsilon] = gap.max(axis=(1, 2))
        if epsilon:
            # every bond of the hexagon stays near the minimum 2.4 µm, far below the cutoff
            centre_to_ring = gap[:, 0, 1:]
            assert np.all(centre_to_ring < 3.0) and np.all(centre_to_ring > 1.9)
    # bonded: the diameter stays 4.8 µm give or take; without the bond (eps = 0 leaves two
    # blockages no interaction at all) diffusion, sqrt(2 D t) = 2.9 µm per axis, spreads it
    assert np.all(spreads[76.94] < 5.6)
    assert np.all(spreads[0.0] > spreads[76.94].max() + 1.0)


def test_blockage_start_is_used_at_every_reset_and_the_others_avoid_it(taichi_cpu):
    engine, *_ = _blocked_engine()
    engine.advance(None, 200)
    moved = engine.position_um[:, 6:].clone()
    assert not np.allclose(moved.numpy(), CLUSTER_UM)
    engine.reset(torch.tensor([False, True]))
    np.testing.assert_array_equal(engine.position_um[0, 6:].numpy(), moved[0].numpy())
    np.testing.assert_array_equal(engine.position_um[1, 6:].numpy(), CLUSTER_UM)
    assert torch.equal(engine.y_unwrapped_um[1], engine.position_um[1, :, 1])
    pos = engine.position_um.numpy()
    radius = engine.radius_um.numpy()
    gap = np.linalg.norm(pos[:, :6, None] - pos[:, None, 6:], axis=-1)
    assert np.all(gap >= radius[:, :6, None] + radius[:, None, 6:] - 1e-9)
    engine.set_blockage_start(None)
    engine.reset()
    assert not np.allclose(engine.position_um[:, 6:].numpy(), CLUSTER_UM)
    with pytest.raises(ValueError, match=r"shape \[2, 6, 2\]"):
        engine.set_blockage_start(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="x positions must lie in"):
        engine.set_blockage_start(CLUSTER_UM + [40.0, 0.0])


def test_set_particle_positions_equals_writing_tensors_and_positions_changed(taichi_cpu):
    engines = [_blocked_engine()[0] for _ in range(2)]
    for engine in engines:
        engine.advance(None, 20)
    plug = np.array([[7.0, 15.0], [9.4, 15.0], [8.2, 17.08]])
    engines[0].set_particle_positions(1, [6, 7, 8], plug)
    by_hand = engines[1]
    by_hand.position_um[1, 6:9] = torch.from_numpy(plug)
    by_hand.y_unwrapped_um[1, 6:9] = torch.from_numpy(plug[:, 1])
    by_hand.image[1, 6:9] = 0
    by_hand.positions_changed()
    for engine in engines:
        np.testing.assert_array_equal(engine.position_um[1, 6:9].numpy(), plug)
    geometry, flow = _channel()
    actions = torch.tensor([[0, 0], [1, 0]], dtype=torch.int32)
    expected = _reference(engines[0], geometry, flow, actions)  # caches refreshed
    for engine in engines:
        engine.advance(actions, 1)
    np.testing.assert_allclose(engines[0].position_um.numpy(), expected["position"], atol=2e-5)
    engines[0].advance(actions, 50)
    engines[1].advance(actions, 50)
    assert torch.equal(engines[0].position_um, engines[1].position_um)
    # y wraps into the domain; out-of-range indices are refused
    engines[0].set_particle_positions([0, 1], [9], np.array([[8.0, 25.6 + 1.0]]))
    np.testing.assert_allclose(engines[0].position_um[:, 9].numpy(), [[8.0, 1.0]] * 2)
    with pytest.raises(ValueError, match="particle_indices"):
        engines[0].set_particle_positions(0, [12], np.zeros((1, 2)))


def test_set_flow_replaces_the_flow_the_particles_feel(taichi_cpu):
    still = _Grid(5.0, velocity=np.zeros((10, 12, 2), dtype=np.float32))
    config = SystemConfig(n_robots=1, rbc_count=2, n_blockages=2, temperature_k=0.0)
    engine = ParticleEngine(config, None, still, None, 2)
    engine.set_env_parameters(flow_scale=torch.tensor([0.1, 0.5]))
    engine.reset()
    flow_step = (engine.swim_speed_um_per_s * torch.tensor([0.1, 0.5]) * config.dt_s).numpy()
    for velocity in ((0.6, -0.8), (-2.0, 0.5)):
        field = np.zeros((10, 12, 2), dtype=np.float32)
        field[...] = velocity
        start = engine.position_unwrapped_um()
        engine.set_flow(torch.from_numpy(field))
        engine.advance(None, 3)  # the first step already feels the new flow
        drift = (engine.position_unwrapped_um() - start).numpy()
        drift[..., 0] -= 60.0 * np.round(drift[..., 0] / 60.0)
        for c in range(2):
            expected = np.broadcast_to(3 * flow_step[:, None] * velocity[c], (2, 5))
            np.testing.assert_allclose(drift[..., c], expected, atol=1e-6)
    with pytest.raises(ValueError, match=r"shape \[10, 12, 2\]"):
        engine.set_flow(np.zeros((12, 10, 2)))


def test_set_flow_in_a_channel_matches_the_reference_with_the_new_flow(taichi_cpu):
    engine, geometry, flow = _blocked_engine()
    engine.advance(None, 10)
    slower = _Grid(flow.dx_um, velocity=(0.3 * flow.velocity[..., ::-1]).copy())
    engine.set_flow(slower.velocity)
    actions = torch.tensor([[0, 0], [0, 0]], dtype=torch.int32)
    expected = _reference(engine, geometry, slower, actions)
    engine.advance(actions, 1)
    np.testing.assert_allclose(engine.position_um.numpy(), expected["position"], atol=2e-5)


def test_set_concentration_changes_what_the_engine_and_the_env_sense(taichi_cpu):
    geometry, flow = _channel()
    fine = 0.1
    ny, nx = geometry.ny * 4, geometry.nx * 4
    x = (np.arange(nx) + 0.5) * fine
    old = np.broadcast_to(3.0 * x + 1.0, (ny, nx)).astype(np.float32)
    new = np.broadcast_to(-2.0 * x + 60.0, (ny, nx)).astype(np.float32)
    field = _Grid(fine, concentration=old.copy(), sources_um=[[8.0, 20.0]])
    config = ChemotaxisConfig(n_robots=2, system={"rbc_count": 1, "n_blockages": 2})
    engine = ParticleEngine(SystemConfig(n_robots=2, rbc_count=1, n_blockages=2), geometry,
                            flow, field, 2)
    env = ChemotaxisEnv(engine, config, field)
    env.reset(seed=3)
    previous = env._concentration().clone()
    engine.set_concentration(torch.from_numpy(new))
    sensed = engine.robot_concentration()
    robot_x = engine.position_um[:, :2, 0]
    np.testing.assert_allclose(sensed.numpy(), (-2.0 * robot_x + 60.0).numpy(), rtol=1e-5)
    observation, *_ = env.step(torch.full((2, 2), 3, dtype=torch.int64))
    now = -2.0 * engine.position_um[:, :2, 0] + 60.0
    np.testing.assert_allclose(observation[..., 0].numpy(),
                               (100.0 * (now.float() - previous)).numpy(), rtol=1e-3, atol=2e-3)
    with pytest.raises(ValueError, match="concentration must have shape"):
        engine.set_concentration(np.zeros((3, 3)))


def test_concentration_sensed_by_the_advance_kernel_equals_a_fresh_sample(taichi_cpu):
    geometry, flow = _channel()
    fine = 0.1
    rng = np.random.default_rng(0)
    field = _Grid(fine, concentration=rng.random((geometry.ny * 4, geometry.nx * 4)).astype(
        np.float32))
    engine = ParticleEngine(SystemConfig(n_robots=3, rbc_count=4, n_blockages=2), geometry,
                            flow, field, 2)
    engine.reset()
    actions = torch.tensor([[0, 1, 0], [0, 0, 2]], dtype=torch.int32)
    for steps in (1, 7, 50):
        engine.advance(actions, steps)
        sensed = engine.robot_concentration()  # sampled at the end of the advance kernel
        engine.positions_changed()
        fresh = engine.robot_concentration()  # sampled by its own kernel
        assert torch.equal(sensed, fresh)
        np.testing.assert_allclose(  # and both are the bilinear twin at the robots
            fresh.numpy(), bilinear_periodic_y_numpy(
                field.concentration, engine.position_um[:, :3, 0].numpy(),
                engine.position_um[:, :3, 1].numpy(), fine), rtol=0, atol=2e-4)
        # (float32 positions in a random field of gradients up to ~100 per µm)
    # a replaced field is sampled anew, not taken from the last advance; the caller's array
    # (here the field's) is left alone
    original = field.concentration.copy()
    engine.advance(actions, 3)
    engine.set_concentration(2.0 * field.concentration)
    np.testing.assert_array_equal(field.concentration, original)
    expected = 2.0 * bilinear_periodic_y_numpy(field.concentration,
                                               engine.position_um[:, :3, 0].numpy(),
                                               engine.position_um[:, :3, 1].numpy(), fine)
    np.testing.assert_allclose(engine.robot_concentration().numpy(), expected, rtol=0,
                               atol=4e-4)
    assert not np.allclose(engine.robot_concentration().numpy(), expected / 2.0, atol=4e-4)
