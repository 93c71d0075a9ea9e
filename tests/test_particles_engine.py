"""ParticleEngine: steps against the NumPy reference (which takes only the state and the
configuration, nothing the engine computed), across neighbour-list rebuilds; exact limits,
determinism, API errors."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from taichi_capillary.config import ConfigError
from taichi_capillary.geometry import Geometry
from taichi_capillary.particles import ParticleEngine, SystemConfig
from taichi_capillary.particles.reference import reference_inputs, reference_step


class _Grid:
    """Minimal stand-in for FlowField / ChemicalField (the engine reads these attributes)."""

    def __init__(self, dx_um, velocity=None, concentration=None):
        self.dx_um = dx_um
        self.velocity = velocity
        self.concentration = concentration


def _channel(ny=64, nx=40, left=8, right=32, dx=0.4):
    mask = np.zeros((ny, nx), dtype=np.uint8)
    mask[:, left:right] = 1
    x = (np.arange(nx) + 0.5) * dx
    profile = np.clip((x - left * dx) * (right * dx - x), 0, None)
    profile /= profile[mask[0] == 1].mean()
    velocity = np.zeros((ny, nx, 2), dtype=np.float32)
    velocity[..., 1] = -profile
    velocity[..., 0] = 0.2 * profile
    return Geometry(mask, dx), _Grid(dx, velocity=velocity)


CROWDED_SETTINGS = {"radius_um": [0.5, 1.0, 1.4], "speed_bl_per_s": [5.0, 2.5, 1.0],
                    "flow_scale": [0.5, 0.1, 1.0], "seed": [3, 4, 2**40 + 5]}
"""Per-env robots of the crowded channel (also given to the reference, which reads no engine
parameters)."""


def _crowded_engine(taichi_cpu, device="cpu", **system):
    geometry, flow = _channel()
    config = SystemConfig(n_robots=3, rbc_count=9, **system)
    engine = ParticleEngine(config, geometry, flow, None, 3, device=device)
    engine.set_env_parameters(**{k: torch.tensor(v) for k, v in CROWDED_SETTINGS.items()})
    engine.reset()
    return engine


def _reference(engine, geometry, flow, actions, settings=None):
    """The reference step from the engine's state (positions, orientations, step counters)
    and the configuration: nothing else is read from the engine."""
    inputs = reference_inputs(
        engine.config, geometry, flow, position_um=engine.position_um.cpu().numpy(),
        orientation_rad=engine.orientation_rad.cpu().numpy(), step=engine.step.cpu().numpy(),
        actions=None if actions is None else np.asarray(actions.cpu()), **(settings or {}))
    return reference_step(inputs)


def _step_against_reference(engine, geometry, flow, actions, settings=None):
    """One ``advance(actions, 1)`` against the reference: positions to 2e-5 µm (the engine's
    forces and grids are float32), orientations to 2e-6 rad, the periodic images crossed, and
    the cap, push-back and sub-step counters (all particles and robots) step by exactly the
    particles the reference flags. Returns the reference's sub-steps M [E, N]."""
    expected = _reference(engine, geometry, flow, actions, settings)
    counters_before = {k: v.clone() for k, v in engine.counters.items()}
    image_before = engine.image.clone()
    engine.advance(actions, 1)
    np.testing.assert_allclose(engine.position_um.cpu().numpy(), expected["position"],
                               atol=2e-5)
    np.testing.assert_allclose(engine.orientation_rad.cpu().numpy(), expected["orientation"],
                               atol=2e-6)
    np.testing.assert_array_equal((engine.image - image_before).cpu().numpy(),
                                  expected["y_shift"])
    robots = engine.n_robots
    flagged = {"displacement_caps": expected["capped"], "wall_pushbacks": expected["pushed"],
               "substepped_steps": expected["substeps"] > 1}
    for name, flags in flagged.items():
        for counter, part in ((name, slice(None)), ("robot_" + name, slice(0, robots))):
            step = engine.counters[counter] - counters_before[counter]
            np.testing.assert_array_equal(step.cpu().numpy(), flags[:, part].sum(-1), counter)
    return expected["substeps"]


