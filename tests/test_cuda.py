"""The CUDA paths: the particle engine against the NumPy reference on the GPU, and a two-episode
training on CUDA. Both build engines with the default ``layout="auto"``, which on CUDA is the
particle-parallel layout (``particles/parallel.py``: one thread per particle,
``STEPS_PER_LAUNCH_CUDA`` steps per launch); the placement at a reset keeps the env loop (one
thread block of 32 envs, one loop iteration per env). The environment layout on CUDA is checked
against the CPU in tests/test_particles_layout.py.

Marked ``cuda``: skipped without a CUDA GPU (tests/conftest.py). Each check runs in a
subprocess that initialises Taichi on CUDA, so the CPU session of the other tests is left alone;
the default bed's flow comes from the session's CPU solve through the flow cache.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

pytestmark = pytest.mark.cuda

TESTS = Path(__file__).resolve().parent


def _run(script: str, timeout: int = 900) -> None:
    result = subprocess.run([sys.executable, "-c", textwrap.dedent(script)],
                            capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-8000:]


def test_engine_steps_match_numpy_reference_on_cuda() -> None:
    # The same checks as the CPU tests of tests/test_particles_engine.py, on device="cuda".
    _run(f"""
        import sys
        sys.path.insert(0, {str(TESTS)!r})
        from taichi_capillary.runtime import init_taichi
        assert init_taichi("cuda") == "cuda"
        import test_particles_engine as engine_tests
        engine = engine_tests._crowded_engine(None, device="cuda")
        assert engine.position_um.device.type == "cuda" and engine._block == 32
        assert engine._spread == 1
        engine_tests.check_contacts_walls_flow_and_caps(device="cuda")
        engine_tests.check_substeps_match_reference(device="cuda")
        for skin in (2.0, 0.3):
            engine_tests.check_steps_across_neighbour_list_rebuilds(skin, device="cuda")
        engine_tests.check_open_box_with_passive_rotation(device="cuda")
    """)


def _flow_cache(default_scene, root: Path, monkeypatch) -> None:
    """A flow cache (for this test and its subprocesses) holding the session's default solve."""
    from taichi_capillary.flow import save_flow
    from taichi_capillary.scene import cached_flow_path

    monkeypatch.setenv("TAICHI_CAPILLARY_CACHE", str(root))
    save_flow(cached_flow_path(default_scene.geometry, default_scene.config.depth_um),
              default_scene.flow)


def test_two_episode_training_on_cuda_learns_and_writes_cpu_checkpoints(
        default_scene, tmp_path, monkeypatch) -> None:
    _flow_cache(default_scene, tmp_path / "cache", monkeypatch)
    out = tmp_path / "run"
    _run(f"""
        import torch
        from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
        from taichi_capillary.runtime import init_taichi
        from taichi_capillary.scene import build_scene
        from taichi_capillary.training import TrainConfig, Trainer
        assert init_taichi("cuda") == "cuda"
        scene = build_scene(progress=False)
        task = ChemotaxisConfig(n_robots=3, decisions_per_episode=4, system={{"rbc_count": 4}})
        config = TrainConfig(population=2, episodes=2, seed=5, checkpoint_every_episodes=1,
                             task=task)
        trainer = Trainer(config, {str(out)!r}, scene, device="cuda")
        assert trainer.env.engine.position_um.device.type == "cuda"
        before = {{k: v.clone() for k, v in trainer.model.state_dict().items()}}
        trainer.train(progress=False)
        after = trainer.model.state_dict()
        assert all(v.device.type == "cuda" for v in after.values())
        assert trainer.observation.device.type == "cuda"
        for member in range(2):  # each member's parameters were updated twice
            assert any(not torch.equal(before[k][member], after[k][member]) for k in after)
    """)
    assert (out / "COMPLETE").exists()
    with (out / "metrics.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [(int(r["episode"]), int(r["member"])) for r in rows] == [(0, 0), (0, 1), (1, 0),
                                                                    (1, 1)]
    for row in rows:
        for key in ("reward", "policy_loss", "value_loss", "entropy", "approx_kl",
                    "clip_fraction"):
            assert math.isfinite(float(row[key])), (key, row)
        assert float(row["reward"]) >= 0.0  # rewards are max(0, o)
        assert 0.0 < float(row["entropy"]) <= math.log(4) + 1e-6
    # Checkpoints and resume state hold CPU tensors: they load on a machine without a GPU.
    from taichi_capillary.deployment.policies import load_checkpoints
    from taichi_capillary.training import read_train_state

    paths = sorted((out / "checkpoints").glob("member_*.pt"))
    assert len(paths) == 2
    for path in paths:
        payload = torch.load(path, map_location=None, weights_only=False)
        assert all(v.device.type == "cpu" for v in payload["state_dict"].values()), path
    model, _ = load_checkpoints(paths)
    logits = model.actor(torch.zeros(2, 3, 1))
    assert logits.shape == (2, 3, 4) and torch.isfinite(logits).all()
    state = read_train_state(out / "state" / "train_state.pt", device="cpu")
    assert state["episode"] == 2
    for saved in state["action_generators"] + state["update_generators"]:
        assert saved.device.type == "cpu" and saved.dtype == torch.uint8
