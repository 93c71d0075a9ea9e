"""``capillary reproduce``: every stage of the paper at one scale, every figure, one report.

Stages run as subprocesses of the project's own commands (so each has its log, its exit code
and a command line a reader can run again): the phase-diagram sweep and the model transfer
(``sweeps/*.py``), the strategy analysis and a deployment with recorded particles
(``capillary analyze strategies``, ``capillary deploy``), and the blocking and unblocking
applications (``taichi_capillary.applications``, imported inside their subprocess: missing or
failing, the report says so and the other stages still run). Figures are drawn by the scripts
in the checkout's ``figures/`` folder (run with this Python from the repository root; they are
not installed with the package) and by ``capillary movie``.

A stage is complete when its folder holds the stage's ``REPRODUCE_COMPLETE.json`` (written by
this module after the stage succeeded) or, for the sweeps, the outputs of a finished sweep;
complete stages are not run again, so an interrupted reproduction continues where it stopped.
``reuse`` points a stage at an existing folder (e.g. a quick sweep made earlier), which is then
read in place and never written to.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taichi_capillary.config import require
from taichi_capillary.io import code_version, write_json
from taichi_capillary.reproduce.report import (
    FIGURE_STAGES,
    claims,
    render_html,
    render_markdown,
)
from taichi_capillary.reproduce.stages import PRESETS, STAGES
from taichi_capillary.runs import RunFolder
from taichi_capillary.sweeps.shard import shard_complete

FIGURES = len(FIGURE_STAGES)
"""Figures and movies drawn (``figure_commands``)."""
MARKER = "REPRODUCE_COMPLETE.json"
"""Written into a stage's folder when the stage succeeded."""
DEPLOY_DURATION_S = {"tiny": 4.0, "quick": 600.0, "paper": 1800.0}
"""Simulated time of the deployment behind Figure 1 and the movie."""
TRANSFER_POINT = (1.4, 2.5)
"""(radius µm, speed bl/s) of the transferred policy: the paper's training setup."""


def repository_root() -> Path:
    """The checkout holding ``figures/`` and ``sweeps/`` (they are not installed)."""
    root = Path(__file__).resolve().parents[2]
    for folder in ("figures", "sweeps"):
        if not (root / folder).is_dir():
            raise FileNotFoundError(
                f"{root / folder} is missing: capillary reproduce runs the sweep and figure "
                "scripts of a source checkout; install with 'pip install -e .' from a clone of "
                "the repository")
    return root


@dataclass(frozen=True)
class ReproduceConfig:
    """A reproduction: which scale, where, how the sweeps run, what is reused."""

    preset: str = "quick"
    """Scale: "tiny" (tests, minutes), "quick" (about 1.5 h on 2 cores), "paper"."""
    executor: str = "local"
    """Executor of the phase-diagram sweep: local, ray or slurm."""
    workers: int | None = None
    """Shards at once (sweep) for the local executor; None: the sweep's default (one per
    core, one thread each)."""
    threads: int | None = None
    """CPU threads per process (None: the commands' defaults)."""
    reuse: Mapping[str, str] = field(default_factory=dict)
    """Stage name -> an existing complete folder used in place (never written to)."""
    skip: tuple[str, ...] = ()
    """Stages not run (reported as skipped)."""
    deploy_duration_s: float | None = None
    """Deployment behind Figure 1 and the movie; None: ``DEPLOY_DURATION_S[preset]``."""
    movie_seconds: float = 8.0
    """Length of the movie (GIF at ``movie_fps``)."""
    movie_fps: int = 10
    """Frames per second of the movie."""

    def __post_init__(self) -> None:
        require(self.preset in PRESETS, f"preset must be one of {PRESETS}, got {self.preset!r}")
        unknown = sorted((set(self.reuse) | set(self.skip)) - set(STAGES))
        require(not unknown, f"unknown stage(s) {unknown}: the stages are {STAGES}")
        for stage, folder in self.reuse.items():
            require(Path(folder).is_dir(), f"--reuse {stage}={folder}: no such folder")
        require(self.workers is None or self.workers >= 1,
                f"workers must be at least 1 (or None: one per core), got {self.workers}")
        require(self.movie_seconds > 0 and self.movie_fps >= 1,
                "movie_seconds must be positive and movie_fps at least 1")

    @property
    def duration_s(self) -> float:
        return self.deploy_duration_s or DEPLOY_DURATION_S[self.preset]


