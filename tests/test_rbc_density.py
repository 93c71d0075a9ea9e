"""A uniform density of passive particles stays uniform in the bed's flow.

For an incompressible flow with reflecting walls the uniform density is stationary, so red blood
cells placed uniformly must keep the share of them in any region equal to its share of the fluid.
A flow lookup that is not divergence-free, or a wall treatment that traps or sorts cells, would
move them (last stop's deployments showed the left branches gaining cells; this test shows that
comes from the robots at the source, not from the flow or the walls).
"""

from __future__ import annotations

import numpy as np

from taichi_capillary.config import from_mapping
from taichi_capillary.particles import ParticleEngine, SystemConfig


def test_uniform_red_blood_cells_stay_uniform_in_the_default_flow(default_scene) -> None:
    geometry = default_scene.geometry
    # ten times the default flow: ~20 µm/s peak, 35 s cover ~1.5 passes through the bed
    system = from_mapping(SystemConfig, {"n_robots": 0, "rbc_count": 256,
                                         "robot": {"flow_scale": 1.0}})
    engine = ParticleEngine(system, geometry, default_scene.flow, default_scene.field,
                            n_envs=8)
    engine.reset()
    start_y = engine.position_um.numpy()[..., 1].copy()  # no seam crossed yet
    fluid = geometry.mask > 0
    centres = (np.arange(fluid.shape[1]) + 0.5) * geometry.dx_um
    region = centres < 100.0  # the left branches
    expected = fluid[:, region].sum() / fluid.sum()
    shares = []
    for _ in range(7):
        engine.advance(None, 2500)  # 5 s
        x = engine.position_um.numpy()[..., 0]
        shares.append(float(np.mean(x < 100.0)))
    travelled = np.abs(engine.y_unwrapped_um.numpy() - start_y).mean()
    assert travelled > 150.0, travelled  # the cells did go most of the way round the bed
    # 2,048 cells: a binomial spread of 0.011; allow 3.5 of it around the fluid share
    assert np.max(np.abs(np.array(shares) - expected)) < 0.04, (expected, shares)
