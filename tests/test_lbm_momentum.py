"""Momentum-exchange forces on solids (lbm/momentum.py): sealing plugs, drag, momentum balance."""

from __future__ import annotations

import numpy as np
import pytest

from lbm.lattice import OPPOSITE, VELOCITY_X, VELOCITY_Y, WEIGHTS

FORCE = (2e-6, -5e-6)
FRICTION = 0.004


def _channel(ny: int = 40, nx: int = 14, left: int = 2, right: int = 12) -> np.ndarray:
    """A straight vessel of columns [left, right) between walls, periodic in y."""
    mask = np.zeros((ny, nx), dtype=np.uint8)
    mask[:, left:right] = 1
    return mask


def _plug_labels(kind: str) -> np.ndarray:
    from lbm import momentum

    base = _channel()
    if kind == "block":  # rows 5..8 of the vessel solid, wall to wall
        labels = np.where(base != 0, 0, momentum.WALL).astype(np.int32)
        labels[5:9, 2:12] = 1
        return labels
    return momentum.label_discs(base, [[7.0, 10.0]], 6.0)  # wider than the vessel


def _two_steps(mask, config, steps):
    """Populations after ``steps`` and ``steps + 1`` steps from rest."""
    import lbm

    with lbm.BatchedLattice(mask, config) as lattice:
        lattice.advance(steps)
        first = lattice.populations_dense()[0]
        lattice.advance(1)
        return first, lattice.populations_dense()[0]


@pytest.mark.parametrize("depth_lu", [None, 20.0])
@pytest.mark.parametrize("kind", ["block", "disc"])
def test_sealing_plug_carries_the_weight_of_all_the_fluid_it_holds_up(taichi_cpu, kind,
                                                                      depth_lu):
    from scipy import ndimage

    import lbm
    from lbm import momentum

    labels = _plug_labels(kind)
    mask = (labels == 0).astype(np.uint8)
    # sealed: no D2Q9 link path from below the plug to above it (without the periodic seam)
    regions, count = ndimage.label(mask, structure=np.ones((3, 3)))
    assert count == 2
    config = lbm.SolverConfig(depth_lu=depth_lu, tolerance=0.0, max_steps=8000)
    states = _two_steps(mask, config, 8000)
    forces = [momentum.boundary_forces(state, labels, mask) for state in states]
    plug = np.mean([f.obstacles[0] for f in forces], axis=0)
    walls = np.mean([f.walls for f in forces], axis=0)
    weight = int(mask.sum()) * config.force_lu  # every fluid cell pushes g along -y
    assert plug[1] == pytest.approx(-weight, rel=1e-6)
    assert abs(plug[0]) < 1e-9 * weight and np.all(np.abs(walls) < 1e-9 * weight)
    # the pressure-driven bed the body force stands for: the plug holds the whole period's
    # drop g L on the vessel's width (its own length included)
    driven = np.mean([f.pressure_driven(config.force_lu)[0] for f in forces], axis=0)
    assert forces[0].cells[0] == int((labels == 1).sum())
    assert driven[1] == pytest.approx(-config.force_lu * 40 * 10, rel=1e-6)
    if kind == "block":
        # the same load as dp W, dp read from the density at the two faces (p = rho / 3 - g y)
        rho = (states[0].sum(axis=0) + states[1].sum(axis=0)) / 2 + 1
        p_top = rho[9, 2:12].mean() / 3 + config.force_lu / 2  # face between rows 8 and 9
        p_bottom = rho[4, 2:12].mean() / 3 - config.force_lu / 2  # between rows 4 and 5
        assert plug[1] == pytest.approx(-(p_top - p_bottom) * 10, rel=1e-6)
        # plain Ladd links hand the two corner links of each face, 1 / (3 W), to the walls
        plain = momentum.boundary_forces(states[0], labels, mask, corners="links")
        assert plain.walls[1] == pytest.approx(-weight / 30, rel=1e-6)
        assert plain.total[1] == pytest.approx(forces[0].total[1], rel=1e-12)