@dataclass
class Step:
    """One stage or figure: its command, where it writes, and what happened."""

    name: str
    folder: Path
    command: list[str] | None = None
    status: str = "pending"
    """pending, done, reused, complete (found done), failed, skipped, missing inputs."""
    seconds: float | None = None
    message: str = ""
    code_version: str = ""

    def record(self) -> dict[str, Any]:
        return {"name": self.name, "folder": str(self.folder), "status": self.status,
                "command": shlex.join(self.command) if self.command else None,
                "seconds": self.seconds, "message": self.message,
                "code_version": self.code_version}


def _python() -> list[str]:
    return [sys.executable]


def _capillary() -> list[str]:
    return [sys.executable, "-m", "taichi_capillary.cli"]


def _workers(config: ReproduceConfig) -> list[str]:
    return [] if config.workers is None else ["--workers", str(config.workers)]


def _threads(config: ReproduceConfig) -> list[str]:
    return [] if config.threads is None else ["--threads", str(config.threads)]


def sweep_complete(folder: Path) -> bool:
    """A phase-diagram sweep folder whose shards are all complete and collected."""
    info = folder / "sweep.json"
    if not (folder / "phase_diagram.h5").exists() or not info.exists():
        return False
    shards = json.loads(info.read_text()).get("shards")
    return isinstance(shards, int) and all(shard_complete(folder, i) for i in range(shards))


def stage_complete(stage: str, folder: Path) -> bool:
    if (folder / MARKER).exists():
        return True
    if stage == "phase_diagram":
        return sweep_complete(folder)
    if stage == "transfer":
        return (folder / "phase_diagram.h5").exists() and (folder / "transfer.json").exists()
    if stage == "strategies":
        return (folder / "strategies.h5").exists() and (folder / "summary.json").exists()
    return False


def sweep_members(folder: Path) -> list[dict[str, Any]]:
    """Member records of a sweep (point, radius, speed, success, ...) with their checkpoints."""
    members = []
    for result in sorted(folder.glob("shards/shard_*/result.json")):
        records = json.loads(result.read_text())["members"]
        train = RunFolder(result.parent).child("train")
        for index, record in enumerate(records):  # record k is population member k
            checkpoint = train.member_checkpoint(index)
            if checkpoint.exists():
                members.append({**record, "checkpoint": str(checkpoint)})
    return members


def choose_transfer_checkpoint(folder: Path) -> str:
    """A successful member nearest the paper's training point (any member if none
    succeeded): the policy transferred across the grid."""
    members = sweep_members(folder)
    if not members:
        raise FileNotFoundError(f"{folder} has no trained members (shards/*/result.json)")

    def distance(m: dict[str, Any]) -> float:
        return (abs(m["radius_um"] - TRANSFER_POINT[0]) / TRANSFER_POINT[0]
                + abs(m["speed_bl_per_s"] - TRANSFER_POINT[1]) / TRANSFER_POINT[1])

    return min(members, key=lambda m: (not m.get("success"), distance(m)))["checkpoint"]


def choose_showcase_checkpoint(folder: Path) -> str:
    """The successful member with the smallest equilibrium distance (else the smallest of all):
    the policy of Figure 1 and the movie."""
    members = sweep_members(folder)
    if not members:
        raise FileNotFoundError(f"{folder} has no trained members (shards/*/result.json)")
    def key(m: dict[str, Any]) -> tuple[bool, float]:
        value = float(m.get("equilibrium_distance_um", math.inf))
        if not math.isfinite(value):  # no arrived robots (version 2): the all-robot value
            value = float(m.get("equilibrium_distance_all_um", math.inf))
        return (not m.get("success"), value if math.isfinite(value) else math.inf)

    return min(members, key=key)["checkpoint"]


