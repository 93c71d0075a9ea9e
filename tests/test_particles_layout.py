"""The particle-parallel layout (``particles/parallel.py``, one thread per particle, for GPUs)
gives the trajectories of the environment layout (one thread per env) for a seed: both run on
the CPU backend, 300 steps in calls of seven different lengths (odd and even, shorter and
longer than one launch's unrolled steps), with random actions per call.

Without fast math (a subprocess) every state array is bit-identical after every call:
positions, orientations, images, y unwrapped, counters (caps, push-backs, list builds,
sub-steps), the sensed concentration, and the caches that carry over between calls (Verlet
lists, reference positions, wall force, flow and wall distance at the particles); on the
default bed with walls and flow, in a channel with bonded blockages, and in the wall-free
periodic box with rotating RBCs; and a run that switches layouts between calls (through
``state_dict``) continues bit for bit.

With Taichi's default fast math the compiler lowers the same expressions differently in the
two kernels (the environment layout's sampling loop is vectorised), so the bilinear flow
differs in the last float32 bit: the in-process check bounds positions at 1e-5 µm (measured
on the default bed with this file's frequent push-backs: 2.5e-7 µm after 300 steps, 3.2e-6
µm after 101 steps, where an RBC at 0.955 a from a wall, near the push-back threshold of
0.9 a, had been pushed back a step earlier in one layout than in the other; the gap closed
again) and requires orientations, images and counters to be equal; so does the particle
layout with CUDA's unroll (steps per launch). The particle layout itself is bit-identical with
one and two threads.
"""

from __future__ import annotations

import functools
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from test_particles_engine import _channel

from taichi_capillary.config import ConfigError
from taichi_capillary.geometry import Geometry
from taichi_capillary.particles import ParticleConfig, ParticleEngine, SystemConfig
from taichi_capillary.particles.parallel import (
    STEPS_PER_LAUNCH_CUDA,
    default_steps_per_launch,
    resolve_layout,
)

CALLS = (1, 7, 30, 13, 50, 99, 100)
"""Steps per ``advance`` call: 300 in all."""

BED_SYSTEM = {"displacement_cap_fraction": 0.005, "wall_pushback_fraction": 0.9}
"""The training system on the default bed, with a cap below the robots' swim step (so caps
are counted) and a push-back threshold that the RBCs near walls cross now and then."""

CLUSTER_UM = np.array([[6.4, 8.0], [8.8, 8.0], [7.6, 10.08], [5.2, 10.2], [9.9, 10.3],
                       [7.4, 12.9]])
"""Blockage centres in the channel (pairs at, inside and beyond the bond minimum)."""

STATE = ("position_um", "orientation_rad", "image", "y_unwrapped_um", "step", "_counters",
         "_neighbours", "_neighbour_count", "_reference", "_lookup", "_wall_distance",
         "_cache_valid", "_anchor", "_tethered")
"""Engine state compared after every call (the public state and the caches)."""


def _field_for(geometry) -> SimpleNamespace:
    """A rough chemical field on the flow grid (random values: any position error shows)."""
    values = np.random.default_rng(1).random(geometry.mask.shape).astype(np.float32)
    return SimpleNamespace(concentration=values, dx_um=geometry.dx_um)


def scenario(name: str, bed: dict | None = None):
    """(geometry, flow, field, system, n_envs, blockage start) of a named case."""
    if name == "bed":
        geometry = Geometry(bed["mask"], float(bed["dx_um"]))
        flow = SimpleNamespace(velocity=bed["velocity"], dx_um=float(bed["dx_um"]))
        # 8 envs x 138 particles: more than the 512 iterations Taichi's CPU backend gives one
        # thread, so the particle layout's loops really run on two threads
        return geometry, flow, _field_for(geometry), BED_SYSTEM, 8, None
    if name == "small robots":  # 0.5 µm robots at 5 bl/s among RBCs: stiff contacts sub-step
        geometry, flow = _channel()
        system = {"n_robots": 3, "rbc_count": 9,
                  "robot": ParticleConfig(radius_um=0.5, speed_bl_per_s=5.0)}
        return geometry, flow, None, system, 3, None
    if name in ("blocked", "tethered"):
        geometry, flow = _channel()
        system = {"n_robots": 3, "rbc_count": 6, "n_blockages": 6,
                  "displacement_cap_fraction": 0.05, "wall_pushback_fraction": 0.9}
        if name == "tethered":  # a short reach: some tethers break during the run
            system.update(tether_stiffness_kt_per_um2=20.0, tether_reach_um=0.6)
        return geometry, flow, None, system, 2, CLUSTER_UM
    if name in ("open box", "overflow"):
        system = {"n_robots": 4, "rbc_count": 20, "open_box_width_um": 30.0,
                  "open_box_height_um": 25.0, "rbc_rotational_diffusion": True,
                  "displacement_cap_fraction": 0.005}
        if name == "overflow":  # lists of 2: most particles overflow and scan all partners
            system["neighbour_capacity"] = 2
        return None, None, None, system, 3, None
    raise ValueError(name)


