"""Results of a phase-diagram sweep: per-member arrays, per-point statistics, Péclet numbers.

``collect(out)`` reads every shard's ``result.json`` and writes

* ``phase_diagram.h5``: arrays over [radius, speed, member] (success, cumulative reward,
  equilibrium distance, time to equilibrium, robots within 20 µm, seed, safety counters), per
  point arrays (success probability with its 95 % Wilson interval, means, flags), Péclet
  numbers for water and plasma, the sweep configuration and the code version;
* ``summary.csv``: one row per point.

Per point: success probability = successes / members with its Wilson score interval (z = 1.96);
cumulative reward = mean over members of the sum of a member's episode rewards; equilibrium
distance = mean over members; time to equilibrium = mean over the members whose distance
settled (a member whose smoothed distance never entered its band has NaN and is left out; the
count is in ``settled_members``).
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from taichi_capillary.config import from_mapping
from taichi_capillary.io import atomic_h5, atomic_path, code_version
from taichi_capillary.runs import RunFolder
from taichi_capillary.sweeps.plan import SweepConfig
from taichi_capillary.sweeps.shard import shard_complete, shard_folder, shard_run

SUMMARY_FIELDS = ("radius_um", "speed_bl", "members", "successes", "success_probability",
                  "ci_low", "ci_high", "cumulative_reward", "equilibrium_distance_um",
                  "time_to_equilibrium_s", "settled_members", "pe_t_water", "pe_r_water",
                  "pe_t_plasma", "pe_r_plasma", "wall_pushbacks", "displacement_caps",
                  "flagged")


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054
                    ) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (default: 95 %)."""
    if trials <= 0:
        return float("nan"), float("nan")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in [0, trials={trials}], got {successes}")
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact bounds at p = 0 and 1
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def load_sweep(out: str | os.PathLike[str]) -> SweepConfig:
    """The sweep configuration recorded in ``out/sweep.json``."""
    path = Path(out) / "sweep.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: is {out} a sweep folder?")
    return from_mapping(SweepConfig, json.loads(path.read_text())["config"])


def member_results(out: str | os.PathLike[str], sweep: SweepConfig) -> list[dict[str, Any]]:
    """Every member record of a complete sweep (refuses an incomplete one)."""
    shards = sweep.shards()
    missing = [i for i in range(len(shards)) if not shard_complete(out, i)]
    if missing:
        raise RuntimeError(f"{len(missing)} of {len(shards)} shards are not complete "
                           f"(first: {shard_folder(out, missing[0])}); run the sweep again to "
                           f"finish them")
    records = []
    for index in range(len(shards)):
        result = shard_run(out, index).read_json(RunFolder.RESULT)
        records.extend(result["members"])
    return records


def peclet_numbers(radius_um: np.ndarray, speed_bl: np.ndarray) -> dict[str, np.ndarray]:
    """Pe_t and Pe_r for water and plasma on a (radius, speed) mesh."""
    from taichi_capillary.peclet import MEDIA_PA_S, rotational_peclet, translational_peclet

    out = {}
    for medium, viscosity in MEDIA_PA_S.items():
        out[f"pe_t_{medium}"] = np.asarray(translational_peclet(radius_um, speed_bl, viscosity))
        out[f"pe_r_{medium}"] = np.asarray(rotational_peclet(radius_um, speed_bl, viscosity))
    return out


