"""Strategy analysis: descriptors of known policies, recovery of known families (k and phenotype
names), determinism, success and size-separation numbers, outputs, figure and bad input.

The synthetic members are real checkpoints whose small actor networks implement a chosen
piecewise-constant policy: logits = L[region] on the four observation regions (o <= -0.1,
-0.1 < o < 0, 0 < o < 0.1, o >= 0.1), built from ReLU steps, with per-member noise on L.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from rl import PopulationActorCritic
from taichi_capillary.analysis import (
    ObservationGrid,
    PhenotypeRules,
    StrategyConfig,
    analyse,
    name_phenotype,
    policy_descriptors,
    read_population,
    rule_descriptor,
    write_strategies,
)
from taichi_capillary.analysis.phenotypes import (
    BROWNIAN_PILOTING,
    GRADIENT_GLIDING,
    RUN_AND_ROTATE_CCW,
    RUN_AND_ROTATE_CW,
    SEARCH_AND_SIT,
    UNNAMED,
    region_masks,
)
from taichi_capillary.config import ConfigError, to_dict
from taichi_capillary.deployment.policies import RunAndRotatePolicy
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.training import TrainConfig

ROOT = Path(__file__).resolve().parent.parent
HIDDEN = (8, 4)
STEEP = 1.0e4
"""Slope of the ReLU steps: a step rises over 1e-4 in o, well inside the grid's spacing."""
THRESHOLDS = (-0.1, 0.0, 0.1)

# action probabilities [LN, SN, SP, LP] x [translate, ccw, cw, idle]
_HI, _LO = 0.85, 0.05
_T, _CCW, _CW, _I = ([_HI, _LO, _LO, _LO], [_LO, _HI, _LO, _LO], [_LO, _LO, _HI, _LO],
                     [_LO, _LO, _LO, _HI])
FAMILIES = {
    RUN_AND_ROTATE_CCW: [_CCW, _CCW, _T, _T],
    RUN_AND_ROTATE_CW: [_CW, _CW, _T, _T],
    BROWNIAN_PILOTING: [_I, _T, [0.1, 0.1, 0.1, 0.7], _T],
    SEARCH_AND_SIT: [[0.1, 0.1, 0.1, 0.7], _T, _T, [0.1, 0.2, 0.1, 0.6]],
    GRADIENT_GLIDING: [_T, [0.5, 0.2, 0.2, 0.1], [0.5, 0.2, 0.2, 0.1], _T],
}
RADII = (0.5, 1.4, 2.2, 3.0)
SPEEDS = (0.5, 2.5)
FAST = {"bootstraps": 10, "permutations": 30, "kmeans_inits": 5, "tsne_iterations": 250}
"""Small resampling counts: the tests check properties, not the precision of the estimates."""


def _region_state(logits: np.ndarray, thresholds=THRESHOLDS, seed: int = 0) -> dict:
    """A member state dict whose actor gives logits[r] on region r (4 x 4)."""
    model = PopulationActorCritic(population=1, observation_dim=1, n_actions=4, hidden=HIDDEN,
                                  seeds=[seed])
    state = model.member_state_dict(0)
    w0 = torch.zeros(1, HIDDEN[0])
    b0 = torch.zeros(1, HIDDEN[0])
    w1 = torch.zeros(HIDDEN[0], HIDDEN[1])
    for j, t in enumerate(thresholds):  # step_j = relu(b(o - t)) - relu(b(o - t) - 1)
        w0[0, 2 * j] = w0[0, 2 * j + 1] = STEEP
        b0[0, 2 * j] = -STEEP * t
        b0[0, 2 * j + 1] = -STEEP * t - 1.0
        w1[2 * j, j], w1[2 * j + 1, j] = 1.0, -1.0
    logits = torch.as_tensor(logits, dtype=torch.float32)
    w2 = torch.zeros(HIDDEN[1], 4)
    for j in range(3):
        w2[j] = logits[j + 1] - logits[j]
    state.update({"actor.weights.0": w0, "actor.biases.0": b0, "actor.weights.1": w1,
                  "actor.biases.1": torch.zeros(1, HIDDEN[1]), "actor.weights.2": w2,
                  "actor.biases.2": logits[0].reshape(1, 4)})
    return state