def test_disc_in_still_fluid_feels_only_the_buoyancy_of_the_body_force(taichi_cpu):
    """A free disc in the pocket between two sealing plugs: the LB force is g per disc cell
    against the body force (the fluid's weight in its hydrostatic pressure); in the
    pressure-driven bed it stands for there is no force at all."""
    import lbm
    from lbm import momentum

    base = _channel(ny=48, nx=14)
    labels = momentum.label_discs(base, [[6.3, 24.4]], 2.7)
    labels[4:8, 2:12] = 2
    labels[40:44, 2:12] = 3
    mask = (labels == 0).astype(np.uint8)
    config = lbm.SolverConfig(depth_lu=20.0, tolerance=0.0, max_steps=4000)
    forces = momentum.boundary_forces(_two_steps(mask, config, 4000)[0], labels, mask)
    disc = forces.obstacles[0]
    buoyancy = forces.cells[0] * config.force_lu
    assert forces.cells[0] > 20 and forces.links[0] > 0
    assert disc[1] == pytest.approx(buoyancy, rel=1e-6) and abs(disc[0]) < 1e-9 * buoyancy
    assert np.abs(forces.pressure_driven(config.force_lu)[0]).max() < 1e-9 * buoyancy


def _disc_in_channel(scale: int):
    """A disc of radius 4 s on the axis of a vessel 16 s wide, periodic over 32 s."""
    from lbm import momentum

    width, height = 16 * scale, 32 * scale
    labels = momentum.label_discs(np.ones((height, width), dtype=np.uint8),
                                  [[width / 2, height / 2]], 4.0 * scale)
    return labels, (labels == 0).astype(np.uint8)


def test_disc_drag_agrees_with_the_lattice_refined_twice(taichi_cpu):
    """The same vessel and disc at 2x resolution, g / 8 (the same Reynolds number, ~3e-3):
    the drag coefficient F / (rho nu U) (U the mean speed) and the disc's share of the body
    force are resolution-free. Measured: C = 100.42 and 102.76, share 0.6254 and 0.6263 (at 4x:
    100.25 and 0.6233)."""
    import lbm
    from lbm import momentum

    coefficients, shares = [], []
    for scale in (1, 2):
        labels, mask = _disc_in_channel(scale)
        config = lbm.SolverConfig(force_lu=5e-6 / scale**3, tolerance=1e-9,
                                  max_steps=20_000)
        flow = lbm.solve_steady(mask, config, keep_populations=True)
        assert flow.converged
        forces = momentum.boundary_forces(flow, labels)
        drag = forces.obstacles[0]
        assert abs(drag[0]) < 1e-9 * abs(drag[1])  # symmetric: no lateral force
        coefficients.append(-drag[1] / (config.viscosity_lu * flow.mean_speed))
        shares.append(drag[1] / (-int(mask.sum()) * config.force_lu))
    assert 90 < coefficients[0] < 110
    assert coefficients[1] == pytest.approx(coefficients[0], rel=0.03)
    assert shares[1] == pytest.approx(shares[0], rel=0.01)


def test_fluid_force_equals_the_force_on_walls_and_discs_at_steady_state(taichi_cpu):
    """Newton's third law: at steady state the solids take exactly the momentum the body
    force (and the depth friction) puts into the fluid; discs in contact with each other and
    with a wall included."""
    import lbm
    from lbm import momentum

    base = _channel(ny=48, nx=20, left=1, right=19)
    centres = [[6.0, 12.0], [13.0, 30.0], [15.0, 33.5], [3.0, 40.0]]  # 2, 3 touch; 4 a wall
    labels = momentum.label_discs(base, centres, [2.5, 2.2, 2.2, 2.5])
    mask = (labels == 0).astype(np.uint8)
    for depth_lu in (None, 20.0):
        config = lbm.SolverConfig(depth_lu=depth_lu, tolerance=1e-10, max_steps=40_000)
        flow = lbm.solve_steady(mask, config, keep_populations=True)
        assert flow.converged
        with lbm.BatchedLattice(mask, config) as lattice:  # the state one step later
            lattice.warm_start(flow.populations[None])
            lattice.advance(1)
            states = np.stack([flow.populations, lattice.populations_dense()[0]])
        body = momentum.fluid_force(states, mask, config.force_lu, config.friction_lu)
        forces = momentum.boundary_forces(states, labels, mask)
        assert np.all(forces.links > 0)
        assert np.all(forces.obstacles[:, 1] < 0)  # every disc is pushed downstream
        if depth_lu is None:
            assert body[1] == pytest.approx(-int(mask.sum()) * config.force_lu, rel=1e-12)
            # one state alone carries the period-2 mode of pure 2-D flow (TWO_STEP_NOTE)
            one = momentum.boundary_forces(flow, labels).total - momentum.fluid_force(
                flow.populations, mask, config.force_lu)
            assert 1e-9 < abs(one[1]) / abs(body[1]) < 1e-4
        assert np.abs(forces.total - body).max() < 1e-9 * abs(body[1])


