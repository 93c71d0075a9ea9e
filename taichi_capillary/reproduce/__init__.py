"""``capillary reproduce``: the paper's stages at one scale, every figure, and a report that
puts each figure beside the paper's claim and the number measured here (``runner`` runs the
stages, ``report`` writes ``report.md`` and ``report.html``)."""

from taichi_capillary.reproduce.stages import PRESETS, STAGES

__all__ = ["PRESETS", "STAGES", "ReproduceConfig", "reproduce", "repository_root"]


def __getattr__(name: str):
    # the runner imports the sweep stack (and with it torch and Taichi): only on first use
    if name in ("ReproduceConfig", "reproduce", "repository_root"):
        from taichi_capillary.reproduce import runner

        return getattr(runner, name)
    raise AttributeError(f"module 'taichi_capillary.reproduce' has no attribute {name!r}")