def _save(path: Path, state: dict, member: int, seed: int, radius: float, speed: float,
          normaliser: dict | None = None) -> Path:
    config = to_dict(TrainConfig(hidden=HIDDEN, task=ChemotaxisConfig(radius_um=radius,
                                                                      speed_bl_per_s=speed)))
    payload = {"state_dict": state, "member": member, "seed": seed, "episode": 10,
               "reward": 1.0, "config": config, "observation_normaliser": normaliser}
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)
    return path


def _population(folder: Path, families: list[str], per_family: int, noise: float = 0.25,
                seed: int = 0, radius_of_family: bool = False) -> list[dict]:
    """Checkpoints of ``per_family`` noisy members of each family in ``folder/checkpoints``;
    returns one record per member (family, radius, speed, seed) in member order."""
    rng = np.random.default_rng(seed)
    records = []
    for f, family in enumerate(families):
        base = np.log(np.asarray(FAMILIES[family]))
        for i in range(per_family):
            member = len(records)
            radius = RADII[f % len(RADII)] if radius_of_family else RADII[i % len(RADII)]
            speed = SPEEDS[(i // len(RADII)) % len(SPEEDS)]
            logits = base + rng.normal(0.0, noise, base.shape)
            _save(folder / "checkpoints" / f"member_{member:03d}.pt",
                  _region_state(logits, seed=member), member, 1000 + member, radius, speed)
            records.append({"family": family, "radius_um": radius, "speed_bl_per_s": speed,
                            "seed": 1000 + member})
    return records


def _config(**values) -> StrategyConfig:
    return StrategyConfig(**{**FAST, **values})


def test_run_and_rotate_descriptor_is_its_rule() -> None:
    grid = ObservationGrid().values()
    descriptor = rule_descriptor(RunAndRotatePolicy(), grid)
    expected = np.zeros((len(grid), 4))
    expected[grid > 0, 0] = 1.0  # translate while the observation is positive
    expected[grid <= 0, 1] = 1.0  # rotate counter-clockwise otherwise
    np.testing.assert_array_equal(descriptor, expected)
    assert name_phenotype(descriptor, grid) == RUN_AND_ROTATE_CCW
    mirrored = descriptor[:, [0, 2, 1, 3]]
    assert name_phenotype(mirrored, grid) == RUN_AND_ROTATE_CW


def test_checkpoint_implementing_run_and_rotate_has_the_rules_descriptor(tmp_path) -> None:
    """A network built to translate for o > 0 and rotate CCW below gives the heuristic's
    descriptor; with an observation normaliser the switch moves to the normaliser's mean."""
    grid = ObservationGrid().values()
    logits = np.log(np.asarray([[1e-9, 1, 1e-9, 1e-9]] * 2 + [[1, 1e-9, 1e-9, 1e-9]] * 2))
    plain = _save(tmp_path / "plain.pt", _region_state(logits), 0, 1, 1.4, 2.5)
    descriptors, _ = policy_descriptors([plain], grid)
    rule = rule_descriptor(RunAndRotatePolicy(), grid)
    np.testing.assert_allclose(descriptors[0], rule, atol=1e-6)
    # through a normaliser (x - 0.5) / 0.1 the network switches at raw o = 0.5
    stats = {"count": 10.0, "mean": [0.5], "variance": [0.01], "clip": 100.0, "eps": 1e-12}
    shifted = _save(tmp_path / "shifted.pt", _region_state(logits), 0, 1, 1.4, 2.5, stats)
    descriptors, _ = policy_descriptors([shifted], grid)
    translate = descriptors[0, :, 0] > 0.5
    np.testing.assert_array_equal(translate, grid > 0.5)


def test_phenotype_rules_name_each_family_and_leave_a_uniform_policy_unnamed() -> None:
    grid = ObservationGrid().values()
    masks = region_masks(grid, PhenotypeRules().small_observation)
    for family, table in FAMILIES.items():
        descriptor = np.zeros((len(grid), 4))
        for region, mask in enumerate(masks):
            descriptor[mask] = table[region]
        assert name_phenotype(descriptor, grid) == family
    assert name_phenotype(np.full((len(grid), 4), 0.25), grid) == UNNAMED


@pytest.mark.parametrize("features", ["probability", "hellinger"])
def test_synthetic_families_give_back_their_number_and_phenotype_names(tmp_path, features
                                                                       ) -> None:
    families = list(FAMILIES)
    records = _population(tmp_path / "run", families, per_family=8)
    config = _config(features=features)
    population = read_population([tmp_path / "run"], config.grid.values())
    analysis = analyse(population, config)
    assert analysis.k == len(families)
    assert set(analysis.clusters["phenotype"]) == set(families)
    truth = np.array([families.index(r["family"]) for r in records])
    from sklearn.metrics import adjusted_rand_score

    assert adjusted_rand_score(truth, analysis.labels) == pytest.approx(1.0)
    for c in range(1, analysis.k + 1):  # each cluster is named after its members' family
        family = {records[i]["family"] for i in np.flatnonzero(analysis.labels == c)}
        assert family == {analysis.clusters["phenotype"][c - 1]}
    assert analysis.stability_ari.min() > 0.9
    assert analysis.reference["nearest_cluster"] == 1 + list(
        analysis.clusters["phenotype"]).index(RUN_AND_ROTATE_CCW)
    best = analysis.curve["k"][np.nanargmax(analysis.curve["silhouette"])]
    assert best == len(families)


def test_analysis_is_deterministic_for_a_seed(tmp_path) -> None:
    _population(tmp_path / "run", list(FAMILIES)[:3], per_family=6, noise=0.6)
    config = _config()
    population = read_population([tmp_path / "run"], config.grid.values())
    first, second = analyse(population, config), analyse(population, config)
    np.testing.assert_array_equal(first.labels, second.labels)
    np.testing.assert_array_equal(first.embedding, second.embedding)
    np.testing.assert_array_equal(first.curve["silhouette"], second.curve["silhouette"])
    np.testing.assert_array_equal(first.stability_ari, second.stability_ari)
    assert first.separation == second.separation
    other = analyse(population, _config(seed=1))  # the seed is used (permutation nulls)
    assert (other.separation["radius"]["null_mean_features"]
            != first.separation["radius"]["null_mean_features"])


def test_separation_by_size_detects_size_specific_but_not_universal_strategies(tmp_path
                                                                               ) -> None:
    families = [RUN_AND_ROTATE_CCW, SEARCH_AND_SIT, GRADIENT_GLIDING]
    config = _config(permutations=50)
    numbers = {}
    for label, by_radius in (("universal", False), ("specific", True)):
        _population(tmp_path / label, families, per_family=8, radius_of_family=by_radius)
        population = read_population([tmp_path / label], config.grid.values())
        numbers[label] = analyse(population, config).separation["radius"]
    assert numbers["specific"]["ami_clusters"] == pytest.approx(1.0)
    assert numbers["specific"]["silhouette_features"] > 0.5
    assert numbers["specific"]["p_features"] < 0.05
    assert abs(numbers["universal"]["ami_clusters"]) < 0.15
    assert numbers["universal"]["silhouette_features"] < 0.1
    assert numbers["universal"]["p_features"] > 0.05


def _sweep(folder: Path, families: list[str], per_family: int, succeed: set[str]) -> list[dict]:
    """A sweep folder of two shards whose result.json says which members succeeded."""
    (folder / "shards").mkdir(parents=True)
    (folder / "sweep.json").write_text("{}")
    all_records = []
    for shard, chosen in enumerate((families[:2], families[2:])):
        train = folder / "shards" / f"shard_{shard:04d}" / "train"
        records = _population(train, chosen, per_family, seed=shard)
        results = [{"point": i % 4, "replicate": i // 4, "seed": r["seed"],
                    "radius_um": r["radius_um"], "speed_bl_per_s": r["speed_bl_per_s"],
                    "success": r["family"] in succeed, "robots_within_20um": 9.0,
                    "equilibrium_distance_um": 12.0 + i, "time_to_equilibrium_s": 60.0,
                    "cumulative_reward": 5.0} for i, r in enumerate(records)]
        (train.parent / "result.json").write_text(json.dumps({"members": results}))
        all_records.extend({**r, "shard": shard, **res} for r, res in zip(records, results,
                                                                            strict=True))
    return all_records


def test_sweep_members_carry_their_results_and_success_per_phenotype(tmp_path) -> None:
    families = [RUN_AND_ROTATE_CCW, SEARCH_AND_SIT, BROWNIAN_PILOTING, GRADIENT_GLIDING]
    records = _sweep(tmp_path / "sweep", families, per_family=6, succeed={RUN_AND_ROTATE_CCW})
    config = _config(permutations=100)
    population = read_population([tmp_path / "sweep"], config.grid.values())
    members = population.members
    np.testing.assert_array_equal(members["shard"], [r["shard"] for r in records])
    np.testing.assert_array_equal(members["seed"], [r["seed"] for r in records])
    np.testing.assert_array_equal(members["equilibrium_distance_um"],
                                  [r["equilibrium_distance_um"] for r in records])
    np.testing.assert_array_equal(members["success"], [float(r["success"]) for r in records])
    analysis = analyse(population, config)
    table = analysis.phenotypes
    rows = {name: i for i, name in enumerate(table["phenotype"])}
    assert set(rows) == set(families)
    assert table["success_fraction"][rows[RUN_AND_ROTATE_CCW]] == 1.0
    assert table["deployed"][rows[RUN_AND_ROTATE_CCW]] == 6
    low, high = (table["success_ci_low"][rows[RUN_AND_ROTATE_CCW]],
                 table["success_ci_high"][rows[RUN_AND_ROTATE_CCW]])
    assert 0.5 < low < 1.0 and high == 1.0  # Wilson interval of 6/6
    assert table["success_fraction"][rows[SEARCH_AND_SIT]] == 0.0
    assert analysis.success_association["p_value"] < 0.05


def test_outputs_are_written_with_configuration_and_code_version(tmp_path) -> None:
    from taichi_capillary.cli import main

    _population(tmp_path / "run", list(FAMILIES), per_family=4)
    out = tmp_path / "out"
    code = main(["analyze", "strategies", str(tmp_path / "run"), "--out", str(out),
                 "--bootstraps", "5", "--permutations", "20", "--k-max", "8"])
    assert code == 0
    with h5py.File(out / "strategies.h5", "r") as handle:
        assert handle.attrs["code_version"]
        assert json.loads(handle.attrs["config"])["k_max"] == 8
        k = int(handle["k"][()])
        n = handle["descriptors"].shape[0]
        assert handle["embedding"].shape == (n, 2)
        assert sorted(set(handle["labels"][...])) == list(range(1, k + 1))
        assert list(handle["silhouette/k"][...]) == list(range(2, 9))
        assert handle["members/radius_um"].shape == (n,)
    with (out / "clusters.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == k
    assert sum(int(r["size"]) for r in rows) == n
    assert {r["phenotype"] for r in rows} == set(FAMILIES)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["k"] == k and summary["code_version"]
    figure = tmp_path / "fig3.png"
    subprocess.run([sys.executable, str(ROOT / "figures" / "fig3_strategies.py"), str(out),
                    "--out", str(figure)], check=True, capture_output=True, timeout=120)
    assert figure.stat().st_size > 10_000


def test_folder_without_checkpoints_is_refused_with_a_clear_error(tmp_path) -> None:
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="no checkpoints/member_"):
        read_population([tmp_path / "run"], ObservationGrid().values())
    (tmp_path / "other").mkdir()
    with pytest.raises(FileNotFoundError, match="neither a training run folder"):
        read_population([tmp_path / "other"], ObservationGrid().values())
    (tmp_path / "sweep" / "shards" / "shard_0000").mkdir(parents=True)
    (tmp_path / "sweep" / "sweep.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="no shard with checkpoints"):
        read_population([tmp_path / "sweep"], ObservationGrid().values())


def test_a_single_policy_is_refused_with_a_clear_error(tmp_path) -> None:
    _population(tmp_path / "run", [RUN_AND_ROTATE_CCW], per_family=1)
    population = read_population([tmp_path / "run"], ObservationGrid().values())
    with pytest.raises(ValueError, match="got 1 policy.*at least 3"):
        analyse(population, _config())


def test_identical_policies_are_refused_with_a_clear_error(tmp_path) -> None:
    _population(tmp_path / "run", [RUN_AND_ROTATE_CCW], per_family=5, noise=0.0)
    population = read_population([tmp_path / "run"], ObservationGrid().values())
    with pytest.raises(ValueError, match="distinct descriptors"):
        analyse(population, _config())


def test_mismatched_sweep_results_are_refused(tmp_path) -> None:
    _sweep(tmp_path / "sweep", [RUN_AND_ROTATE_CCW, SEARCH_AND_SIT, GRADIENT_GLIDING,
                                BROWNIAN_PILOTING], per_family=2, succeed=set())
    path = tmp_path / "sweep" / "shards" / "shard_0001" / "result.json"
    results = json.loads(path.read_text())
    results["members"][0]["seed"] = 7
    path.write_text(json.dumps(results))
    with pytest.raises(ValueError, match="does not belong"):
        read_population([tmp_path / "sweep"], ObservationGrid().values())


@pytest.mark.parametrize(("values", "message"), [
    ({"k_min": 1}, "k_min"), ({"k_max": 1}, "k_max"), ({"features": "weights"}, "features"),
    ({"perplexity": 0.0}, "perplexity"), ({"rules": PhenotypeRules(small_observation=50.0)},
                                          "small_observation"),
    ({"grid": {"points_per_sign": 2}}, "points_per_sign"),
])
def test_invalid_configuration_is_refused(values, message) -> None:
    from taichi_capillary.config import from_mapping

    with pytest.raises(ConfigError, match=message):
        from_mapping(StrategyConfig, values)


def test_write_strategies_is_atomic_and_leaves_no_temporary_files(tmp_path) -> None:
    _population(tmp_path / "run", list(FAMILIES)[:3], per_family=4)
    config = _config()
    population = read_population([tmp_path / "run"], config.grid.values())
    analysis = analyse(population, config)
    paths = write_strategies(analysis, population, config, tmp_path / "out", [tmp_path / "run"])
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(
        p.name for p in paths.values())


def test_only_the_commands_import_the_analysis_package() -> None:
    import ast

    offenders = []
    for path in (ROOT / "taichi_capillary").rglob("*.py"):
        relative = path.relative_to(ROOT / "taichi_capillary")
        if relative.parts[0] in ("analysis", "commands"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(name.startswith("taichi_capillary.analysis") for name in names):
                offenders.append(str(relative))
    for path in (ROOT / "taichi_capillary" / "analysis").rglob("*.py"):
        if "taichi_capillary.commands" in path.read_text():
            offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, f"only taichi_capillary/commands may import the analysis: {offenders}"