def test_reset_places_particles_without_overlap_inside_fluid_and_robots_in_upper_half(taichi_cpu):
    engine = _crowded_engine(taichi_cpu)
    pos = engine.position_um.numpy().astype(np.float64)
    radius = engine.radius_um.numpy()
    distance = engine.signed_distance_at(engine.position_um)
    assert np.all(distance >= radius - 1e-4)
    gap = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
    contact = radius[:, :, None] + radius[:, None, :]
    off_diagonal = ~np.eye(pos.shape[1], dtype=bool)
    assert np.all(gap[:, off_diagonal] >= contact[:, off_diagonal] - 1e-4)
    assert np.all(pos[:, :3, 1] >= 0.5 * engine.height_um)
    before = pos.copy()
    engine.reset(torch.tensor([False, True, False]))
    after = engine.position_um.numpy()
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])
    assert not np.array_equal(after[1], before[1])  # a new reset count gives a new start


def check_contacts_walls_flow_and_caps(device="cpu"):
    """Three plain steps (``max_substeps`` = 1) against the reference with particles packed
    into contact with each other and the walls (one behind the wall surface), so that pair
    forces, wall forces, the displacement cap and the push-back all act. Also run on CUDA
    (tests/test_cuda.py)."""
    engine = _crowded_engine(None, device=device, max_substeps=1)
    pos = engine.position_um
    placed = {(0, 0): [3.3, 5.0],  # 0.1 µm from the left wall surface (x = 3.2)
              (0, 1): [6.0, 5.0],
              (0, 2): [7.2, 5.4],  # overlaps particle 1
              (1, 3): [3.1, 12.0],  # behind the wall surface
              (2, 4): [6.4, 20.0],
              (2, 5): [6.4, 22.2],  # RBC-RBC overlap
              (2, 6): [6.4, 25.62],  # across the periodic seam from particle 7
              (2, 7): [6.6, 0.1]}
    for (env, particle), xy in placed.items():
        pos[env, particle] = torch.tensor(xy, dtype=pos.dtype, device=pos.device)
    engine.positions_changed()
    actions = torch.tensor([[0, 1, 2], [3, 0, 0], [2, 1, 0]], dtype=torch.int32)
    geometry, flow = _channel()
    for _ in range(3):
        _step_against_reference(engine, geometry, flow, actions, CROWDED_SETTINGS)
    assert int(engine.counters["displacement_caps"].sum()) > 0
    assert int(engine.counters["wall_pushbacks"].sum()) > 0


def check_substeps_match_reference(device="cpu"):
    """Five steps against the reference (which implements the sub-step rule on its own, from
    the configuration) with stiff contacts: the small fast robot (a = 0.5 µm, 5 bl/s) at the
    wall and pressed against an RBC, a particle behind the wall surface (expelled within the
    step by the held force over its sub-steps instead of pushed back), an RBC squeezed between
    two others, a robot of 1.4 µm in wall contact on the periodic seam (its sub-steps cross
    it). Every particle in contact sub-steps (M > 1) at some step, several up to
    ``max_substeps``. Also run on CUDA."""
    engine = _crowded_engine(None, device=device)
    pos = engine.position_um
    placed = {(0, 0): [3.62, 5.0],  # a = 0.5 µm: 0.42 µm from the wall surface (x = 3.2)
              (0, 3): [5.32, 5.0],  # an RBC pressed against it (1.70 µm apart, cutoff 2.0)
              (1, 3): [3.1, 12.0],  # behind the wall surface
              (1, 4): [8.0, 20.0], (1, 5): [8.0, 22.35], (1, 6): [8.0, 17.65],  # squeezed
              (2, 2): [4.4, 0.03],  # a = 1.4 µm, 1.2 µm from the wall, on the seam
              (2, 1): [12.7, 3.0]}  # a = 1.0 µm, 0.1 µm from the right wall (x = 12.8)
    for (env, particle), xy in placed.items():
        pos[env, particle] = torch.tensor(xy, dtype=pos.dtype, device=pos.device)
    engine.positions_changed()
    actions = torch.tensor([[0, 0, 2], [3, 0, 0], [2, 0, 0]], dtype=torch.int32)
    geometry, flow = _channel()
    substeps = np.stack([_step_against_reference(engine, geometry, flow, actions,
                                                 CROWDED_SETTINGS) for _ in range(5)])
    most = substeps.max(axis=0)
    for env, particle in placed:
        assert most[env, particle] > 1, (env, particle, most)
    assert most.max() == engine.config.max_substeps
    assert int(engine.counters["robot_substepped_steps"].sum()) > 0


