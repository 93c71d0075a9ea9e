"""Taichi initialisation: the engine works however (or whether) the user initialised Taichi.

Each case runs in a fresh interpreter, since Taichi's runtime is per process.
"""

import subprocess
import sys
import textwrap

import pytest

from taichi_capillary.particles import ParticleEngine, SystemConfig
from taichi_capillary.particles import engine as engine_module

_USER_TI_INIT = textwrap.dedent("""
    import taichi as ti
    ti.init(arch=ti.cpu)  # the usual Taichi way, not taichi_capillary.runtime.init_taichi
    user = ti.field(ti.f32, shape=3)
    user[1] = 7.0
    import pytest, torch
    from taichi_capillary.particles import ParticleEngine, SystemConfig
    from taichi_capillary.runtime import current_arch, env_loop_spread, init_taichi, torch_device
    assert current_arch() == "cpu" and torch_device() == "cpu", current_arch()
    assert env_loop_spread(current_arch()) == 512
    config = SystemConfig(n_robots=3, rbc_count=2, open_box_width_um=20.0,
                          open_box_height_um=20.0)
    engine = ParticleEngine(config, None, None, None, 2)
    engine.reset()
    start = engine.position_um.clone()
    engine.advance(torch.zeros((2, 3), dtype=torch.int32), 20)
    assert torch.isfinite(engine.position_um).all()
    assert not torch.equal(engine.position_um, start)
    assert init_taichi("cpu") == "cpu"  # reuses the user's Taichi instead of re-initialising
    assert user[1] == 7.0  # the user's field survived
    # a torch device that differs from the user's arch is still a clear error
    with pytest.raises(ValueError, match="does not match Taichi's arch 'cpu'"):
        ParticleEngine(config, None, None, None, 1, device="cuda")
    print("ok")
""")

_NO_INIT_GYM = textwrap.dedent("""
    import numpy as np
    from taichi_capillary.envs.adapters import ChemotaxisGymEnv
    from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
    from taichi_capillary.field import FieldConfig, compute_field
    from taichi_capillary.geometry import Geometry
    from taichi_capillary.scene import Scene, SceneConfig

    class Flow:  # the engine reads these two attributes of a FlowField
        dx_um = 0.4
        velocity = np.zeros((64, 40, 2), dtype=np.float32)

    Flow.velocity[:, 8:32, 1] = -1.0
    mask = np.zeros((64, 40), dtype=np.uint8)
    mask[:, 8:32] = 1  # a straight channel 9.6 µm wide, 25.6 µm high
    geometry = Geometry(mask, 0.4)
    source = ((8.0, 20.0),)
    field = compute_field(geometry, FieldConfig(sources_um=source, upscale=2))
    scene = Scene(geometry=geometry, flow=Flow(), field=field,
                  config=SceneConfig(sources_um=source, upscale=2))
    config = ChemotaxisConfig(decisions_per_episode=2)
    env = ChemotaxisGymEnv(scene=scene, config=config)  # nobody initialised Taichi
    observation, info = env.reset(seed=3)
    assert observation.shape == (1,)
    for action in (0, 1, 0):
        observation, reward, terminated, truncated, info = env.step(action)
        assert np.isfinite(observation).all() and reward >= 0.0
    from taichi_capillary.runtime import current_arch
    assert current_arch() == "cpu"
    print("ok")
""")


def _run(script: str) -> None:
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("ok")


def test_engine_accepts_taichi_initialised_with_ti_init():
    _run(_USER_TI_INIT)


def test_gym_adapter_runs_in_a_fresh_process_without_taichi_init():
    _run(_NO_INIT_GYM)


def test_engine_refuses_a_device_or_arch_that_does_not_match_taichi(taichi_cpu, monkeypatch):
    config = SystemConfig(n_robots=1, rbc_count=0)
    # as after a user's ti.init(arch=ti.cuda) (no GPU needed to check the message)
    monkeypatch.setattr(engine_module, "current_arch", lambda: "cuda")
    with pytest.raises(ValueError, match="device 'cpu' does not match Taichi's arch 'cuda'"):
        ParticleEngine(config, None, None, None, 1, device="cpu")
    monkeypatch.setattr(engine_module, "current_arch", lambda: "vulkan")
    with pytest.raises(ValueError, match=r"needs the cpu or cuda arch: .*ti.init\(arch=ti.cpu\)"):
        ParticleEngine(config, None, None, None, 1, device="cpu")
