"""Hard-disc rasterisation of robots pressed onto walls (``lbm.obstacles.hard_disc_centres``)."""

from __future__ import annotations

import numpy as np
import pytest

A_LU = 6.55  # a = 2.6 µm at the default resolution (dx = 200/504 µm)
PRESSED = 0.757  # wall distance / a of a robot held by the soft WCA at 2.5 bl/s (0.85 sigma_w)


def _channel(width: int = 17, ny: int = 48, left: int = 5) -> np.ndarray:
    mask = np.zeros((ny, left + width + 5), dtype=np.uint8)
    mask[:, left:left + width] = 1
    return mask


def _wall_distance(fluid: np.ndarray, x: float, y: float) -> float:
    """Brute force: distance from (x, y) to the nearest solid cell (a unit square; periodic
    images in y) or to the x edges of the grid."""
    ny, nx = fluid.shape
    best = min(x, nx - x)
    for j, i in zip(*np.nonzero(~fluid), strict=True):
        for image in (-ny, 0, ny):
            dx = max(i - x, 0.0, x - (i + 1))
            dy = max(j + image - y, 0.0, y - (j + image + 1))
            best = min(best, float(np.hypot(dx, dy)))
    return best


def test_pressed_discs_move_out_along_the_normal_to_touch_the_wall():
    from lbm.obstacles import hard_disc_centres

    mask = _channel()  # fluid columns 5..21: walls at x = 5 and x = 22
    pressed = PRESSED * A_LU
    centres = np.array([[5 + pressed, 20.3], [22 - pressed, 7.0], [13.5, 30.0],
                        [5 + A_LU + 0.2, 40.0], [5 + pressed, 47.5]])  # the last on the seam
    moved = hard_disc_centres(mask, centres, A_LU)
    np.testing.assert_allclose(moved[:, 1], centres[:, 1])  # along the normal only
    np.testing.assert_allclose(moved[:, 0], [5 + A_LU, 22 - A_LU, 13.5, 5 + A_LU + 0.2,
                                             5 + A_LU], atol=1e-12)
    # the x edges of the grid are walls too
    edge = np.ones((20, 12), dtype=np.uint8)
    np.testing.assert_allclose(hard_disc_centres(edge, [[1.0, 10.0], [11.5, 3.0]], 3.0),
                               [[3.0, 10.0], [9.0, 3.0]])
    with pytest.raises(ValueError, match="radii"):
        hard_disc_centres(mask, [[10.0, 10.0]], -1.0)


def test_hard_discs_leave_no_solid_cell_beyond_their_footprint_on_oblique_walls():
    from lbm import add_discs, solid_discs
    from lbm.obstacles import hard_disc_centres

    # a staircase vessel at about 30 degrees, periodic in y
    ny, nx = 40, 40
    jj, ii = np.mgrid[0:ny, 0:nx]
    mask = (np.abs((ii + 0.5) - 8 - 0.58 * (jj + 0.5)) < 9).astype(np.uint8)
    fluid = mask != 0
    rng = np.random.default_rng(7)
    cells = np.column_stack(np.nonzero(fluid))[rng.choice(fluid.sum(), 12, replace=False)]
    centres = cells[:, ::-1] + rng.uniform(0, 1, (12, 2))
    radii = rng.uniform(2.0, 5.0, 12)
    moved = hard_disc_centres(mask, centres, radii)
    shifted = 0
    for (x0, y0), (x, y), radius in zip(centres, moved, radii, strict=True):
        before, after = _wall_distance(fluid, x0, y0), _wall_distance(fluid, x, y)
        if before >= radius:
            assert (x, y) == (x0, y0)
        else:
            shifted += 1
            assert after == pytest.approx(radius, abs=1e-9)  # touches the wall, no overlap
    assert shifted >= 4
    # every cell the hard discs close lies in their footprint (or holds a centre)
    closed = (add_discs(mask, moved, radii) == 0) & fluid
    footprint = solid_discs(mask.shape, moved, radii)
    assert np.all(footprint[closed])
    # the soft discs (as given) close cells that no hard disc covers
    soft_closed = (add_discs(mask, centres, radii) == 0) & fluid
    assert np.any(soft_closed & ~footprint)