def _random_case(seed: int):
    rng = np.random.default_rng(seed)
    mask = (rng.random((9, 11)) > 0.3).astype(np.uint8)
    mask[:, 0] = 1  # fluid on the x boundary: links into the outside wall
    labels = np.where(mask != 0, 0, -1).astype(np.int32)
    solid = mask == 0
    labels[solid] = rng.integers(-1, 4, int(solid.sum()))
    labels[solid & (labels == 0)] = 2
    populations = np.where(mask[None] != 0, rng.normal(0.0, 1e-2, (9, *mask.shape)), 0.0)
    return mask, labels, populations


def test_momentum_budget_of_one_step_closes_to_round_off():
    """Exact bookkeeping, any state: momentum after a step = before + fluid force - the
    momentum the links give the solids (dense NumPy reference step, body force along x and y,
    friction), for both corner rules and with or without the gauge."""
    from lbm import momentum, reference

    rates = (1.0 / 1.1, 1.0 / (0.5 + (3 / 16) / 0.6))
    for seed in range(3):
        mask, labels, f = _random_case(seed)
        after = reference.step(f, mask, FORCE, FRICTION, *rates)
        body = momentum.fluid_force(f, mask, -FORCE[1], FRICTION, force_x_lu=FORCE[0])
        change = momentum.fluid_momentum(after) - momentum.fluid_momentum(f)
        for corners in momentum.CORNER_RULES:
            for gauge in (True, False):
                forces = momentum.boundary_forces(f, labels, mask, corners=corners, gauge=gauge)
                assert np.abs(change - (body - forces.total)).max() < 1e-14
        # a wrong convention (one f per link instead of two) leaves a residual of the order
        # of the forces themselves
        half = momentum.boundary_forces(f / 2, labels, mask)
        assert np.abs(change - (body - half.total)).max() > 1e-4


def _naive_forces(f, labels, corners, gauge):
    """Loop over every fluid cell and direction; see lbm/momentum.py for the rules."""
    ny, nx = labels.shape
    count = int(labels.max())
    force = np.zeros((count + 1, 2))  # row 0: walls

    def owner(i, j):  # None for fluid, 0 for wall
        if not 0 <= i < nx:
            return 0
        label = labels[j % ny, i]
        return None if label == 0 else max(int(label), 0)

    for j in range(ny):
        for i in range(nx):
            if labels[j, i] != 0:
                continue
            for q in range(1, 9):
                cx, cy = VELOCITY_X[q], VELOCITY_Y[q]
                target = owner(i + cx, j + cy)
                if target is None:
                    continue
                value = 2 * (f[q, j, i] + (0.0 if gauge else WEIGHTS[q]))
                to_x = to_y = target
                if corners == "faces" and cx and cy:
                    side_x, side_y = owner(i + cx, j), owner(i, j + cy)
                    to_x = target if side_x is None else side_x
                    to_y = target if side_y is None else side_y
                force[to_x, 0] += value * cx
                force[to_y, 1] += value * cy
    return force[1:], force[0]


