"""Results of a phase-diagram sweep: per-member arrays, per-point statistics, Péclet numbers.

``collect(out)`` reads every shard's ``result.json`` and writes

* ``phase_diagram.h5``: arrays over [radius, speed, member] (success by both rules, cumulative
  reward, equilibrium distance, time to equilibrium, robots within 20 µm, seed, safety
  counters), per point arrays (success probabilities with their 95 % intervals, means, flags),
  the same for run-and-rotate deployed from the members' starts (``heuristic_*``), Péclet
  numbers for water and plasma, the sweep configuration and the code version;
* ``summary.csv``: one row per point and policy (``learned``, then ``run-and-rotate``).

Per point (estimator version 2; ``deployment.metrics`` defines the per-member values):
success probability = members whose deployment reached the rule (>= 8 of 10 robots within
20 µm at some time) / members, with the Wilson score interval (z = 1.96), which holds because
every member is deployed from its own starts (independent trials; ``interval`` says
"wilson"); the sustained rule's probability and interval beside it; cumulative reward = mean
over members of the sum of a member's episode rewards; equilibrium distance = mean over the
successful members of their arrived robots' equilibrium distance (NaN when no member
succeeded; ``successful_members`` counts them); time to equilibrium = mean over the successful
members whose distance settled (``settled_members``); ``equilibrium_distance_all_um`` = mean
over all members of the all-robot distance (version 1's quantity). Safety: robot-step rate =
max(robot wall push-backs, robot displacement caps) / robot-steps, flagged above
``flag_counter_rate``.

Records of version 1 (no ``estimator_version``: success by the median count over the last
quarter, equilibrium over all robots, every member deployed from one shared start) keep
loading: their success goes to the sustained rule, their distance to the all-robot quantity,
the reached rule is NaN, and the interval is "wilson-conditional-on-one-shared-start" (too
narrow for the probability over starts); the safety rate falls back to all particle-steps.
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

SUMMARY_FIELDS = ("policy", "radius_um", "speed_bl", "members", "successes",
                  "success_probability", "ci_low", "ci_high", "sustained_successes",
                  "sustained_probability", "sustained_ci_low", "sustained_ci_high",
                  "cumulative_reward", "equilibrium_distance_um", "time_to_equilibrium_s",
                  "successful_members", "settled_members", "equilibrium_distance_all_um",
                  "pe_t_water", "pe_r_water", "pe_t_plasma", "pe_r_plasma", "wall_pushbacks",
                  "displacement_caps", "robot_step_rate", "flagged", "estimator_version",
                  "interval")
HEURISTIC = "run-and-rotate"
"""The reference policy deployed beside the learned members (``heuristic_*`` arrays)."""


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


MEMBER_FLOATS = ("success", "success_sustained", "cumulative_reward", "equilibrium_distance_um",
                 "time_to_equilibrium_s", "equilibrium_distance_all_um", "robots_within_20um",
                 "max_robots_within_20um", "first_success_s", "arrived_robots",
                 "wall_pushbacks", "displacement_caps", "robot_wall_pushbacks",
                 "robot_displacement_caps", "particle_steps", "robot_steps",
                 "estimator_version")
"""Per-member arrays [radius, speed, member] of ``tabulate`` (``member_*``)."""


def member_values(record: dict[str, Any]) -> dict[str, float]:
    """One member record's values under the version-2 names (version-1 records mapped as the
    module docstring says; what they lack is NaN)."""
    nan = float("nan")
    version = int(record.get("estimator_version", 1))
    counters = record.get("counters", {})
    values = {name: float(record.get(name, nan)) for name in MEMBER_FLOATS}
    values["estimator_version"] = float(version)
    if version == 1:
        values.update(success=nan, success_sustained=float(record["success"]),
                      equilibrium_distance_um=nan, time_to_equilibrium_s=nan,
                      equilibrium_distance_all_um=float(record["equilibrium_distance_um"]))
    for name in ("wall_pushbacks", "displacement_caps", "robot_wall_pushbacks",
                 "robot_displacement_caps"):
        values[name] = float(counters.get(name, nan))
    # records of the first quick run (before particle_steps) counted robot-steps only
    if "particle_steps" not in record and "robot_steps" in record:
        values["particle_steps"] = float(record["robot_steps"])
        values["robot_steps"] = nan
    return values


def _wilson_arrays(successes: np.ndarray, members: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    low, high = np.full(successes.shape, np.nan), np.full(successes.shape, np.nan)
    for index in np.ndindex(*successes.shape):
        low[index], high[index] = wilson_interval(int(successes[index]), int(members[index]))
    return low, high


def point_statistics(arrays: dict[str, np.ndarray], flag_rate: float) -> dict[str, np.ndarray]:
    """Per-point statistics [radius, speed] from per-member arrays [radius, speed, member]."""
    out: dict[str, np.ndarray] = {}
    for prefix, name in (("", "success"), ("sustained_", "success_sustained")):
        flags = arrays[name]
        members = np.sum(np.isfinite(flags), axis=2)
        successes = np.nansum(flags, axis=2).astype(int)
        low, high = _wilson_arrays(successes, members)
        probability = np.where(members > 0, successes / np.maximum(members, 1), np.nan)
        key = "success_probability" if not prefix else "sustained_probability"
        out.update({f"{prefix}successes": successes, key: probability,
                    f"{prefix}ci_low": low, f"{prefix}ci_high": high})
        if not prefix:
            out["members"] = members
    out["members"] = np.maximum(out["members"],
                                np.sum(np.isfinite(arrays["success_sustained"]), axis=2))
    successful = arrays["success"] == 1.0
    out["successful_members"] = successful.sum(axis=2)
    out["equilibrium_distance_um"] = _nanmean(np.where(successful,
                                                       arrays["equilibrium_distance_um"], np.nan))
    settled = np.where(successful, arrays["time_to_equilibrium_s"], np.nan)
    out["time_to_equilibrium_s"] = _nanmean(settled)
    out["settled_members"] = np.sum(np.isfinite(settled), axis=2)
    out["equilibrium_distance_all_um"] = _nanmean(arrays["equilibrium_distance_all_um"])
    out["cumulative_reward"] = _nanmean(arrays["cumulative_reward"])
    out["wall_pushbacks"] = np.nansum(arrays["wall_pushbacks"], axis=2)
    out["displacement_caps"] = np.nansum(arrays["displacement_caps"], axis=2)
    robot_events = np.maximum(np.nansum(arrays["robot_wall_pushbacks"], axis=2),
                              np.nansum(arrays["robot_displacement_caps"], axis=2))
    robot_steps = np.nansum(arrays["robot_steps"], axis=2)
    counted = np.isfinite(arrays["robot_displacement_caps"]).any(axis=2) & (robot_steps > 0)
    # version-1 records (no robot counters): all particles' events over all particle-steps
    fallback = np.maximum(out["wall_pushbacks"], out["displacement_caps"]) / np.maximum(
        np.nansum(arrays["particle_steps"], axis=2), 1)
    out["robot_step_rate"] = np.where(counted, robot_events / np.maximum(robot_steps, 1),
                                      fallback)
    out["flagged"] = out["robot_step_rate"] > flag_rate
    versions = arrays["estimator_version"]
    out["estimator_version"] = np.where(np.isfinite(versions).any(axis=2),
                                        np.nanmin(np.where(np.isfinite(versions), versions,
                                                           np.inf), axis=2), np.nan)
    return out


def tabulate(records: list[dict[str, Any]], sweep: SweepConfig) -> dict[str, np.ndarray]:
    """Per-member arrays [radius, speed, member] and per-point arrays [radius, speed], for the
    learned members and (``heuristic_*``) for run-and-rotate where the records have it."""
    shape = (len(sweep.radii_um), len(sweep.speeds_bl_per_s), sweep.members_per_point)
    arrays = {name: np.full(shape, np.nan) for name in MEMBER_FLOATS}
    heuristic = {name: np.full(shape, np.nan) for name in MEMBER_FLOATS}
    seeds = np.zeros(shape, dtype=np.int64)
    for record in records:
        i = sweep.radii_um.index(float(record["radius_um"]))
        j = sweep.speeds_bl_per_s.index(float(record["speed_bl_per_s"]))
        k = int(record["replicate"])
        seeds[i, j, k] = int(record["seed"])
        for name, value in member_values(record).items():
            arrays[name][i, j, k] = value
        other = record.get("heuristic", {}).get(HEURISTIC)
        if other is not None:
            for name, value in member_values({**record, **other}).items():
                heuristic[name][i, j, k] = value
            heuristic["cumulative_reward"][i, j, k] = np.nan  # nothing is trained
    radius, speed = np.meshgrid(np.asarray(sweep.radii_um), np.asarray(sweep.speeds_bl_per_s),
                                indexing="ij")
    table = {
        **{f"member_{name}": value for name, value in arrays.items()},
        "member_seed": seeds,
        "radius_um": np.asarray(sweep.radii_um),
        "speed_bl_per_s": np.asarray(sweep.speeds_bl_per_s),
        **point_statistics(arrays, sweep.flag_counter_rate),
        **peclet_numbers(radius, speed),
    }
    table["interval"] = _interval_names(table["estimator_version"])
    if np.isfinite(heuristic["success"]).any():
        table.update({f"heuristic_member_{name}": value for name, value in heuristic.items()})
        stats = point_statistics(heuristic, sweep.flag_counter_rate)
        stats["interval"] = _interval_names(stats["estimator_version"])
        table.update({f"heuristic_{name}": value for name, value in stats.items()})
    return table


def _interval_names(versions: np.ndarray) -> np.ndarray:
    return np.where(versions >= 2, "wilson", "wilson-conditional-on-one-shared-start").astype(
        object)


def collect(out: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Write ``phase_diagram.h5`` and ``summary.csv`` of a complete sweep; return the table."""
    from taichi_capillary.config import to_dict

    out = Path(out)
    sweep = load_sweep(out)
    table = tabulate(member_results(out, sweep), sweep)
    with atomic_h5(out / "phase_diagram.h5", to_dict(sweep), seed=sweep.seed) as handle:
        write_table(handle, table)
        handle.attrs["layout"] = "member arrays [radius, speed, member]; point arrays " \
                                 "[radius, speed]"
        handle.attrs["estimators"] = __doc__.split("Per point")[1].strip()
        handle.attrs["code_version"] = code_version()
    write_summary_csv(out / "summary.csv", table)
    return table