def _application_command(kind: str, preset: str, folder: Path, threads: int | None,
                         ) -> list[str]:
    code = ("from taichi_capillary.runtime import init_taichi; "
            f"init_taichi('cpu', threads={threads!r}); "
            f"from taichi_capillary.applications.{kind} import {kind}_preset, run_{kind}; "
            f"run_{kind}({kind}_preset({preset!r}), {str(folder)!r}, progress=False)")
    return [*_python(), "-c", code]


def stage_commands(config: ReproduceConfig, folders: dict[str, Path],
                   ) -> dict[str, Callable[[], list[str]]]:
    """Each stage's command line (built when the stage runs: later stages read earlier ones)."""
    root = repository_root()
    p = config.preset
    sweep_extra = ["--members", "2"] if p == "tiny" else []  # the analysis needs >= 3 policies
    return {
        "phase_diagram": lambda: [*_python(), str(root / "sweeps" / "phase_diagram.py"),
                                  "--preset", p, *sweep_extra, "--executor", config.executor,
                                  *_workers(config), *_threads(config),
                                  "--no-progress", "--out", str(folders["phase_diagram"])],
        "transfer": lambda: [*_python(), str(root / "sweeps" / "transfer.py"), "--preset", p,
                             "--checkpoint",
                             choose_transfer_checkpoint(folders["phase_diagram"]),
                             *_threads(config), "--no-progress", "--out",
                             str(folders["transfer"])],
        "strategies": lambda: [*_capillary(), "analyze", "strategies",
                               str(folders["phase_diagram"]), *_threads(config), "--out",
                               str(folders["strategies"])],
        "deployment": lambda: [*_capillary(), "deploy", "--checkpoint",
                               choose_showcase_checkpoint(folders["phase_diagram"]),
                               "--duration-s", f"{config.duration_s:g}", "--record-every-s",
                               "1", "--record-particles-every-s", "1", *_threads(config),
                               "--no-progress", "--out", str(folders["deployment"])],
        "blocking": lambda: _application_command("blocking", p, folders["blocking"],
                                                 config.threads),
        "unblocking": lambda: _application_command("unblocking", p, folders["unblocking"],
                                                   config.threads),
    }


def figure_commands(config: ReproduceConfig, folders: dict[str, Path], figures: Path,
                    usable: set[str]) -> list[tuple[str, list[str], list[str]]]:
    """(figure file, the stages it needs, command) for every figure and the movie; ``usable``
    are the stages whose outputs exist."""
    script = repository_root() / "figures"
    f = {k: str(v) for k, v in folders.items()}
    commands = {
        "fig1_system.png": [*_python(), str(script / "fig1_system.py"), f["deployment"]],
        "fig2_phase_diagram.png": [*_python(), str(script / "fig2_phase_diagram.py"),
                                   f["phase_diagram"]],
        "fig2_transfer.png": [*_python(), str(script / "fig2_transfer.py"), f["transfer"],
                              "--trained", f["phase_diagram"]],
        "fig2_peclet.png": [*_python(), str(script / "fig2_peclet.py"), f["phase_diagram"]],
        "fig3_strategies.png": [*_python(), str(script / "fig3_strategies.py"),
                                f["strategies"]],
        "fig4_applications.png": [*_python(), str(script / "fig4_applications.py"),
                                  f["blocking"],
                                  *([f["unblocking"]] if "unblocking" in usable else [])],
        "movie.gif": [*_capillary(), "movie", f["deployment"]],
    }
    movie = ["--fps", str(config.movie_fps), "--seconds", f"{config.movie_seconds:g}",
             "--no-progress"]
    return [(name, list(FIGURE_STAGES[name]),
             [*command, "--out", str(figures / name), *(movie if name == "movie.gif" else [])])
            for name, command in commands.items()]


def _run(step: Step, log: Path, environment: dict[str, str]) -> None:
    """Run ``step.command`` from the repository root, its output appended to ``log``."""
    start = time.perf_counter()
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a") as handle:
        handle.write(f"$ {shlex.join(step.command or [])}\n")
        handle.flush()
        result = subprocess.run(step.command, cwd=repository_root(), stdout=handle,
                                stderr=subprocess.STDOUT, env=environment, check=False)
    step.seconds = time.perf_counter() - start
    if result.returncode == 0:
        step.status, step.message = "done", ""
    else:
        tail = log.read_text().strip().splitlines()[-3:]
        step.status = "failed"
        step.message = f"exit code {result.returncode}: " + " / ".join(tail)


