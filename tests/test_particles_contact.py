"""Contacts of the largest, fastest robots of the phase-diagram grid (a = 3 µm at 5 bl/s).

docs/model.md#particles: any softening of the WCA force must stay stronger than the largest swim
force, so swimmers stop at the distance where the WCA force balances their swim force, instead of
passing through each other or sinking into a wall. The balance distance and its thermal spread
are computed here from the WCA formula and the physical constants, not taken from the engine.
"""

import math
import warnings

import numpy as np
import pytest
import torch
from scipy.optimize import brentq

from taichi_capillary.geometry import Geometry
from taichi_capillary.particles import (
    ContactForceWarning,
    ParticleConfig,
    ParticleEngine,
    SystemConfig,
)

KT_J = 1.380649e-23 * 310.15
VISCOSITY_PA_S = 0.89e-3
RADIUS_UM = 3.0
SPEED_BL_PER_S = 5.0
N_ENVS = 16
N_STEPS = 200


def _swim_force_kt_per_um(radius_um: float, speed_bl_per_s: float) -> float:
    """F = gamma_t v / kT in kT/µm, with gamma_t = 6 pi mu a and v = n 2a."""
    speed_m_per_s = speed_bl_per_s * 2 * radius_um * 1e-6
    return 6 * math.pi * VISCOSITY_PA_S * radius_um * 1e-6 * speed_m_per_s / KT_J * 1e-6


def _wca_force(r: float, cutoff: float) -> float:
    """-V'(r) of WCA with V0 = kT and sigma = cutoff 2^(-1/6), in kT/µm."""
    s6 = (cutoff * 2 ** (-1 / 6) / r) ** 6
    return 24.0 / r * (2 * s6 * s6 - s6)


def _balance_and_spread(cutoff: float, force: float) -> tuple[float, float]:
    """Where the WCA force equals ``force``, and the thermal spread of the distance there.

    The distance r obeys dr = m mu (F_wca(r) - F) dt + sqrt(2 m D dt) xi (m = 2 for a pair,
    1 against a wall, mu = D / kT), so it is Boltzmann-distributed in V(r) + F r: its spread
    is 1 / sqrt(V''(r)) (kT = 1) whatever m.
    """
    sigma = cutoff * 2 ** (-1 / 6)
    balance = brentq(lambda r: _wca_force(r, cutoff) - force, 0.5 * sigma, cutoff)
    h = 1e-6
    stiffness = -(_wca_force(balance + h, cutoff) - _wca_force(balance - h, cutoff)) / (2 * h)
    return balance, 1.0 / math.sqrt(stiffness)


