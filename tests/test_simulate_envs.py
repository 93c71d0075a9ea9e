"""``capillary simulate --envs N``: the environments are independent samples of the physics."""

import math

import h5py
import numpy as np

from taichi_capillary.cli import main

KT_J = 1.380649e-23 * 310.15
VISCOSITY_PA_S = 0.89e-3


def test_simulate_envs_are_independent_free_rotational_diffusion(tmp_path, taichi_cpu):
    # idle robots in an open box (no walls, no flow, no RBCs): each orientation is free
    # rotational diffusion, so <cos(theta(t) - theta(0))> = exp(-D_r t)
    radius_um = 0.5
    n_envs, n_robots = 256, 4
    out = tmp_path / "traj.h5"
    code = main(["simulate", "--geometry", "open:200x184.13", "--flow", "none",
                 "--robots", str(n_robots), "--rbc-count", "0", "--radius-um", str(radius_um),
                 "--policy", "idle", "--duration-s", "1.3", "--record-every-s", "0.13",
                 "--envs", str(n_envs), "--seed", "11", "--no-progress", "--out", str(out)])
    assert code == 0
    with h5py.File(out) as handle:
        time_s = handle["time_s"][...]
        theta = handle["orientation_rad"][...]  # [frame, env, particle]
        position = handle["position_um"][...]
    assert theta.shape == (11, n_envs, n_robots)
    # D_r = kT / (8 pi mu a^3), computed here from the constants, not taken from the engine
    d_r = KT_J / (8 * math.pi * VISCOSITY_PA_S * (radius_um * 1e-6) ** 3)
    assert 1.4 < d_r < 1.6  # about 1.53 1/s: D_r t runs from 0.2 to 2.0
    checked = []
    for frame in range(1, len(time_s)):
        cosine = np.cos(theta[frame] - theta[0])
        # envs are the independent samples (robots of one env share its seed; averaging them
        # first keeps the standard error valid even if they were correlated)
        per_env = cosine.mean(axis=1)
        mean = per_env.mean()
        standard_error = per_env.std(ddof=1) / math.sqrt(n_envs)
        expected = math.exp(-d_r * time_s[frame])
        checked.append(d_r * time_s[frame])
        assert abs(mean - expected) < 3 * standard_error, (
            f"t = {time_s[frame]:.2f} s: <cos> = {mean:.4f} +- {standard_error:.4f}, "
            f"exp(-D_r t) = {expected:.4f}")
    assert min(abs(x - 1.0) for x in checked) < 0.02  # one check at D_r t close to 1
    # no two environments share a trajectory (not even their starts)
    trajectories = np.concatenate([position.transpose(1, 0, 2, 3).reshape(n_envs, -1),
                                   theta.transpose(1, 0, 2).reshape(n_envs, -1)], axis=1)
    assert len(np.unique(trajectories, axis=0)) == n_envs
    starts = position[0].reshape(n_envs, -1)
    assert len(np.unique(starts, axis=0)) == n_envs
