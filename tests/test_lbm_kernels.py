"""The sparse Taichi kernels against the dense NumPy reference (lbm/reference.py); invariants."""

from __future__ import annotations

import numpy as np
import pytest

FORCE = (2e-6, -5e-6)
FRICTION = 0.004
RATES = (1.0 / 1.1, 1.0 / (0.5 + (3 / 16) / 0.6))


def _random_mask(rng: np.random.Generator, ny: int = 9, nx: int = 11) -> np.ndarray:
    mask = (rng.random((ny, nx)) > 0.3).astype(np.uint8)
    mask[:, 0] = 1  # fluid touching the x boundary exercises the outer walls
    return mask


def _random_state(rng, mask, lattice):
    """Random shifted populations, the same on the dense grid and in the sparse lattice."""
    dense = np.where(mask[None] != 0, rng.normal(0.0, 1e-2, (9, *mask.shape)), 0.0)
    topo = lattice.topology
    lattice.set_populations(np.stack([dense[q, topo.row, topo.column] for q in range(9)]))
    return dense


def _sparse_to_dense(lattice, values):
    topo = lattice.topology
    out = np.zeros((9, *topo.shape))
    for q in range(9):
        out[q, topo.row, topo.column] = values[q]
    return out


def _lattice(mask, precision="f64"):
    import lbm

    return lbm.BatchedLattice(mask, lbm.SolverConfig(precision=precision))


def _step_kernel(lattice, kernel_name, precision="f64"):
    import taichi as ti
    import torch

    from lbm import kernels

    real = ti.f64 if precision == "f64" else ti.f32
    here = lattice.populations.reshape(-1)
    other = torch.zeros_like(here)
    args = (*FORCE, FRICTION, *RATES, real)
    if kernel_name == "once":
        kernels.stream_collide(here, other, lattice._source, *args)
        return other.view(9, -1).numpy().astype(np.float64)
    kernels.stream_collide_twice(here, other, lattice._source, *args)
    return here.view(9, -1).numpy().astype(np.float64)


def test_stream_collide_matches_numpy_reference_f64(taichi_cpu):
    from lbm import reference

    rng = np.random.default_rng(1)
    mask = _random_mask(rng)
    lattice = _lattice(mask)
    dense = _random_state(rng, mask, lattice)
    got = _sparse_to_dense(lattice, _step_kernel(lattice, "once"))
    expected = reference.step(dense, mask, FORCE, FRICTION, *RATES)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)
    assert np.abs(expected).max() > 1e-3  # the comparison is not between zeros


def test_two_steps_per_launch_match_two_reference_steps(taichi_cpu):
    from lbm import reference

    rng = np.random.default_rng(2)
    mask = _random_mask(rng)
    lattice = _lattice(mask)
    dense = _random_state(rng, mask, lattice)
    got = _sparse_to_dense(lattice, _step_kernel(lattice, "twice"))
    expected = dense
    for _ in range(2):
        expected = reference.step(expected, mask, FORCE, FRICTION, *RATES)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)


def test_stream_collide_f32_matches_reference_to_single_precision(taichi_cpu):
    from lbm import reference

    rng = np.random.default_rng(3)
    mask = _random_mask(rng)
    lattice = _lattice(mask, "f32")
    dense = _random_state(rng, mask, lattice)
    dense = _sparse_to_dense(lattice, lattice.populations.numpy().astype(np.float64))
    got = _sparse_to_dense(lattice, _step_kernel(lattice, "once", "f32"))
    expected = reference.step(dense, mask, FORCE, FRICTION, *RATES)
    np.testing.assert_allclose(got, expected, rtol=0, atol=4e-7 * np.abs(expected).max())


