"""Names of ``capillary reproduce``'s presets and stages (no imports: the command line reads
them to build its ``--help`` without loading the sweep stack)."""

PRESETS = ("tiny", "quick", "paper")
"""Scales of ``capillary reproduce`` (the sweep presets of ``sweeps/plan.py``)."""
STAGES = ("phase_diagram", "transfer", "strategies", "deployment", "blocking", "unblocking")
"""Stages in the order they run."""