def check_steps_across_neighbour_list_rebuilds(skin_um, device="cpu"):
    """400 steps of the crowded channel, each against the all-pairs reference: the Verlet
    lists are rebuilt by the skin/2 rule many times (the small skin rebuilds every few steps,
    so a pair that comes into range unlisted between builds would show) while particles are
    in contact. Also run on CUDA (tests/test_cuda.py)."""
    engine = _crowded_engine(None, device=device, neighbour_skin_um=skin_um)
    geometry, flow = _channel()
    generator = torch.Generator().manual_seed(5)
    builds = engine.counters["neighbour_list_builds"].clone()
    steps_in_contact = 0
    for step in range(400):
        if step % 25 == 0:
            actions = torch.randint(0, 4, (3, 3), generator=generator, dtype=torch.int32)
        _step_against_reference(engine, geometry, flow, actions, CROWDED_SETTINGS)
        pos = engine.position_um.cpu().numpy()
        radius = engine.radius_um.cpu().numpy()
        gap = pos[:, None] - pos[:, :, None]
        gap[..., 1] -= engine.height_um * np.round(gap[..., 1] / engine.height_um)
        distance = np.linalg.norm(gap, axis=-1) + np.eye(pos.shape[1]) * 1e9
        steps_in_contact += int((distance < radius[:, :, None] + radius[:, None, :]).any())
    builds = engine.counters["neighbour_list_builds"] - builds
    # the first build follows the reset; the rule rebuilt the lists after it in every env
    assert int(builds.min()) >= (3 if skin_um == 2.0 else 50), builds
    assert steps_in_contact >= 200


def check_open_box_with_passive_rotation(device="cpu"):
    """Three steps against the reference in the open box (periodic in x and y), two robots in
    contact across the x seam, RBC orientations integrated. Also run on CUDA."""
    config = SystemConfig(n_robots=4, rbc_count=5, rbc_rotational_diffusion=True,
                          open_box_width_um=12.0, open_box_height_um=10.0)
    engine = ParticleEngine(config, None, None, None, 2, device=device)
    engine.reset()
    options = {"dtype": engine.position_um.dtype, "device": engine.position_um.device}
    engine.position_um[0, 0] = torch.tensor([0.2, 5.0], **options)
    engine.position_um[0, 1] = torch.tensor([11.5, 5.3], **options)  # in contact across x
    engine.positions_changed()
    actions = torch.tensor([[0, 0, 1, 3], [2, 0, 0, 0]], dtype=torch.int32)
    for _ in range(3):
        _step_against_reference(engine, None, None, actions)


def test_one_step_matches_numpy_reference_with_contacts_walls_flow_and_caps(taichi_cpu):
    check_contacts_walls_flow_and_caps()


@pytest.mark.parametrize("skin_um", [2.0, 0.3])
def test_steps_match_numpy_reference_across_neighbour_list_rebuilds(taichi_cpu, skin_um):
    check_steps_across_neighbour_list_rebuilds(skin_um)


def test_one_step_matches_numpy_reference_in_open_box_with_passive_rotation(taichi_cpu):
    check_open_box_with_passive_rotation()


def test_substepped_steps_match_the_numpy_reference(taichi_cpu):
    check_substeps_match_reference()


def test_zero_temperature_swimming_drifts_by_force_over_friction_times_time(taichi_cpu):
    config = SystemConfig(n_robots=3, rbc_count=0, temperature_k=0.0)
    engine = ParticleEngine(config, None, None, None, 2)
    engine.set_env_parameters(radius_um=torch.tensor([1.0, 2.0]),
                              speed_bl_per_s=torch.tensor([2.5, 1.0]))
    engine.reset()
    start = engine.position_um.clone().double()
    start[..., 1] = engine.y_unwrapped_um
    theta = engine.orientation_rad.clone().double()
    actions = torch.zeros((2, 3), dtype=torch.int32)
    actions[:, 2] = 3  # idle: must not move at all
    engine.advance(actions, 500)
    end = engine.position_unwrapped_um()
    speed = torch.tensor([5.0, 4.0], dtype=torch.float64)  # v = F / gamma_t = n 2a
    time_s = 500 * config.dt_s
    drift = end - start
    dx = drift[..., 0] - engine.width_um * torch.round(drift[..., 0] / engine.width_um)
    for k in range(2):
        expected_x = speed[:, None] * time_s * torch.cos(theta[:, k : k + 1])
        expected_y = speed[:, None] * time_s * torch.sin(theta[:, k : k + 1])
        np.testing.assert_allclose(dx[:, k : k + 1], expected_x, atol=2e-4)
        np.testing.assert_allclose(drift[:, k : k + 1, 1], expected_y, atol=2e-4)
    assert torch.all(drift[:, 2] == 0)
    assert torch.all(engine.orientation_rad.double() == theta)


