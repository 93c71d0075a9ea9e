"""Per-vessel leaks of warm re-solves against cold solves on the default bed (slow: ~2 min).

The blocking application's set-up: the cut at y = 90 µm crosses four vessels, ~6.5 µm wide.
Cases: (a) vessel 1 sealed 10 µm below the cut by two robots a = 2.6 µm pressed on its walls
(the vessel becomes a dead end: its flux decays to 0); (b) a pocket in vessel 2 between two
plugs (discs 8 µm across) 6 µm below and above the cut (an isolated region: no net flux);
(c) vessel 3 narrowed at the cut by a robot a = 1.8 µm pressed on its wall; and all of them
together, with a robot a = 1 µm in vessel 0. The warm leaks (production settings: pressure
start, RRE 16, "vessel_flux" at ``flux_tolerance`` 1e-4) are compared with solves of the same
masks from rest to the default rule at 1e-10.

Measured (2 cores shared with a sweep): per-vessel differences at most 4.7e-6 (1800 steps for the
batch of four, against 2100 with "cut_flux", whose largest difference was 2.4e-6); from the
plain population start at the quick preset's tolerance 1e-3, at most 1.4e-4 with "vessel_flux"
(3800 steps) against 4.2e-3 with "cut_flux" (2400 steps: the total had settled, to 2.2e-4, while
flow was still moving between vessels).
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow

A_PRESSED = 0.757  # wall distance / a of a robot held by the soft WCA at 2.5 bl/s


@pytest.fixture(scope="module")
def bed(taichi_cpu):
    from taichi_capillary.applications.leak import LeakConfig, LeakSolver
    from taichi_capillary.geometry import resolve_geometry

    geometry = resolve_geometry(None)
    dx = geometry.dx_um
    solver = LeakSolver(geometry.mask, dx, 0.2, 5e-6, 7.94 / dx, "f64", LeakConfig())
    assert solver.config.flux_tolerance == 1e-4 and solver.config.start == "pressure"
    assert solver.leak_settings.stop_rule == "vessel_flux"
    assert len(solver.branch_columns) == 4
    return solver


def _walls(solver, y_um: float, vessel: int) -> tuple[float, float]:
    """(x_left, x_right) in µm of the fluid run of the row at ``y_um`` holding the middle of
    ``vessel`` (as it crosses the cut)."""
    row = solver.mask[int(y_um / solver.dx_um)]
    i0, i1 = solver.branch_columns[vessel]
    lo = hi = (i0 + i1) // 2
    while lo > 0 and row[lo - 1]:
        lo -= 1
    while hi < row.size and row[hi]:
        hi += 1
    return lo * solver.dx_um, hi * solver.dx_um


def _cases(solver) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    def pressed(y, vessel, radius, sides=("left", "right")):
        lo, hi = _walls(solver, y, vessel)
        x = {"left": lo + A_PRESSED * radius, "right": hi - A_PRESSED * radius}
        return [(x[side], y) for side in sides], [radius] * len(sides)

    def plug(y, vessel):
        lo, hi = _walls(solver, y, vessel)
        return [((lo + hi) / 2, y)], [4.0]

    def join(*parts):
        return (np.array(sum((p[0] for p in parts), []), dtype=np.float64),
                np.array(sum((p[1] for p in parts), []), dtype=np.float64))

    sealed = pressed(80.0, 1, 2.6)
    pocket = join(plug(84.0, 2), plug(96.0, 2))
    partly = pressed(90.0, 3, 1.8, ("left",))
    return {"sealed": join(sealed), "pocket": pocket, "partly": join(partly),
            "all": join(sealed, plug(84.0, 2), plug(96.0, 2), partly,
                        pressed(88.0, 0, 1.0, ("right",)))}


@pytest.fixture(scope="module")
def cold(bed):
    """Per-vessel and total leaks of the cases solved from rest to 1e-10."""
    import lbm

    cases = _cases(bed)
    masks = np.stack([bed.masked(*case) for case in cases.values()])
    assert lbm.periodic_components(masks[1])[1] == 2  # the pocket is closed
    flows = lbm.solve_steady_batch(masks, bed.free_settings.replace(tolerance=1e-10,
                                                                    max_steps=100_000))
    assert all(flow.converged for flow in flows)
    branches = np.array([bed._branch_flux(f.cut_flux_per_column) / bed.free_branch_flux
                         for f in flows])
    totals = np.array([f.cut_flux_per_column.sum() / bed.free_total_flux for f in flows])
    return cases, branches, totals


def _compare(results, cold):
    _, branches, totals = cold
    assert all(r.converged for r in results)
    warm = np.array([r.branches for r in results])
    return np.abs(warm - branches), np.abs(np.array([r.total for r in results]) - totals)


def test_warm_leaks_match_cold_solves_per_vessel_at_the_production_tolerance(bed, cold):
    cases, branches, totals = cold
    # the cases are what they claim to be
    assert abs(branches[0, 1]) < 1e-3 and abs(branches[1, 2]) < 1e-9  # sealed, pocket
    assert 0.5 < branches[2, 3] < 0.95  # partly blocked
    assert branches[3, 1] < 1e-3 and abs(branches[3, 2]) < 1e-9
    assert np.all(branches[0, [0, 2, 3]] > 1.0)  # the flow goes round the sealed vessel
    results = bed.leak(list(cases.values()))
    per_vessel, total = _compare(results, cold)
    assert per_vessel.max() < 1e-3 and total.max() < 1e-3, per_vessel
    assert per_vessel.max() < 1e-4  # measured 4.7e-6: the tolerance is met, with margin


def test_vessel_rule_holds_the_tolerance_where_the_total_settles_first(bed, cold):
    """From the plain population start at the quick preset's tolerance (1e-3), the total
    settles while flow still moves between vessels: the vessel rule keeps going."""
    from taichi_capillary.applications.leak import LeakConfig, LeakSolver

    cases, branches, totals = cold
    solver = LeakSolver(bed.mask, bed.dx_um, 0.2, 5e-6, 7.94 / bed.dx_um, "f64",
                        LeakConfig(flux_tolerance=1e-3, start="populations"))
    np.testing.assert_array_equal(solver.free_branch_flux, bed.free_branch_flux)
    (result,) = solver.leak([cases["all"]])
    assert result.converged
    assert np.abs(np.array(result.branches) - branches[3]).max() < 1e-3
    assert abs(result.total - totals[3]) < 1e-3