def test_macroscopic_matches_numpy_reference(taichi_cpu):
    import lbm
    from lbm import reference

    rng = np.random.default_rng(4)
    mask = _random_mask(rng)

    lattice = lbm.BatchedLattice(mask, lbm.SolverConfig(depth_lu=20.0))
    dense = _random_state(rng, mask, lattice)
    density, velocity = lattice.cell_fields()
    friction = lattice.config.friction_lu
    rho_ref, u_ref = reference.macroscopic(dense, mask, (0.0, -lattice.config.force_lu), friction)
    np.testing.assert_allclose(lattice.to_dense(density)[0], rho_ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(lattice.to_dense(velocity)[0], u_ref, rtol=0, atol=1e-15)


def test_link_flux_per_row_matches_dense_count(taichi_cpu):
    from lbm import reference

    rng = np.random.default_rng(5)
    mask = _random_mask(rng)
    lattice = _lattice(mask)
    dense = _random_state(rng, mask, lattice)
    np.testing.assert_allclose(lattice.flux_per_row()[0], reference.flux_per_row(dense, mask),
                               rtol=0, atol=1e-15)


def test_total_mass_is_conserved_by_each_step(taichi_cpu):
    rng = np.random.default_rng(6)
    mask = _random_mask(rng)
    lattice = _lattice(mask)
    _random_state(rng, mask, lattice)
    before = lattice.populations.numpy().sum()
    lattice.advance(7)
    after = lattice.populations.numpy().sum()
    assert abs(after - before) < 1e-14 * mask.sum()


def test_batched_masks_evolve_exactly_as_separate_lattices(taichi_cpu):
    import lbm

    rng = np.random.default_rng(7)
    masks = np.stack([_random_mask(rng), _random_mask(rng)])
    config = lbm.SolverConfig(depth_lu=20.0)
    together = lbm.BatchedLattice(masks, config)
    together.advance(25)
    dense_together = together.populations_dense()
    for b in range(2):
        alone = lbm.BatchedLattice(masks[b], config)
        alone.advance(25)
        np.testing.assert_array_equal(alone.populations_dense()[0], dense_together[b])
    assert np.abs(dense_together).max() > 0


def test_pull_table_reflects_at_walls_and_wraps_in_y():
    from lbm.lattice import OPPOSITE, build_topology

    mask = np.array([[1, 1], [1, 0], [1, 1]], dtype=np.uint8)  # rows j = 0..2
    topo = build_topology(mask)
    n = topo.n_cells
    cell = {(int(j), int(i)): k for k, (j, i) in enumerate(zip(topo.row, topo.column, strict=True))}
    # Direction 2 (0, +1) arriving at (j=0, i=0) comes from (j=2, i=0) across the periodic seam.
    assert topo.source[2, cell[(0, 0)]] == 2 * n + cell[(2, 0)]
    # Direction 1 (+1, 0) arriving at (0, 0) would come from x < 0: reflected direction 3.
    assert topo.source[1, cell[(0, 0)]] == OPPOSITE[1] * n + cell[(0, 0)]
    # Direction 3 (-1, 0) arriving at (1, 0) would come from the wall at (1, 1): reflected.
    assert topo.source[3, cell[(1, 0)]] == OPPOSITE[3] * n + cell[(1, 0)]


def test_empty_mask_is_rejected_with_a_hint():
    from lbm.lattice import build_topology

    with pytest.raises(ValueError, match="no fluid"):
        build_topology(np.zeros((4, 4)))


_THREAD_SCRIPT = """
import hashlib, sys
import numpy as np
from taichi_capillary.runtime import init_taichi
init_taichi("cpu", threads=int(sys.argv[1]))
import lbm
rng = np.random.default_rng(3)
mask = (rng.random((48, 40)) > 0.25).astype(np.uint8)
result = lbm.solve_steady(mask, lbm.SolverConfig(depth_lu=20.0, tolerance=0.0, max_steps=300))
print(hashlib.sha256(result.velocity.tobytes() + result.flux_per_row.tobytes()).hexdigest())
"""


def test_solve_is_bit_identical_for_one_and_two_threads():
    import subprocess
    import sys

    digests = []
    for threads in ("1", "2"):
        completed = subprocess.run([sys.executable, "-c", _THREAD_SCRIPT, threads],
                                   capture_output=True, text=True, timeout=300, check=True)
        digests.append(completed.stdout.strip().splitlines()[-1])
    assert digests[0] == digests[1]
