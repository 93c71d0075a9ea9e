"""``capillary reproduce``: the paper's stages at one scale, every figure, and a report that
puts each figure beside the paper's claim and the number measured here (``runner`` runs the
stages, ``report`` writes ``report.md`` and ``report.html``)."""

from taichi_capillary.reproduce.runner import (
    PRESETS,
    STAGES,
    ReproduceConfig,
    repository_root,
    reproduce,
)

__all__ = ["PRESETS", "STAGES", "ReproduceConfig", "reproduce", "repository_root"]