def test_vectorised_forces_equal_a_naive_loop_over_links():
    from lbm import momentum

    assert OPPOSITE[1] == 3  # the loop relies on the lattice's direction numbering
    for seed in range(4):
        mask, labels, f = _random_case(seed)
        for corners in momentum.CORNER_RULES:
            for gauge in (True, False):
                forces = momentum.boundary_forces(f, labels, mask, corners=corners, gauge=gauge)
                obstacles, walls = _naive_forces(f, labels, corners, gauge)
                np.testing.assert_allclose(forces.obstacles, obstacles, rtol=0, atol=1e-15)
                np.testing.assert_allclose(forces.walls, walls, rtol=0, atol=1e-15)
        plain = momentum.boundary_forces(f, labels, mask, corners="links")
        faces = momentum.boundary_forces(f, labels, mask, corners="faces")
        np.testing.assert_allclose(plain.total, faces.total, rtol=0, atol=1e-15)


def test_gauge_changes_only_solids_touching_other_solids():
    """Removing the reference pressure 1/3 changes nothing for a disc surrounded by fluid,
    and presses a disc that touches a wall onto it by 1/3 per cell of contact."""
    from lbm import momentum

    base = _channel(ny=30, nx=20, left=1, right=19)
    labels = momentum.label_discs(base, [[10.0, 8.0], [3.0, 22.0]], 3.0)
    mask = (labels == 0).astype(np.uint8)
    zero = np.zeros((9, *mask.shape))
    gauge = momentum.boundary_forces(zero, labels, mask)
    absolute = momentum.boundary_forces(zero, labels, mask, gauge=False)
    assert np.all(gauge.obstacles == 0)
    assert np.abs(absolute.obstacles[0]).max() < 1e-15
    assert absolute.obstacles[1, 0] == pytest.approx(-1 / 3 * 6)  # onto the left wall: 6 rows
    assert absolute.total == pytest.approx([0.0, 0.0], abs=1e-14)


def test_label_discs_matches_add_discs_and_keeps_walls():
    import lbm
    from lbm import momentum

    rng = np.random.default_rng(5)
    base = _channel(ny=25, nx=17, left=2, right=15)
    centres = np.column_stack([rng.uniform(0, 17, 9), rng.uniform(-3, 28, 9)])
    radii = rng.uniform(0.2, 3.0, 9)
    labels = momentum.label_discs(base, centres, radii)
    assert np.array_equal(labels == 0, lbm.add_discs(base, centres, radii) != 0)
    assert np.all(labels[base == 0] == momentum.WALL)
    # an overlapped cell goes to the disc it lies deepest in
    two = momentum.label_discs(np.ones((10, 20), np.uint8), [[6.0, 5.0], [10.0, 5.0]], 3.0)
    assert two[4, 7] == 1 and two[4, 8] == 2 and two[4, 3] == 1 and two[4, 12] == 2
    with pytest.raises(ValueError, match="differs"):
        momentum.boundary_forces(np.zeros((9, 25, 17)), labels, base)
    with pytest.raises(ValueError, match="n_obstacles"):
        momentum.boundary_forces(np.zeros((9, 25, 17)), labels, n_obstacles=2)


def test_force_units_follow_the_velocity_scale_of_the_stokes_flow():
    """kT/um from the velocity scale (taichi_capillary.flow) equals rho dx^3 / dt^2 per depth
    (force_to_physical) for the lattice whose dt and density that scale implies:
    dt = dx / s and rho = mu / (nu_lu dx s)."""
    from lbm import momentum
    from taichi_capillary.flow import lattice_force_kt_per_um
    from taichi_capillary.physics import thermal_energy_j

    force_lu, speed_um_s, speed_lu, nu_lu, depth_um, dx_um = 0.02, 0.9, 1.3e-3, 0.2, 7.94, 0.4
    ours = lattice_force_kt_per_um(force_lu, speed_um_s, speed_lu, nu_lu, depth_um)
    scale = speed_um_s * 1e-6 / speed_lu  # m/s per lattice velocity unit
    dx = dx_um * 1e-6
    newtons = momentum.force_to_physical(force_lu, dx, dx / scale,
                                         0.89e-3 / (nu_lu * dx * scale), depth_um * 1e-6)
    assert ours == pytest.approx(newtons / thermal_energy_j() * 1e-6, rel=1e-12)
    assert ours == pytest.approx(0.02 * 0.89e-3 * scale / 0.2 * 7.94e-6 / 4.282e-21 * 1e-6,
                                 rel=1e-3)