def _engine(geometry, n_robots: int) -> ParticleEngine:
    config = SystemConfig(n_robots=n_robots, rbc_count=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the defaults (a = 1.4 µm) are not the point here
        engine = ParticleEngine(config, geometry, None, None, N_ENVS)
    engine.set_env_parameters(radius_um=RADIUS_UM, speed_bl_per_s=SPEED_BL_PER_S,
                              seed=torch.arange(50, 50 + N_ENVS))
    engine.reset()
    return engine


def test_head_on_robots_stop_where_wca_force_balances_swim_force(taichi_cpu):
    engine = _engine(None, 2)  # open box, no flow, thermal noise on
    cutoff = 2 * RADIUS_UM
    sigma = cutoff * 2 ** (-1 / 6)
    swim = _swim_force_kt_per_um(RADIUS_UM, SPEED_BL_PER_S)
    balance, spread = _balance_and_spread(cutoff, swim)
    assert swim == pytest.approx(352.6, rel=1e-3)
    assert balance / sigma == pytest.approx(0.749, abs=2e-3)  # "about 0.75 sigma"
    engine.position_um[:, 0] = torch.tensor([90.0, 90.0], dtype=torch.float64)
    engine.position_um[:, 1] = torch.tensor([97.0, 90.0], dtype=torch.float64)  # 1 µm apart
    engine.orientation_rad[:, 0] = 0.0  # facing each other
    engine.orientation_rad[:, 1] = math.pi
    engine.positions_changed()
    actions = torch.zeros((N_ENVS, 2), dtype=torch.int32)
    closest = np.full(N_ENVS, np.inf)
    for _ in range(N_STEPS):
        engine.advance(actions, 1)
        gap = (engine.position_um[:, 1] - engine.position_um[:, 0]).norm(dim=-1).numpy()
        closest = np.minimum(closest, gap)
    # contact after ~17 steps, then pressed together near the balance distance; the minimum
    # over 16 x 180 steps of thermal fluctuations lies a few spreads (0.03 µm) below it
    print(f"balance {balance:.3f} µm = {balance / sigma:.3f} sigma, spread {spread:.3f} µm, "
          f"closest {closest.min():.3f} .. {closest.max():.3f} µm")
    assert np.all(closest > balance - 6 * spread), "the robots pushed deeper than the balance"
    assert np.all(closest < balance + 2 * spread), "the robots never reached contact"
    assert int(engine.counters["displacement_caps"].sum()) == 0


def test_robot_swimming_into_flat_wall_stops_where_wca_force_balances_swim_force(taichi_cpu):
    dx = 0.4
    mask = np.zeros((64, 60), dtype=np.uint8)
    mask[:, 10:50] = 1  # wall surfaces at x = 4 µm and x = 20 µm
    engine = _engine(Geometry(mask, dx), 1)
    swim = _swim_force_kt_per_um(RADIUS_UM, SPEED_BL_PER_S)
    balance, spread = _balance_and_spread(RADIUS_UM, swim)
    sigma_wall = RADIUS_UM * 2 ** (-1 / 6)
    assert balance / sigma_wall == pytest.approx(0.788, abs=2e-3)
    assert balance / RADIUS_UM == pytest.approx(0.70, abs=5e-3)  # the review's "about 0.70a"
    wall_x = 10 * dx
    engine.position_um[:, 0] = torch.tensor([wall_x + RADIUS_UM + 1.0, 12.8],
                                            dtype=torch.float64)
    engine.orientation_rad[:, 0] = math.pi  # straight at the left wall
    engine.positions_changed()
    actions = torch.zeros((N_ENVS, 1), dtype=torch.int32)
    closest = np.full(N_ENVS, np.inf)
    for _ in range(N_STEPS):
        engine.advance(actions, 1)
        closest = np.minimum(closest, engine.position_um[:, 0, 0].numpy() - wall_x)
    print(f"balance {balance:.3f} µm = {balance / sigma_wall:.3f} sigma_w, spread {spread:.3f} "
          f"µm, closest {closest.min():.3f} .. {closest.max():.3f} µm")
    assert np.all(closest > balance - 6 * spread), "the robot sank deeper than the balance"
    assert np.all(closest < balance + 2 * spread), "the robot never reached the wall"
    assert int(engine.counters["wall_pushbacks"].sum()) == 0
    assert int(engine.counters["displacement_caps"].sum()) == 0


def test_default_held_force_exceeds_largest_swim_force_of_the_grid():
    # docs/model.md#particles: the grid's largest swimmer is a = 3 µm at 5 bl/s; RBCs have
    # a = 1.5 µm
    fraction = SystemConfig().force_extrapolation_fraction
    swim = _swim_force_kt_per_um(3.0, 5.0)
    for cutoff in (6.0, 4.5, 3.0):  # robot-robot, robot-RBC, robot-wall
        sigma = cutoff * 2 ** (-1 / 6)
        held = _wca_force(fraction * sigma, cutoff)
        assert held > 2 * swim, f"cutoff {cutoff} µm: held {held:.0f} vs swim {swim:.0f} kT/µm"


def test_engine_warns_when_swim_force_exceeds_held_force_and_says_what_to_change(taichi_cpu):
    dx = 0.4
    mask = np.zeros((64, 60), dtype=np.uint8)
    mask[:, 10:50] = 1
    geometry = Geometry(mask, dx)
    old = SystemConfig(n_robots=2, rbc_count=1, force_extrapolation_fraction=0.8)
    engine = ParticleEngine(old, geometry, None, None, 3)  # a = 1.4 µm at 2.5 bl/s: fine
    with pytest.warns(ContactForceWarning, match="force_extrapolation_fraction") as record:
        engine.set_env_parameters(radius_um=torch.tensor([1.4, 3.0, 3.0]),
                                  speed_bl_per_s=torch.tensor([5.0, 2.5, 5.0]))
    message = str(record[0].message)
    assert record[0].filename == __file__  # points at the caller
    # the worst env: a = 3 µm at 5 bl/s, F = 353 kT/µm; a queue of the 2 robots loads the
    # robot-robot contact with F against a held 142, the wall and the RBC with 2 F = 705
    # against 284 and 189
    assert "2 of 3 env(s)" in message and "radius 3 µm at 5 body lengths/s" in message
    for number in ("F = 353 kT/µm", "353 kT/µm on a held 142 kT/µm (robot-robot)",
                   "705 kT/µm on a held 189 kT/µm (robot-RBC)",
                   "705 kT/µm on a held 284 kT/µm (robot-wall)", "queue of its 2 robots"):
        assert number in message
    suggested = float(message.split("force_extrapolation_fraction to ")[1].split()[0])
    assert 0.7 < suggested < 0.8
    fixed = SystemConfig(n_robots=2, rbc_count=1, force_extrapolation_fraction=suggested)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the suggested value silences it; so does the default
        for config in (fixed, SystemConfig(n_robots=2, rbc_count=1)):
            engine = ParticleEngine(config, geometry, None, None, 3)
            engine.set_env_parameters(radius_um=torch.tensor([1.4, 3.0, 3.0]),
                                      speed_bl_per_s=torch.tensor([5.0, 2.5, 5.0]))
    with pytest.warns(ContactForceWarning, match="robot-robot") as record:
        ParticleEngine(SystemConfig(n_robots=2, rbc_count=0, force_extrapolation_fraction=0.8,
                                    robot=ParticleConfig(radius_um=3.0, speed_bl_per_s=3.0)),
                       None, None, None, 1)
    assert record[0].filename == __file__
    assert "robot-wall" not in str(record[0].message)  # the open box has no walls


def test_engine_warns_when_a_queue_of_robots_overloads_a_held_contact(taichi_cpu):
    """The rule (``ParticleEngine.queue_loads``): all n robots of an env pushing in single
    file load the head's contact (wall, RBC, blockage) with n F and the robot-robot contact
    behind it with (n - 1) F. At the default hold (0.7 sigma: 872 kT/µm robot-robot, 1163
    robot-RBC, 1744 robot-wall for a = 3 µm) a queue of 3 robots at 5 bl/s (F = 353 kT/µm)
    holds, 4 overload the robot-robot contact (1058 kT/µm), 5 also the wall (1763 kT/µm)."""
    dx = 0.5
    mask = np.zeros((64, 60), dtype=np.uint8)
    mask[:, 10:50] = 1
    robot = ParticleConfig(radius_um=RADIUS_UM, speed_bl_per_s=SPEED_BL_PER_S)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ParticleEngine(SystemConfig(n_robots=3, rbc_count=1, robot=robot),
                       Geometry(mask, dx), None, None, 1)
    for n_robots, weak in ((4, ("robot-robot",)), (5, ("robot-robot", "robot-wall"))):
        with pytest.warns(ContactForceWarning) as record:
            ParticleEngine(SystemConfig(n_robots=n_robots, rbc_count=0, robot=robot),
                           Geometry(mask, dx), None, None, 1)
        message = str(record[0].message)
        assert f"a queue of its {n_robots} robots in single file" in message
        load = (n_robots - 1) * _swim_force_kt_per_um(RADIUS_UM, SPEED_BL_PER_S)
        assert f"{load:.0f} kT/µm on a held 872 kT/µm (robot-robot)" in message
        assert all(f"({name})" in message for name in weak), message
        assert ("robot-wall" in message) == ("robot-wall" in weak)
        suggested = float(message.split("force_extrapolation_fraction to ")[1].split()[0])
        assert 0.6 < suggested < 0.7
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            ParticleEngine(SystemConfig(n_robots=n_robots, rbc_count=0, robot=robot,
                                        force_extrapolation_fraction=suggested),
                           Geometry(mask, dx), None, None, 1)
