"""Output files: atomic writes and the provenance every output carries (docs/model.md#files)."""

from __future__ import annotations

import contextlib
import functools
import json
import os
import subprocess
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from taichi_capillary import __version__


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """Package version plus the git commit (and ``-dirty``) when run from a checkout.

    Read once per process (the code a process runs is the code it loaded at its start), so
    writing many outputs does not start two git processes each."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        return f"{__version__}+g{commit}{'-dirty' if dirty else ''}"
    except (OSError, subprocess.SubprocessError):
        return __version__


def array_digest(array: np.ndarray) -> str:
    """A short content hash of an array (e.g. a geometry mask), for matching inputs."""
    import hashlib

    data = np.ascontiguousarray(array)
    digest = hashlib.sha256(data.tobytes())
    digest.update(f"{data.dtype.str}{data.shape}".encode())
    return digest.hexdigest()[:16]


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot serialise {type(value).__name__} to JSON")


def to_json(data: Any) -> str:
    """JSON text for configuration attributes (numpy scalars and paths allowed)."""
    return json.dumps(data, default=_json_default, sort_keys=True)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; renamed onto ``path`` if the block succeeds."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    umask = os.umask(0)
    os.umask(umask)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the usual mode
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_h5(
    path: str | os.PathLike[str],
    config: Mapping[str, Any] | None = None,
    seed: int | None = None,
) -> Iterator[h5py.File]:
    """Open a new HDF5 file for writing that appears at ``path`` only when complete.

    The file gets the attributes ``config`` (JSON), ``code_version``, ``seed`` (if given) and
    ``array_layout`` = "[j, i], row j = 0 at the bottom (y up)".
    """
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as handle:
            handle.attrs["config"] = to_json(dict(config or {}))
            handle.attrs["code_version"] = code_version()
            if seed is not None:
                handle.attrs["seed"] = int(seed)
            handle.attrs["array_layout"] = "[j, i], row j = 0 at the bottom (y up)"
            yield handle


def write_json(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, default=_json_default, indent=2, sort_keys=True) + "\n")
