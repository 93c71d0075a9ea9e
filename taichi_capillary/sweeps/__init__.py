"""Phase-diagram sweeps and model transfer (docs/model.md#sweeps): plan, shards, executors, results.

Sits beside ``training`` and ``deployment`` in the layers (it composes them); the thin
scripts in the top-level ``sweeps/`` folder call it.
"""

from taichi_capillary.sweeps.executors import EXECUTORS, ExecutorConfig, run_shards
from taichi_capillary.sweeps.plan import PRESETS, SweepConfig, sweep_config
from taichi_capillary.sweeps.results import collect, load_sweep, wilson_interval
from taichi_capillary.sweeps.shard import run_shard

__all__ = ["EXECUTORS", "PRESETS", "ExecutorConfig", "SweepConfig", "collect", "load_sweep",
           "run_shard", "run_shards", "sweep_config", "wilson_interval"]