def _nanmean(values: np.ndarray) -> np.ndarray:
    """Mean over the last axis ignoring NaN; NaN (without a warning) where all are NaN."""
    finite = np.isfinite(values)
    count = finite.sum(axis=-1)
    total = np.where(finite, values, 0.0).sum(axis=-1)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def tabulate(records: list[dict[str, Any]], sweep: SweepConfig) -> dict[str, np.ndarray]:
    """Per-member arrays [radius, speed, member] and per-point arrays [radius, speed]."""
    shape = (len(sweep.radii_um), len(sweep.speeds_bl_per_s), sweep.members_per_point)
    names = ("success", "cumulative_reward", "equilibrium_distance_um",
             "time_to_equilibrium_s", "robots_within_20um", "wall_pushbacks",
             "displacement_caps", "particle_steps")
    arrays = {name: np.full(shape, np.nan) for name in names}
    seeds = np.zeros(shape, dtype=np.int64)
    for record in records:
        i = sweep.radii_um.index(float(record["radius_um"]))
        j = sweep.speeds_bl_per_s.index(float(record["speed_bl_per_s"]))
        k = int(record["replicate"])
        seeds[i, j, k] = int(record["seed"])
        for name in names[:5]:
            arrays[name][i, j, k] = float(record[name])
        counters = record.get("counters", {})
        arrays["wall_pushbacks"][i, j, k] = float(counters.get("wall_pushbacks", np.nan))
        arrays["displacement_caps"][i, j, k] = float(counters.get("displacement_caps", np.nan))
        # records of the first quick run (before particle_steps) counted robot-steps only
        arrays["particle_steps"][i, j, k] = float(record.get("particle_steps",
                                                             record.get("robot_steps", np.nan)))
    successes = np.nansum(arrays["success"], axis=2).astype(int)
    members = np.sum(np.isfinite(arrays["success"]), axis=2)
    low = np.zeros(shape[:2])
    high = np.zeros(shape[:2])
    for i, j in np.ndindex(*shape[:2]):
        low[i, j], high[i, j] = wilson_interval(int(successes[i, j]), int(members[i, j]))
    settled = np.sum(np.isfinite(arrays["time_to_equilibrium_s"]), axis=2)
    time_eq = _nanmean(arrays["time_to_equilibrium_s"])
    steps = np.nansum(arrays["particle_steps"], axis=2)
    pushbacks = np.nansum(arrays["wall_pushbacks"], axis=2)
    caps = np.nansum(arrays["displacement_caps"], axis=2)
    rate = np.maximum(pushbacks, caps) / np.maximum(steps, 1)
    radius, speed = np.meshgrid(np.asarray(sweep.radii_um), np.asarray(sweep.speeds_bl_per_s),
                                indexing="ij")
    return {
        **{f"member_{name}": value for name, value in arrays.items()},
        "member_seed": seeds,
        "radius_um": np.asarray(sweep.radii_um),
        "speed_bl_per_s": np.asarray(sweep.speeds_bl_per_s),
        "members": members, "successes": successes,
        "success_probability": successes / np.maximum(members, 1),
        "ci_low": low, "ci_high": high,
        "cumulative_reward": _nanmean(arrays["cumulative_reward"]),
        "equilibrium_distance_um": _nanmean(arrays["equilibrium_distance_um"]),
        "time_to_equilibrium_s": time_eq, "settled_members": settled,
        "wall_pushbacks": pushbacks, "displacement_caps": caps,
        "flagged": rate > sweep.flag_counter_rate,
        **peclet_numbers(radius, speed),
    }


def collect(out: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Write ``phase_diagram.h5`` and ``summary.csv`` of a complete sweep; return the table."""
    from taichi_capillary.config import to_dict

    out = Path(out)
    sweep = load_sweep(out)
    table = tabulate(member_results(out, sweep), sweep)
    with atomic_h5(out / "phase_diagram.h5", to_dict(sweep), seed=sweep.seed) as handle:
        for name, value in table.items():
            handle.create_dataset(name, data=value)
        handle.attrs["layout"] = "member arrays [radius, speed, member]; point arrays " \
                                 "[radius, speed]"
        handle.attrs["estimators"] = __doc__.split("Per point:")[1].strip()
        handle.attrs["code_version"] = code_version()
    write_summary_csv(out / "summary.csv", table)
    return table


def write_summary_csv(path: Path, table: dict[str, np.ndarray]) -> None:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=SUMMARY_FIELDS)
        writer.writeheader()
        for i, radius in enumerate(table["radius_um"]):
            for j, speed in enumerate(table["speed_bl_per_s"]):
                row = {"radius_um": float(radius), "speed_bl": float(speed)}
                for name in SUMMARY_FIELDS[2:]:
                    value = table[name][i, j]
                    row[name] = bool(value) if name == "flagged" else (
                        int(value) if name in ("members", "successes", "settled_members")
                        else float(value))
                writer.writerow(row)