def test_a_disc_at_contact_distance_leaves_the_wall_side_gap_open():
    from lbm import add_discs
    from lbm.obstacles import hard_disc_centres

    mask = _channel()
    y = 24.5  # a cell centre
    soft = np.array([[5 + PRESSED * A_LU, y]])
    hard = hard_disc_centres(mask, soft, A_LU)
    soft_mask, hard_mask = add_discs(mask, soft, A_LU), add_discs(mask, hard, A_LU)
    wall_row = np.arange(mask.shape[0])  # the fluid column along the wall: x = 5.5
    rows_soft = wall_row[soft_mask[:, 5] == 0]
    rows_hard = wall_row[hard_mask[:, 5] == 0]
    # soft: the wall column is closed over the chord 2 sqrt(a^2 - (d - 1/2)^2) = 8.6 cells
    # wide; hard: the disc touches the wall, closed over 2 sqrt(a^2 - (a - 1/2)^2) = 5 cells
    assert len(rows_soft) == 9 and len(rows_hard) == 5
    assert set(rows_hard) < set(rows_soft)
    # next to the contact, the wedge of fluid between disc and wall is open again
    wedge = sorted(set(rows_soft) - set(rows_hard))
    assert wedge == [20, 21, 27, 28]
    assert np.all(hard_mask[wedge, 5] == 1) and np.all(soft_mask[wedge, 5] == 0)
    # the hard disc keeps its size: it reaches a cell further into the vessel
    far_soft = np.nonzero(soft_mask[24] == 0)[0]
    far_hard = np.nonzero(hard_mask[24] == 0)[0]
    reach = lambda columns: columns[(columns >= 5) & (columns < 22)].max()  # noqa: E731
    assert reach(far_hard) == reach(far_soft) + 1


@pytest.fixture(scope="module")
def leak_solver(taichi_cpu):
    """The two-vessel network of ``test_leak`` (vessels 6 µm wide, dx = 0.75 µm)."""
    from taichi_capillary.applications.leak import LeakConfig, LeakSolver

    mask = np.zeros((64, 32), dtype=np.uint8)
    mask[:, 3:11] = 1
    mask[:, 19:27] = 1
    mask[4:8, 3:27] = 1
    mask[40:46, 3:27] = 1
    return LeakSolver(mask, 0.75, 0.2, 5e-6, 7.94 / 0.75, "f64",
                      LeakConfig(cut_y_um=15.0, flux_tolerance=1e-5, batch_size=4))


def test_leak_solver_rasterises_hard_discs_on_request(leak_solver):
    """Two vessels 6 µm wide; a robot a = 2.4 µm pressed on the left wall of the left vessel
    (0.757 a from it). The hard disc leaves a narrower gap on the far side: lower leak."""
    from taichi_capillary.applications.leak import LeakSolver

    dx = leak_solver.dx_um
    x_wall = 3 * dx  # left wall of the left vessel
    radius = 2.4
    robot = (np.array([[x_wall + PRESSED * radius, 15.0]]), np.array([radius]))
    soft_mask = leak_solver.masked(*robot)
    hard_mask = leak_solver.masked(*robot, discs="hard")
    assert leak_solver.discs == "soft" and not np.array_equal(soft_mask, hard_mask)
    soft, hard = (leak_solver.leak([robot], discs=mode)[0] for mode in ("soft", "hard"))
    assert soft.converged and hard.converged
    assert hard.branches[0] < soft.branches[0] - 0.01
    assert leak_solver.describe()["discs"] == "soft"
    with pytest.raises(Exception, match="discs must be one of"):
        leak_solver.masked(*robot, discs="squishy")
    with pytest.raises(Exception, match="discs must be one of"):
        LeakSolver(leak_solver.mask, dx, 0.2, 5e-6, None, discs="squishy")


def test_blocking_defaults_to_hard_robot_discs():
    from taichi_capillary.applications.blocking import BlockingConfig, blocking_preset
    from taichi_capillary.config import ConfigError

    assert BlockingConfig().robot_discs == "hard"
    assert blocking_preset("quick").robot_discs == "hard"
    assert blocking_preset("quick", robot_discs="soft").robot_discs == "soft"
    with pytest.raises(ConfigError, match="robot_discs"):
        BlockingConfig(robot_discs="squishy")