def test_zero_temperature_rotation_turns_at_rotation_rate(taichi_cpu):
    config = SystemConfig(n_robots=3, rbc_count=0, temperature_k=0.0)
    engine = ParticleEngine(config, None, None, None, 1)
    engine.reset()
    theta = engine.orientation_rad.clone().double()
    engine.advance(torch.tensor([[1, 2, 3]]), 250)
    turned = engine.orientation_rad.double() - theta
    expected = 10.472 * 250 * config.dt_s
    np.testing.assert_allclose(turned[0].numpy(), [expected, -expected, 0.0], atol=2e-5)


def test_uniform_flow_displaces_every_particle_by_u_times_t(taichi_cpu):
    velocity = np.zeros((10, 12, 2), dtype=np.float32)
    velocity[..., 0] = 0.6
    velocity[..., 1] = -0.8
    flow = _Grid(5.0, velocity=velocity)
    config = SystemConfig(n_robots=2, rbc_count=3, temperature_k=0.0)
    engine = ParticleEngine(config, None, flow, None, 2)
    engine.set_env_parameters(flow_scale=torch.tensor([0.1, 0.5]))
    engine.reset()
    assert (engine.width_um, engine.height_um) == (60.0, 50.0)
    start = engine.position_unwrapped_um()
    engine.advance(torch.full((2, 2), 3), 1000)
    drift = engine.position_unwrapped_um() - start
    dx = drift[..., 0] - 60.0 * torch.round(drift[..., 0] / 60.0)
    mean_speed = engine.swim_speed_um_per_s * torch.tensor([0.1, 0.5], dtype=torch.float64)
    time_s = 1000 * config.dt_s
    np.testing.assert_allclose(dx, (0.6 * mean_speed * time_s)[:, None].expand(-1, 5), atol=2e-4)
    np.testing.assert_allclose(drift[..., 1], (-0.8 * mean_speed * time_s)[:, None].expand(-1, 5),
                               atol=2e-4)


def test_split_advances_are_bit_identical_to_one_advance(taichi_cpu):
    engines = []
    for _ in range(2):
        engine = _crowded_engine(taichi_cpu)
        engines.append(engine)
    actions = torch.tensor([[0, 0, 1], [0, 2, 0], [0, 0, 0]], dtype=torch.int32)
    engines[0].advance(actions, 120)
    for chunk in (1, 49, 50, 20):
        engines[1].advance(actions, chunk)
    for name in ("position_um", "orientation_rad", "y_unwrapped_um"):
        assert torch.equal(getattr(engines[0], name), getattr(engines[1], name)), name


def test_restored_state_dict_continues_bit_for_bit(taichi_cpu):
    engine = _crowded_engine(taichi_cpu)
    actions = torch.tensor([[0, 0, 1], [0, 2, 0], [0, 0, 0]], dtype=torch.int32)
    engine.advance(actions, 30)
    saved = engine.state_dict()
    engine.advance(actions, 70)
    expected = engine.position_um.clone()
    other = _crowded_engine(taichi_cpu)
    other.advance(actions, 5)  # some unrelated history, then the restore
    other.load_state_dict(saved)
    other.advance(actions, 70)
    assert torch.equal(other.position_um, expected)
    assert torch.equal(other.step, engine.step)


def test_env_result_depends_only_on_its_seed(taichi_cpu):
    geometry, flow = _channel()
    config = SystemConfig(n_robots=2, rbc_count=6)
    small = ParticleEngine(config, geometry, flow, None, 2)
    large = ParticleEngine(config, geometry, flow, None, 4)
    small.set_env_parameters(seed=torch.tensor([10, 11]))
    large.set_env_parameters(seed=torch.tensor([10, 11, 10, 12]))
    for engine in (small, large):
        engine.reset()
        engine.advance(None, 100)
    assert torch.equal(small.position_um, large.position_um[:2])  # batch size does not matter
    assert torch.equal(large.position_um[0], large.position_um[2])  # nor the env's index
    assert not torch.equal(large.position_um[1], large.position_um[3])  # the seed matters