def reproduce(config: ReproduceConfig, out: str | Path, progress: bool = True,
              ) -> dict[str, Any]:
    """Run (or continue) the reproduction into ``out``; write ``report.md``, ``report.html``
    and ``reproduce.json``; return the record."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    folders = {stage: Path(config.reuse.get(stage, out / stage)) for stage in STAGES}
    environment = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    if config.threads is not None:
        environment["TI_NUM_THREADS"] = str(config.threads)
    version = code_version()
    commands = stage_commands(config, folders)
    steps: dict[str, Step] = {}
    figures = out / "figures"
    bar = tqdm(total=len(STAGES) + FIGURES, disable=not progress, desc="reproduce",
               unit="step", dynamic_ncols=True)
    for stage in STAGES:
        step = steps[stage] = Step(stage, folders[stage])
        bar.set_postfix_str(stage)
        if stage in config.skip:
            step.status = "skipped"
        elif stage in config.reuse:
            step.status, step.message = "reused", f"existing folder {folders[stage]}"
            step.code_version = _folder_version(folders[stage])
        elif stage_complete(stage, folders[stage]):
            step.status = "complete"
            marker = folders[stage] / MARKER
            if marker.exists():
                previous = json.loads(marker.read_text())
                step.command, step.seconds = previous.get("command"), previous.get("seconds")
                step.code_version = previous.get("code_version", "")
            step.command = step.command and shlex.split(step.command)
        else:
            try:
                step.command = commands[stage]()
            except (FileNotFoundError, KeyError, ValueError) as error:
                step.status, step.message = "missing inputs", str(error)
            else:
                _run(step, out / "logs" / f"{stage}.log", environment)
                step.code_version = version
                if step.status == "done":
                    write_json(folders[stage] / MARKER, step.record())
        bar.update()
    usable = {s for s, step in steps.items()
              if step.status in ("done", "reused", "complete")}
    for name, needs, command in figure_commands(config, folders, figures, usable):
        step = steps[name] = Step(name, figures / name, command)
        bar.set_postfix_str(name)
        missing = [s for s in needs if s not in usable]
        if missing:
            step.status = "missing inputs"
            step.message = "needs the stage(s) " + ", ".join(missing)
        elif figure_current(figures / name, [folders[s] for s in needs]):
            step.status, step.message = "complete", "newer than its inputs"
        else:
            _run(step, out / "logs" / "figures.log", environment)
            step.code_version = version
        bar.update()
    bar.close()
    record = {"preset": config.preset, "code_version": version,
              "config": {"preset": config.preset, "executor": config.executor,
                         "workers": config.workers, "threads": config.threads,
                         "reuse": dict(config.reuse), "skip": list(config.skip),
                         "deploy_duration_s": config.duration_s,
                         "movie_seconds": config.movie_seconds, "movie_fps": config.movie_fps},
              "steps": {name: step.record() for name, step in steps.items()}}
    write_json(out / "reproduce.json", record)
    sections = claims(record, folders)
    from taichi_capillary.io import atomic_path

    for name, text in (("report.md", render_markdown(record, sections)),
                       ("report.html", render_html(record, sections))):
        with atomic_path(out / name) as tmp:
            tmp.write_text(text)
    return record


OUTPUTS = ("phase_diagram.h5", "transfer.json", "strategies.h5", "deploy.h5", "summary.json")
"""Files whose times say when a stage folder last changed (besides ``MARKER``)."""


def figure_current(figure: Path, inputs: list[Path]) -> bool:
    """A figure that exists and is newer than every output of the stages it reads."""
    if not figure.exists():
        return False
    drawn = figure.stat().st_mtime
    for folder in inputs:
        for name in (MARKER, *OUTPUTS):
            path = folder / name
            if path.exists() and path.stat().st_mtime > drawn:
                return False
    return True


def _folder_version(folder: Path) -> str:
    for name in ("sweep.json", "transfer.json", "summary.json"):
        path = folder / name
        if path.exists():
            try:
                return str(json.loads(path.read_text()).get("code_version", ""))
            except json.JSONDecodeError:
                return ""
    return ""
