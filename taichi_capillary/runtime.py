"""Taichi initialisation. Nothing in the package calls ``ti.init`` at import time.

``current_arch`` reads Taichi's live runtime, so a Taichi that the user initialised with a plain
``ti.init`` is seen (and reused) as well as one from :func:`init_taichi`; the particle engine
calls :func:`init_taichi` itself when it finds Taichi not initialised.
"""

from __future__ import annotations

import taichi as ti

_state: dict[str, str] = {}


def cuda_available() -> bool:
    """Whether Taichi can use a CUDA device here (checked without initialising Taichi)."""
    try:
        import torch

        return bool(torch.cuda.is_available())
    except Exception:  # noqa: BLE001 - any failure means no usable CUDA
        return False


def resolve_arch(arch: str) -> str:
    """Map ``auto|cpu|cuda`` to ``cpu`` or ``cuda``; ``auto`` picks cuda when present."""
    if arch not in ("auto", "cpu", "cuda"):
        raise ValueError(f"arch must be auto, cpu or cuda, not {arch!r}")
    if arch == "auto":
        return "cuda" if cuda_available() else "cpu"
    return arch


def _running_arch() -> str | None:
    """The arch of Taichi's live runtime in this process, however it was initialised
    (``init_taichi`` or a plain ``ti.init``): "cpu" (x64 or arm64), "cuda", another Taichi
    arch name (e.g. "vulkan"), or None when Taichi is not initialised."""
    try:
        from taichi.lang import impl

        if impl.get_runtime().prog is None:
            return None
        arch = impl.current_cfg().arch
    except Exception:  # noqa: BLE001 - a Taichi without these internals: trust init_taichi
        return _state.get("arch")
    if arch in (ti.x64, ti.arm64):
        return "cpu"
    if arch == ti.cuda:
        return "cuda"
    return str(getattr(arch, "name", arch))


def init_taichi(arch: str = "auto", threads: int | None = None, debug: bool = False) -> str:
    """Initialise Taichi once per process and return the arch in use ("cpu" or "cuda").

    A second call with the same arch (and no explicit thread count) is a no-op, also when the
    user initialised Taichi with ``ti.init`` on that arch; asking for a different arch or
    thread count after Taichi is initialised re-initialises it (all existing fields are lost),
    which only tests should do.
    ``threads`` limits CPU threads (None: Taichi's default, all cores).
    """
    resolved = resolve_arch(arch)
    running = _running_arch()
    key = f"{resolved}/{threads}/{debug}"
    if running == resolved and _state.get("key") == key:
        return resolved
    if running == resolved and threads is None and not debug:
        return resolved  # already running on this arch; re-initialising would drop all fields
    kwargs: dict = {"arch": ti.cuda if resolved == "cuda" else ti.cpu, "debug": debug,
                    "log_level": ti.WARN, "offline_cache": True}
    if threads is not None and resolved == "cpu":
        kwargs["cpu_max_num_threads"] = int(threads)
    ti.init(**kwargs)
    _state["key"] = key
    _state["arch"] = resolved
    return resolved


CPU_TASK_ITEMS = 512
"""Iterations per task of a parallel loop on Taichi's CPU backend (measured with 1.7.4: a loop
of up to 512 iterations runs on one thread, 700 iterations split 512 + 188, whatever
``ti.loop_config(block_dim=...)`` asks for)."""


def env_loop_spread(arch: str) -> int:
    """Loop iterations per environment in an env-parallel kernel so that each of Taichi's CPU
    tasks holds one environment (``CPU_TASK_ITEMS`` on the CPU, 1 on a GPU)."""
    return CPU_TASK_ITEMS if arch == "cpu" else 1


def current_arch() -> str | None:
    """The arch Taichi runs on in this process ("cpu" or "cuda"; another Taichi arch name if
    the user chose one with ``ti.init``), whether ``init_taichi`` or a plain ``ti.init``
    initialised it; None when Taichi is not initialised."""
    return _running_arch()


def torch_device() -> str:
    """The torch device matching Taichi's arch (tensors shared zero-copy must live there)."""
    return "cuda" if current_arch() == "cuda" else "cpu"