_THREAD_SCRIPT = textwrap.dedent("""
    import sys, numpy as np, torch
    from taichi_capillary.runtime import init_taichi
    init_taichi("cpu", threads=int(sys.argv[1]))
    from taichi_capillary.particles import ParticleEngine, SystemConfig
    config = SystemConfig(n_robots=4, rbc_count=40, open_box_width_um=40.0,
                          open_box_height_um=30.0)
    engine = ParticleEngine(config, None, None, None, 7)
    engine.reset()
    actions = torch.tensor([[0, 1, 2, 3]] * 7, dtype=torch.int32)
    engine.advance(actions, 300)
    np.save(sys.argv[2], engine.position_um.numpy())
""")


def test_trajectories_are_bit_identical_with_one_and_two_threads(tmp_path):
    outputs = []
    for threads in (1, 2):
        path = tmp_path / f"threads{threads}.npy"
        subprocess.run([sys.executable, "-c", _THREAD_SCRIPT, str(threads), str(path)],
                       check=True, capture_output=True, timeout=300)
        outputs.append(np.load(path))
    np.testing.assert_array_equal(outputs[0], outputs[1])
    assert np.isfinite(outputs[0]).all() and outputs[0].std() > 1.0


def test_robot_concentration_samples_the_field_bilinearly(taichi_cpu):
    geometry, flow = _channel()
    fine = 0.1
    ny, nx = geometry.ny * 4, geometry.nx * 4
    x = (np.arange(nx) + 0.5) * fine
    field = _Grid(fine, concentration=np.broadcast_to(3.0 * x + 1.0, (ny, nx)).copy())
    engine = ParticleEngine(SystemConfig(n_robots=3, rbc_count=2), geometry, flow, field, 2)
    engine.reset()
    values = engine.robot_concentration()
    assert values.shape == (2, 3)
    expected = 3.0 * engine.position_um[:, :3, 0] + 1.0
    np.testing.assert_allclose(values.numpy(), expected.numpy(), rtol=1e-5)


def test_default_rbc_count_fills_fifteen_percent_of_the_lumen(taichi_cpu):
    geometry, flow = _channel()
    engine = ParticleEngine(SystemConfig(n_robots=1), geometry, flow, None, 1)
    lumen = float(geometry.mask.sum()) * geometry.dx_um**2
    assert engine.lumen_area_um2 == pytest.approx(lumen)
    assert engine.n_rbc == round(0.15 * lumen / (np.pi * 1.5**2))
    assert engine.n_rbc * np.pi * 1.5**2 / lumen == pytest.approx(0.15, abs=0.01)


def test_bad_inputs_fail_with_messages_that_say_what_to_fix(taichi_cpu):
    geometry, flow = _channel()
    with pytest.raises(ValueError, match="does not match the geometry"):
        ParticleEngine(SystemConfig(), geometry, _Grid(0.4, np.zeros((3, 3, 2))), None, 1)
    engine = ParticleEngine(SystemConfig(n_robots=2, rbc_count=1), geometry, flow, None, 2)
    with pytest.raises(ValueError, match=r"actions must have shape \[2, 2\]"):
        engine.advance(torch.zeros(3, dtype=torch.int32), 1)
    with pytest.raises(ValueError, match="one value per env"):
        engine.set_env_parameters(radius_um=torch.ones(3))
    with pytest.raises(ValueError, match="without a chemical field"):
        engine.robot_concentration()
    crowded = ParticleEngine(SystemConfig(n_robots=2, rbc_count=400, placement_attempts=200),
                             geometry, flow, None, 1)
    with pytest.raises(ValueError, match="could not place"):
        crowded.reset()
    with pytest.raises(ConfigError, match="unknown key"):
        from taichi_capillary.config import from_mapping

        from_mapping(SystemConfig, {"n_robot": 3})
    with pytest.raises(ConfigError, match="dt_s must be positive"):
        SystemConfig(dt_s=0.0)