def make_engine(name: str, layout: str, bed: dict | None = None, device: str = "cpu"
                ) -> ParticleEngine:
    geometry, flow, field, system, n_envs, start = scenario(name, bed)
    engine = ParticleEngine(SystemConfig(**system), geometry, flow, field, n_envs,
                            device=device, layout=layout)
    engine.set_env_parameters(seed=torch.arange(n_envs) * 7919 + 3)
    if start is not None:
        engine.set_blockage_start(start)
    engine.reset()
    if engine.config.tether_stiffness_kt_per_um2 > 0:
        engine.attach_tethers()
    return engine


def run(name: str, layout: str, bed: dict | None = None, switch_after: int | None = None,
        calls: tuple[int, ...] = CALLS, device: str = "cpu",
        steps_per_launch: int | None = None) -> dict[str, np.ndarray]:
    """The state after each call of ``calls`` (arrays stacked over the calls). With
    ``switch_after`` k, the first k calls run under ``layout`` and the rest under the other
    layout, the state carried over by ``state_dict``. Before the sixth call the caches are
    invalidated (``positions_changed``). ``steps_per_launch``: the particle layout's unroll
    instead of the arch's default."""
    engine = make_engine(name, layout, bed, device)
    if steps_per_launch is not None:
        engine._parallel.steps_per_launch = steps_per_launch
    sensing = scenario(name, bed)[2] is not None
    generator = torch.Generator().manual_seed(0)
    records: dict[str, list[np.ndarray]] = {key: [] for key in STATE + ("sensed",)}
    for k, n_steps in enumerate(calls):
        if k == switch_after:
            other = "particle" if layout == "environment" else "environment"
            state = engine.state_dict()
            engine = make_engine(name, other, bed, device)
            engine.load_state_dict(state)
        if k == 5:
            engine.positions_changed()  # the lookups are refreshed and the lists rebuilt
        actions = torch.randint(0, 4, (engine.n_envs, engine.n_robots), generator=generator)
        engine.advance(actions.to(device), n_steps)
        for key in STATE:
            records[key].append(getattr(engine, key).cpu().numpy().copy())
        records["sensed"].append(engine.robot_concentration().cpu().numpy() if sensing
                                 else np.zeros(1))
    return {key: np.stack(values) for key, values in records.items()}


def _bed_arrays(default_flow) -> dict[str, np.ndarray]:
    return {"mask": default_flow.mask.astype(np.uint8), "velocity": default_flow.velocity,
            "dx_um": np.float64(default_flow.dx_um)}


def _check_exercised(result: dict[str, np.ndarray], pushbacks: bool = True,
                     substeps: bool = False) -> None:
    """List builds happened, and caps and push-backs, or (``substeps``) sub-steps (where
    the contacts are resolved, nothing is capped), where asked."""
    counters = result["_counters"][-1].sum(0)
    assert counters[2] > 2 * result["_counters"].shape[1], counters
    assert substeps or counters[0] > 0, counters
    if pushbacks:
        assert counters[1] > 0, counters
    if substeps:
        assert counters[6] > 0 and counters[7] > 0, counters
    assert np.isfinite(result["position_um"]).all()


# ----------------------------------------------------------------------------------------------
# Selection
# ----------------------------------------------------------------------------------------------


def test_layout_is_chosen_by_arch_and_validated(taichi_cpu):
    assert resolve_layout("auto", "cuda") == "particle"
    assert resolve_layout("auto", "cpu") == "environment"
    assert resolve_layout("particle", "cpu") == "particle"
    geometry, flow = _channel()
    config = SystemConfig(n_robots=1, rbc_count=2)
    assert ParticleEngine(config, geometry, flow, None, 1).layout == "environment"
    assert ParticleEngine(config, geometry, flow, None, 1, layout="particle").layout == "particle"
    with pytest.raises(ValueError, match="layout must be one of auto, environment, particle"):
        ParticleEngine(config, geometry, flow, None, 1, layout="gpu")
    chosen = SystemConfig(n_robots=1, rbc_count=2, layout="particle")  # e.g. task.system
    assert ParticleEngine(chosen, geometry, flow, None, 1).layout == "particle"
    assert ParticleEngine(chosen, geometry, flow, None, 1,
                          layout="environment").layout == "environment"  # the argument wins
    with pytest.raises(ConfigError, match="layout must be one of"):
        SystemConfig(layout="gpu")