def write_table(handle: Any, table: dict[str, np.ndarray]) -> None:
    """The table's arrays as datasets of an open HDF5 file (strings as variable-length)."""
    import h5py

    for name, value in table.items():
        value = np.asarray(value)
        if value.dtype == object:
            handle.create_dataset(name, data=value.astype(str).astype(object),
                                  dtype=h5py.string_dtype())
        else:
            handle.create_dataset(name, data=value)


def write_summary_csv(path: Path, table: dict[str, np.ndarray]) -> None:
    """One row per point for the learned members, then one per point for run-and-rotate
    (where the table has it)."""
    prefixes = [("learned", "")] + ([(HEURISTIC, "heuristic_")]
                                    if "heuristic_success_probability" in table else [])
    shared = ("pe_t_water", "pe_r_water", "pe_t_plasma", "pe_r_plasma")
    with atomic_path(path) as tmp, tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=SUMMARY_FIELDS)
        writer.writeheader()
        for policy, prefix in prefixes:
            for i, radius in enumerate(table["radius_um"]):
                for j, speed in enumerate(table["speed_bl_per_s"]):
                    row: dict[str, Any] = {"policy": policy, "radius_um": float(radius),
                                           "speed_bl": float(speed)}
                    for name in SUMMARY_FIELDS[3:]:
                        value = table[name if name in shared else prefix + name][i, j]
                        if name == "flagged":
                            row[name] = bool(value)
                        elif name == "interval":
                            row[name] = str(value)
                        elif name in ("members", "successes", "sustained_successes",
                                      "successful_members", "settled_members"):
                            row[name] = int(value)
                        else:
                            row[name] = float(value)
                    writer.writerow(row)
