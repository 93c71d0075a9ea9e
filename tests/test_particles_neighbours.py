"""Verlet lists change nothing: a crowded seeded bed run for thousands of steps with a small
and a large skin, and with a capacity so small that most lists overflow into the all-pairs
fallback, ends where the default lists end.

The pair forces of particle i are gathered in ascending j over the partners in range, so the
sum cannot depend on which out-of-range pairs a list also holds. With Taichi's fast math (the
engine's runtime) the compiler may still reassociate that sum, which costs the last float32
bits of a force; the in-process check therefore bounds the positions at 1e-6 µm (measured
after 2,000 steps: 1e-10 µm here, 7e-8 µm with twice the RBCs), where rebuilding the lists at
a displacement of one skin instead of half a skin (missed contacts) moved particles by 2e-5 µm.
Without fast math the runs are bit-identical, checked in a subprocess.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from taichi_capillary.geometry import Geometry
from taichi_capillary.particles import ParticleEngine, SystemConfig

VARIANTS = {"default": {}, "skin 0.1 um": {"neighbour_skin_um": 0.1},
            "skin 4 um": {"neighbour_skin_um": 4.0}, "capacity 2": {"neighbour_capacity": 2}}
"""The lists compared: default (skin 2 µm, 32 slots), rebuilt almost every step, rebuilt
rarely, and overflowing (all pairs for every particle with more than 2 partners in reach)."""


def crowded_run(geometry, flow, n_steps: int = 2000, **system) -> dict[str, np.ndarray]:
    """Ten robots of four sizes and speeds among RBCs at 15 % of the lumen, four seeded envs,
    random actions every 50 steps; returns the final state and the counters."""
    n_envs = 4
    engine = ParticleEngine(SystemConfig(n_robots=10, **system), geometry, flow, None, n_envs)
    engine.set_env_parameters(radius_um=torch.tensor([0.5, 1.4, 2.2, 3.0]),
                              speed_bl_per_s=torch.tensor([5.0, 2.5, 2.5, 1.0]),
                              seed=torch.arange(7, 7 + n_envs))
    engine.reset()
    generator = torch.Generator().manual_seed(2)
    contacts = 0
    for _ in range(n_steps // 50):
        actions = torch.randint(0, 4, (n_envs, 10), generator=generator, dtype=torch.int32)
        engine.advance(actions, 50)
        contacts += _pairs_in_contact(engine)
    out = {"position": engine.position_um.numpy().copy(),
           "orientation": engine.orientation_rad.numpy().copy(),
           "y_unwrapped": engine.y_unwrapped_um.numpy().copy(),
           "contacts": np.array(contacts)}
    out.update({name: value.numpy() for name, value in engine.counters.items()})
    return out


def _pairs_in_contact(engine) -> int:
    """Pairs closer than a_i + a_j (within reach of the WCA force) over all envs now."""
    pos = engine.position_um.numpy()
    radius = engine.radius_um.numpy()
    gap = pos[:, None] - pos[:, :, None]
    gap[..., 1] -= engine.height_um * np.round(gap[..., 1] / engine.height_um)
    distance = np.linalg.norm(gap, axis=-1)
    upper = np.triu(np.ones(distance.shape[1:], dtype=bool), k=1)
    return int(((distance < radius[:, :, None] + radius[:, None, :]) & upper).sum())


def _bed(default_flow):
    geometry = Geometry(default_flow.mask.astype(np.uint8), float(default_flow.dx_um))
    flow = SimpleNamespace(velocity=default_flow.velocity, dx_um=default_flow.dx_um)
    return geometry, flow


def _check_lists_were_exercised(runs: dict[str, dict[str, np.ndarray]]) -> None:
    builds = {name: run["neighbour_list_builds"] for name, run in runs.items()}
    assert np.all(builds["skin 0.1 um"] > 20 * builds["skin 4 um"]), builds
    assert np.all(runs["capacity 2"]["neighbour_list_overflows"] > 0)
    assert all(np.all(run["neighbour_list_overflows"] == 0)
               for name, run in runs.items() if name != "capacity 2")
    assert runs["default"]["contacts"] > 100  # the pair forces act throughout


def test_skin_and_overflowing_capacity_leave_a_crowded_run_unchanged(default_flow):
    geometry, flow = _bed(default_flow)
    runs = {name: crowded_run(geometry, flow, **system) for name, system in VARIANTS.items()}
    _check_lists_were_exercised(runs)
    reference = runs["default"]
    for name, run in runs.items():
        np.testing.assert_allclose(run["position"], reference["position"], rtol=0, atol=1e-6,
                                   err_msg=name)
        np.testing.assert_allclose(run["y_unwrapped"], reference["y_unwrapped"], rtol=0,
                                   atol=1e-6, err_msg=name)
        # turning and rotational noise do not depend on forces: exactly equal
        np.testing.assert_array_equal(run["orientation"], reference["orientation"], name)
        np.testing.assert_array_equal(run["displacement_caps"], reference["displacement_caps"],
                                      name)


_EXACT_SCRIPT = textwrap.dedent("""
    import sys
    from types import SimpleNamespace
    import numpy as np
    import taichi as ti
    ti.init(arch=ti.cpu, cpu_max_num_threads=2, fast_math=False, log_level=ti.WARN)
    sys.path.insert(0, sys.argv[1])
    from test_particles_neighbours import VARIANTS, crowded_run
    from taichi_capillary.geometry import Geometry
    bed = np.load(sys.argv[2])
    geometry = Geometry(bed["mask"], float(bed["dx_um"]))
    flow = SimpleNamespace(velocity=bed["velocity"], dx_um=float(bed["dx_um"]))
    for name, system in VARIANTS.items():
        run = crowded_run(geometry, flow, **system)
        np.savez(sys.argv[3] + "/" + name.replace(" ", "_") + ".npz", **run)
""")


def test_skin_and_overflowing_capacity_give_bit_identical_runs_without_fast_math(
        default_flow, tmp_path):
    bed = tmp_path / "bed.npz"
    np.savez(bed, mask=default_flow.mask.astype(np.uint8), velocity=default_flow.velocity,
             dx_um=default_flow.dx_um)
    subprocess.run([sys.executable, "-c", _EXACT_SCRIPT, str(Path(__file__).parent), str(bed),
                    str(tmp_path)], check=True, capture_output=True, timeout=600)
    runs = {name: dict(np.load(tmp_path / (name.replace(" ", "_") + ".npz")))
            for name in VARIANTS}
    _check_lists_were_exercised(runs)
    for name, run in runs.items():
        for key in ("position", "orientation", "y_unwrapped", "displacement_caps",
                    "wall_pushbacks"):
            np.testing.assert_array_equal(run[key], runs["default"][key], f"{name}: {key}")