def test_particle_layout_steps_match_the_numpy_reference(taichi_cpu, monkeypatch):
    """Three reference checks of tests/test_particles_engine.py (contacts, walls, flow, caps
    and push-backs; sub-steps; the open box with rotating RBCs), with the engines built in the
    particle layout (its steps across list rebuilds are covered by the comparisons below)."""
    sys.path.insert(0, str(Path(__file__).parent))
    import test_particles_engine as engine_tests

    monkeypatch.setattr(engine_tests, "ParticleEngine",
                        functools.partial(ParticleEngine, layout="particle"))
    assert engine_tests._crowded_engine(None).layout == "particle"
    engine_tests.check_contacts_walls_flow_and_caps()
    engine_tests.check_substeps_match_reference()
    engine_tests.check_open_box_with_passive_rotation()


# ----------------------------------------------------------------------------------------------
# Fast math (the engine's runtime): equal to a tight tolerance
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bed_runs(default_flow):
    bed = _bed_arrays(default_flow)
    return {layout: run("bed", layout, bed) for layout in ("environment", "particle")}


def _assert_follows(particle: dict[str, np.ndarray], env: dict[str, np.ndarray]) -> None:
    """Fast math: positions within 1e-5 µm, the discrete state equal."""
    np.testing.assert_allclose(particle["position_um"], env["position_um"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(particle["y_unwrapped_um"], env["y_unwrapped_um"], rtol=0,
                               atol=1e-5)
    np.testing.assert_allclose(particle["sensed"], env["sensed"], rtol=0, atol=1e-5)
    for key in ("orientation_rad", "image", "step", "_counters", "_neighbour_count",
                "_cache_valid"):
        np.testing.assert_array_equal(particle[key], env[key], key)


def test_particle_layout_follows_the_environment_layout_on_the_default_bed(bed_runs):
    _check_exercised(bed_runs["environment"])
    _assert_follows(bed_runs["particle"], bed_runs["environment"])


def test_cuda_unroll_follows_the_environment_layout_on_the_cpu(bed_runs, default_flow):
    """The particle layout with CUDA's steps per launch (``STEPS_PER_LAUNCH_CUDA``; the calls
    of 1, 7, 13, 30, 50 and 99 steps end in launches that run fewer than the unrolled steps), on
    the CPU backend."""
    assert STEPS_PER_LAUNCH_CUDA != default_steps_per_launch("cpu")
    unrolled = run("bed", "particle", _bed_arrays(default_flow),
                   steps_per_launch=STEPS_PER_LAUNCH_CUDA)
    _assert_follows(unrolled, bed_runs["environment"])


_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    threads, fast_math = int(sys.argv[3]), sys.argv[4] == "1"
    if fast_math:
        from taichi_capillary.runtime import init_taichi
        init_taichi("cpu", threads=threads)
    else:
        import taichi as ti
        ti.init(arch=ti.cpu, cpu_max_num_threads=threads, fast_math=False, log_level=ti.WARN)
    sys.path.insert(0, sys.argv[1])
    from test_particles_layout import run
    bed = dict(np.load(sys.argv[2]))
    for spec in sys.argv[6:]:
        name, layout, switch = spec.split(":")
        result = run(name, layout, bed, None if switch == "-" else int(switch))
        np.savez(sys.argv[5] + "/" + spec.replace(":", "_").replace(" ", "_") + ".npz",
                 **result)
""")


def _run_elsewhere(tmp_path, default_flow, threads: int, fast_math: bool, specs: list[str]
                   ) -> dict[str, dict[str, np.ndarray]]:
    bed = tmp_path / "bed.npz"
    np.savez(bed, **_bed_arrays(default_flow))
    subprocess.run([sys.executable, "-c", _SCRIPT, str(Path(__file__).parent), str(bed),
                    str(threads), "1" if fast_math else "0", str(tmp_path), *specs],
                   check=True, capture_output=True, timeout=900)
    return {spec: dict(np.load(tmp_path / (spec.replace(":", "_").replace(" ", "_") + ".npz")))
            for spec in specs}


def test_particle_layout_is_bit_identical_with_one_and_two_threads(bed_runs, default_flow,
                                                                    tmp_path):
    one_thread = _run_elsewhere(tmp_path, default_flow, 1, True, ["bed:particle:-"])
    for key, value in one_thread["bed:particle:-"].items():
        np.testing.assert_array_equal(value, bed_runs["particle"][key], key)


# ----------------------------------------------------------------------------------------------
# Without fast math: bit for bit
# ----------------------------------------------------------------------------------------------


def test_layouts_are_bit_identical_without_fast_math(default_flow, tmp_path):
    cases = ("bed", "blocked", "tethered", "open box", "overflow", "small robots")
    specs = [f"{name}:{layout}:-" for name in cases for layout in ("environment", "particle")]
    specs += ["blocked:environment:3", "blocked:particle:3", "tethered:particle:3",
              "small robots:particle:3"]
    runs = _run_elsewhere(tmp_path, default_flow, 2, False, specs)
    assert runs["overflow:environment:-"]["_counters"][-1][:, 3].sum() > 0  # lists overflowed
    tethered = runs["tethered:environment:-"]["_tethered"]
    assert tethered[0][:, -6:].all() and 0 < tethered[-1][:, -6:].sum() < 12  # some broke
    for key, value in runs["tethered:particle:3"].items():  # switched after 3 calls
        np.testing.assert_array_equal(value, runs["tethered:environment:-"][key],
                                      f"tethered:particle:3: {key}")
    for name in cases:
        env = runs[f"{name}:environment:-"]
        _check_exercised(env, pushbacks=name not in ("open box", "overflow", "small robots"),
                         substeps=name == "small robots")
        for key, value in runs[f"{name}:particle:-"].items():
            np.testing.assert_array_equal(value, env[key], f"{name}: {key}")
    for spec in ("blocked:environment:3", "blocked:particle:3", "small robots:particle:3"):
        for key, value in runs[spec].items():  # switched after 3 calls
            reference = runs[spec.rsplit(":", 2)[0] + ":environment:-"]
            np.testing.assert_array_equal(value, reference[key], f"{spec}: {key}")
    assert runs["open box:particle:-"]["orientation_rad"][-1, :, 4:].std() > 0.1  # RBCs turn


# ----------------------------------------------------------------------------------------------
# CUDA (skipped without a GPU): the layout that ``auto`` picks there
# ----------------------------------------------------------------------------------------------

_CUDA_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    from taichi_capillary.runtime import init_taichi
    assert init_taichi("cuda") == "cuda"
    sys.path.insert(0, sys.argv[1])
    from test_particles_layout import CALLS, run
    bed = dict(np.load(sys.argv[2]))
    for layout in ("particle", "environment"):
        result = run("bed", layout, bed, calls=CALLS[:3], device="cuda")
        np.savez(sys.argv[3] + "/" + layout + ".npz", **result)
    result = run("tethered", "particle", calls=CALLS[:3], device="cuda")
    np.savez(sys.argv[3] + "/tethered.npz", **result)
""")


@pytest.mark.cuda
def test_both_layouts_on_cuda_follow_the_cpu_environment_layout(bed_runs, default_flow,
                                                                 tmp_path):
    """38 steps on CUDA against the CPU (float32 grids and transcendental functions compiled
    by two compilers: trajectories drift apart slowly, so the check is short)."""
    bed = tmp_path / "bed.npz"
    np.savez(bed, **_bed_arrays(default_flow))
    subprocess.run([sys.executable, "-c", _CUDA_SCRIPT, str(Path(__file__).parent), str(bed),
                    str(tmp_path)], check=True, capture_output=True, timeout=900)
    cpu = bed_runs["environment"]
    for layout in ("particle", "environment"):
        cuda = dict(np.load(tmp_path / f"{layout}.npz"))
        np.testing.assert_allclose(cuda["position_um"], cpu["position_um"][:3], rtol=0,
                                   atol=1e-4, err_msg=layout)
        np.testing.assert_allclose(cuda["orientation_rad"], cpu["orientation_rad"][:3], rtol=0,
                                   atol=1e-5, err_msg=layout)
        np.testing.assert_array_equal(cuda["step"], cpu["step"][:3], layout)
    tethered = dict(np.load(tmp_path / "tethered.npz"))  # the tether path on the GPU
    reference = run("tethered", "environment", calls=CALLS[:3])
    np.testing.assert_allclose(tethered["position_um"], reference["position_um"], rtol=0,
                               atol=1e-4)
    np.testing.assert_array_equal(tethered["_tethered"], reference["_tethered"])
