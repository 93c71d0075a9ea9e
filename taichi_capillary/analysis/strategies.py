"""Strategy analysis (docs/model.md#analysis, the paper's Figure 3): cluster the trained policies
by what they do, name the clusters, and measure whether strategy depends on the robot or
predicts success.

Steps (``analyse``), each deterministic for ``StrategyConfig.seed``:

1. **Features.** Each policy's descriptor π(a | o) [K, 4] (``descriptors``) flattened to 4K
   numbers: the probabilities themselves (``features = "probability"``, the paper's choice) or
   their square roots (``"hellinger"``: Euclidean distance = √2 × Hellinger distance). The
   features are not standardised: they are probabilities on a common scale, and standardising
   would inflate grid points where the policies barely differ.
2. **k-means with the silhouette criterion** on the features (not on the embedding): for every
   k in [k_min, min(k_max, n − 1, distinct descriptors)], ``KMeans(k, n_init = kmeans_inits,
   random_state = seed)``; k is the one with the largest mean silhouette (the smallest such k on
   a tie). The curve, with Davies-Bouldin and Calinski-Harabasz indices as cross-checks, is
   saved. Clusters are numbered 1 … k by size, largest first (ties: the one holding the earliest
   member first), as in the paper.
3. **Stability.** ``bootstraps`` resamples of the policies with replacement, each clustered again
   with the chosen k (own k-means seed); the resample's centres label all n policies and the
   adjusted Rand index (ARI) against the full-data labels is recorded. Per cluster, the mean over
   bootstraps of its best Jaccard overlap with a bootstrap cluster, both taken over all n
   policies as labelled by the full data and by the resample's centres (after Hennig 2007;
   ≳ 0.75 stable, ≲ 0.5 dissolved).
4. **Embedding.** t-SNE of the features for the picture (scikit-learn, PCA initialisation,
   learning rate "auto", ``random_state = seed``) with perplexity min(``perplexity``,
   max((n − 1)/3, 1)): scikit-learn needs perplexity < n, and 30 is too large for a few dozen
   policies.
5. **Phenotypes.** Per cluster the mean and standard deviation of π(a | o) over its members and a
   phenotype name from the mean by the rules of ``phenotypes`` (thresholds there).
6. **Success per cluster and phenotype** (members with a deployment result): success fraction
   with its 95 % Wilson interval, and the *expected* success of the same members given only
   where they sit on the phase diagram: the mean over the members of the success fraction of the
   other members at their (radius, speed) point (leave-one-out; members alone at their point are
   left out). Observed ≫ expected says the phenotype itself does better; observed ≈ expected says
   its success is that of the robots that adopt it. The association of cluster and success is
   tested with the χ² statistic of the cluster × success table against ``permutations`` random
   permutations of the success flags (p-value (1 + #null ≥ observed)/(1 + permutations)).
7. **Separation by robot size and speed.** The mean silhouette of the radius classes (and of the
   speed classes) in the embedding and in feature space, each with a permutation p-value
   (classes shuffled ``permutations`` times), and the adjusted mutual information between the
   k-means clusters and the classes. Silhouette ≈ 0 (p large) and AMI ≈ 0: the strategies do not
   separate by robot size (the paper's "universal strategies"); silhouette and AMI near 1: each
   size has its own strategy.
"""

from __future__ import annotations

import contextlib
import csv
import inspect
import math
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from taichi_capillary.analysis.descriptors import MEMBER_FIELDS, Population, rule_descriptor
from taichi_capillary.analysis.phenotypes import (
    PHENOTYPES,
    ObservationGrid,
    PhenotypeRules,
    name_phenotype,
    region_probabilities,
)
from taichi_capillary.config import require, to_dict
from taichi_capillary.envs.chemotaxis import ACTION_NAMES

FEATURES = ("probability", "hellinger")
MIN_POLICIES = 3
"""Fewest policies that can be clustered (the silhouette needs 2 <= k <= n - 1)."""
CLUSTER_FIELDS = ("cluster", "size", "phenotype", "mean_radius_um", "mean_speed_bl_per_s",
                  "deployed", "successes", "success_fraction", "success_ci_low",
                  "success_ci_high", "expected_success_at_points", "stability_jaccard",
                  "silhouette")
"""Columns of clusters.csv."""


@dataclass(frozen=True)
class StrategyConfig:
    """The strategy analysis (module docstring)."""

    grid: ObservationGrid = field(default_factory=ObservationGrid)
    """Observation values of the descriptors (``phenotypes`` docstring)."""
    rules: PhenotypeRules = field(default_factory=PhenotypeRules)
    """Thresholds of the phenotype names."""
    features: str = "probability"
    """What k-means and t-SNE see: "probability" (π itself, the paper) or "hellinger" (√π)."""
    k_min: int = 2
    """Smallest number of clusters tried (the silhouette is undefined for k = 1)."""
    k_max: int = 15
    """Largest number of clusters tried (also capped at n − 1 and the distinct descriptors)."""
    kmeans_inits: int = 20
    """k-means++ initialisations per fit (the best inertia is kept)."""
    silhouette_sample_size: int = 5000
    """Silhouettes are exact up to this many policies, estimated on a seeded sample above."""
    perplexity: float = 30.0
    """t-SNE perplexity (the paper's 30), capped at max((n − 1)/3, 1) for few policies."""
    tsne_iterations: int = 1000
    """t-SNE optimisation iterations."""
    bootstraps: int = 100
    """Bootstrap resamples for the stability of the clusters (0: skip)."""
    permutations: int = 200
    """Permutations of the null distributions (separation and success association)."""
    seed: int = 0
    """Seed of k-means, t-SNE, the bootstraps and the permutations."""

    def __post_init__(self) -> None:
        require(self.features in FEATURES,
                f"features must be one of {FEATURES}, got {self.features!r}")
        require(self.k_min >= 2, f"k_min must be at least 2 (the silhouette needs two "
                f"clusters), got {self.k_min}")
        require(self.k_max >= self.k_min,
                f"k_max ({self.k_max}) must be at least k_min ({self.k_min})")
        require(self.kmeans_inits >= 1, f"kmeans_inits must be at least 1, got "
                f"{self.kmeans_inits}")
        require(self.silhouette_sample_size >= 10, "silhouette_sample_size must be at least 10")
        require(self.perplexity > 0, f"perplexity must be positive, got {self.perplexity}")
        require(self.tsne_iterations >= 250,
                f"tsne_iterations must be at least 250 (scikit-learn), got "
                f"{self.tsne_iterations}")
        require(self.bootstraps >= 0, f"bootstraps must be >= 0, got {self.bootstraps}")
        require(self.permutations >= 1, f"permutations must be >= 1, got {self.permutations}")
        require(self.seed >= 0, f"seed must be non-negative, got {self.seed}")
        grid = self.grid.values()
        require(grid[grid > 0].min() < self.rules.small_observation < grid.max(),
                f"rules.small_observation ({self.rules.small_observation}) must lie inside the "
                f"grid's positive values ({grid[grid > 0].min():.3g} … {grid.max():.3g})")


@dataclass(frozen=True)
class StrategyAnalysis:
    """Everything ``analyse`` found; ``write_strategies`` saves it."""

    features: np.ndarray
    """What k-means and t-SNE saw [n, 4K]."""
    k: int
    """The chosen number of clusters."""
    labels: np.ndarray
    """Cluster of every policy [n], 1 … k by size (1 = largest)."""
    curve: dict[str, np.ndarray]
    """k, silhouette, davies_bouldin, calinski_harabasz over the k range."""
    member_silhouette: np.ndarray
    """Silhouette value of every policy at the chosen k [n]."""
    embedding: np.ndarray
    """t-SNE coordinates [n, 2]."""
    perplexity: float
    """Perplexity used for the embedding."""
    stability_ari: np.ndarray
    """ARI of each bootstrap's labels against the full-data labels [bootstraps]."""
    clusters: dict[str, np.ndarray]
    """Per cluster [k]: size, phenotype, mean/std π [k, K, 4], region probabilities,
    success statistics, stability (Jaccard), mean silhouette."""
    phenotypes: dict[str, np.ndarray]
    """Per phenotype present: members, clusters, success statistics."""
    success_association: dict[str, float]
    """χ² of cluster × success and its permutation p-value (NaN when not testable)."""
    separation: dict[str, dict[str, float]]
    """By "radius" and "speed": classes, silhouettes in embedding and feature space with
    permutation p-values, AMI with the clusters."""
    reference: dict[str, Any]
    """The run-and-rotate heuristic: descriptor, nearest cluster, phenotype."""
    notes: tuple[str, ...]
    """What could not be computed and why."""


@contextlib.contextmanager
def _threads(threads: int | None) -> Iterator[None]:
    if threads is None:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=int(threads)):
        yield


def feature_matrix(descriptors: np.ndarray, kind: str) -> np.ndarray:
    """Descriptors [n, K, 4] as k-means/t-SNE features [n, 4K] (``StrategyConfig.features``)."""
    if kind not in FEATURES:
        raise ValueError(f"features must be one of {FEATURES}, got {kind!r}")
    flat = np.asarray(descriptors, dtype=np.float64).reshape(len(descriptors), -1)
    return np.sqrt(np.clip(flat, 0.0, None)) if kind == "hellinger" else flat


def _kmeans(features: np.ndarray, k: int, inits: int, seed: int) -> Any:
    from sklearn.cluster import KMeans

    with warnings.catch_warnings():
        # duplicates (bootstrap resamples) can leave fewer distinct points than k
        warnings.simplefilter("ignore")
        return KMeans(n_clusters=k, n_init=inits, random_state=seed).fit(features)


def _silhouette(features: np.ndarray, labels: np.ndarray, config: StrategyConfig) -> float:
    from sklearn.metrics import silhouette_score

    n_labels = len(np.unique(labels))
    if not 2 <= n_labels <= len(labels) - 1:
        return math.nan
    sample = config.silhouette_sample_size if len(labels) > config.silhouette_sample_size else None
    return float(silhouette_score(features, labels, sample_size=sample,
                                  random_state=config.seed))


def silhouette_curve(features: np.ndarray, config: StrategyConfig
                     ) -> tuple[dict[str, np.ndarray], dict[int, np.ndarray]]:
    """Mean silhouette (and Davies-Bouldin, Calinski-Harabasz) of k-means over the k range,
    and the labels of every k."""
    from sklearn.metrics import calinski_harabasz_score, davies_bouldin_score

    n = len(features)
    distinct = len(np.unique(np.round(features, 12), axis=0))
    k_top = min(config.k_max, n - 1, distinct)
    if k_top < config.k_min:
        raise ValueError(f"cannot cluster {n} policies with {distinct} distinct descriptors "
                         f"into k >= {config.k_min} clusters (k must be <= n - 1 and <= the "
                         "distinct descriptors); analyse more policies or lower k_min")
    ks = np.arange(config.k_min, k_top + 1)
    scores, db, ch, labels = [], [], [], {}
    for k in ks:
        fit = _kmeans(features, int(k), config.kmeans_inits, config.seed)
        labels[int(k)] = fit.labels_
        score = _silhouette(features, fit.labels_, config)
        scores.append(score)
        valid = math.isfinite(score)
        db.append(float(davies_bouldin_score(features, fit.labels_)) if valid else math.nan)
        ch.append(float(calinski_harabasz_score(features, fit.labels_)) if valid else math.nan)
    curve = {"k": ks, "silhouette": np.array(scores), "davies_bouldin": np.array(db),
             "calinski_harabasz": np.array(ch)}
    return curve, labels


def order_by_size(labels: np.ndarray) -> np.ndarray:
    """Labels renumbered 1 … k by cluster size, largest first (ties: earliest member first)."""
    labels = np.asarray(labels)
    values, first, counts = np.unique(labels, return_index=True, return_counts=True)
    order = sorted(range(len(values)), key=lambda i: (-counts[i], first[i]))
    mapping = {values[i]: rank + 1 for rank, i in enumerate(order)}
    return np.array([mapping[v] for v in labels], dtype=np.int64)


def bootstrap_stability(features: np.ndarray, labels: np.ndarray, k: int,
                        config: StrategyConfig) -> tuple[np.ndarray, np.ndarray]:
    """ARI per bootstrap [B] and mean best Jaccard per cluster [k] (clusters 1 … k)."""
    from sklearn.metrics import adjusted_rand_score

    n = len(features)
    rng = np.random.default_rng([config.seed, 1])
    ari, jaccard = [], np.zeros((config.bootstraps, k))
    for b in range(config.bootstraps):
        sample = rng.integers(0, n, n)
        fit = _kmeans(features[sample], k, config.kmeans_inits,
                      int(rng.integers(0, 2**31 - 1)))
        predicted = fit.predict(features)
        ari.append(float(adjusted_rand_score(labels, predicted)))
        for c in range(1, k + 1):
            members = labels == c
            best = 0.0
            for other in np.unique(predicted):
                found = predicted == other
                best = max(best, float((members & found).sum() / (members | found).sum()))
            jaccard[b, c - 1] = best
    mean_jaccard = jaccard.mean(axis=0) if config.bootstraps else np.full(k, np.nan)
    return np.array(ari), mean_jaccard


def embed(features: np.ndarray, config: StrategyConfig) -> tuple[np.ndarray, float]:
    """t-SNE coordinates [n, 2] and the perplexity used."""
    from sklearn.manifold import TSNE

    n = len(features)
    perplexity = float(min(config.perplexity, max((n - 1) / 3.0, 1.0)))
    options: dict[str, Any] = {"n_components": 2, "perplexity": perplexity, "init": "pca",
                               "learning_rate": "auto", "random_state": config.seed}
    iterations = "max_iter" if "max_iter" in inspect.signature(TSNE).parameters else "n_iter"
    options[iterations] = config.tsne_iterations
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        embedding = TSNE(**options).fit_transform(features)
    return np.asarray(embedding, dtype=np.float64), perplexity


def expected_success(members: dict[str, np.ndarray]) -> np.ndarray:
    """Per member: success fraction of the *other* deployed members at its (radius, speed)
    point (NaN when not deployed or alone at its point)."""
    deployed = members["deployed"]
    success = np.nan_to_num(members["success"])
    keys = [(round(float(r), 9), round(float(s), 9))
            for r, s in zip(members["radius_um"], members["speed_bl_per_s"], strict=True)]
    totals: dict[tuple[float, float], list[float]] = {}
    for key, is_deployed, value in zip(keys, deployed, success, strict=True):
        if is_deployed:
            entry = totals.setdefault(key, [0.0, 0.0])
            entry[0] += value
            entry[1] += 1
    expected = np.full(len(keys), np.nan)
    for i, key in enumerate(keys):
        if deployed[i] and totals[key][1] > 1:
            expected[i] = (totals[key][0] - success[i]) / (totals[key][1] - 1)
    return expected


def _success_stats(mask: np.ndarray, members: dict[str, np.ndarray],
                   expected: np.ndarray) -> dict[str, float]:
    chosen = mask & members["deployed"]
    trials = int(chosen.sum())
    successes = int(np.nansum(members["success"][chosen]))
    from taichi_capillary.sweeps.results import wilson_interval

    low, high = wilson_interval(successes, trials)
    values = expected[chosen]
    return {"deployed": trials, "successes": successes,
            "success_fraction": successes / trials if trials else math.nan,
            "success_ci_low": low, "success_ci_high": high,
            "expected_success_at_points": float(np.nanmean(values)) if np.isfinite(
                values).any() else math.nan}


def _chi_square(labels: np.ndarray, success: np.ndarray) -> float:
    clusters = np.unique(labels)
    table = np.array([[np.sum((labels == c) & (success == s)) for s in (0, 1)]
                      for c in clusters], dtype=float)
    expected = table.sum(axis=1, keepdims=True) * table.sum(axis=0, keepdims=True) / table.sum()
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(expected > 0, (table - expected) ** 2 / expected, 0.0)
    return float(terms.sum())


def success_association(labels: np.ndarray, members: dict[str, np.ndarray],
                        config: StrategyConfig, notes: list[str]) -> dict[str, float]:
    """χ² of cluster × success over the deployed members and its permutation p-value."""
    deployed = members["deployed"]
    result = {"deployed": float(deployed.sum()), "chi_square": math.nan, "p_value": math.nan,
              "permutations": float(config.permutations)}
    success = members["success"][deployed]
    if deployed.sum() < 2 or len(np.unique(success)) < 2 or len(np.unique(labels[deployed])) < 2:
        notes.append("success vs cluster not tested: it needs deployed members in two or more "
                     "clusters with both outcomes")
        return result
    observed = _chi_square(labels[deployed], success)
    rng = np.random.default_rng([config.seed, 2])
    null = np.array([_chi_square(labels[deployed], rng.permutation(success))
                     for _ in range(config.permutations)])
    result.update(chi_square=observed,
                  p_value=float((1 + np.sum(null >= observed - 1e-12)) / (1 + len(null))))
    return result


def _class_silhouette(distances: np.ndarray, classes: np.ndarray) -> float:
    from sklearn.metrics import silhouette_score

    if not 2 <= len(np.unique(classes)) <= len(classes) - 1:
        return math.nan
    return float(silhouette_score(distances, classes, metric="precomputed"))


def separation(features: np.ndarray, embedding: np.ndarray, labels: np.ndarray,
               values: np.ndarray, name: str, config: StrategyConfig, notes: list[str],
               stream: int = 3) -> dict[str, float]:
    """How well the classes of ``values`` (radius or speed) separate the policies
    (permutations drawn from the random stream (seed, ``stream``))."""
    from scipy.spatial.distance import pdist, squareform
    from sklearn.metrics import adjusted_mutual_info_score

    _, classes = np.unique(np.round(np.asarray(values, dtype=float), 9), return_inverse=True)
    n_classes = int(classes.max() + 1)
    result = {"classes": float(n_classes)}
    keys = ("silhouette_embedding", "p_embedding", "silhouette_features", "p_features",
            "ami_clusters")
    if not 2 <= n_classes <= len(classes) - 1:
        notes.append(f"separation by {name} not measured: the policies have {n_classes} "
                     f"{name} class(es) (needs 2 … n − 1)")
        return {**result, **{key: math.nan for key in keys}}
    rng = np.random.default_rng([config.seed, stream])
    for space, points in (("embedding", embedding), ("features", features)):
        distances = squareform(pdist(points))
        observed = _class_silhouette(distances, classes)
        null = np.array([_class_silhouette(distances, rng.permutation(classes))
                         for _ in range(config.permutations)])
        result[f"silhouette_{space}"] = observed
        result[f"p_{space}"] = float((1 + np.sum(null >= observed - 1e-12)) / (1 + len(null)))
        result[f"null_mean_{space}"] = float(null.mean())
    result["ami_clusters"] = float(adjusted_mutual_info_score(classes, labels))
    return result


def analyse(population: Population, config: StrategyConfig | None = None,
            threads: int | None = 1) -> StrategyAnalysis:
    """Cluster, embed, name and score the policies of ``population`` (module docstring).

    ``threads`` caps the BLAS/OpenMP threads of scikit-learn (None: its default, all cores)."""
    from sklearn.metrics import silhouette_samples

    from taichi_capillary.deployment.policies import RunAndRotatePolicy

    config = config or StrategyConfig()
    n = population.size
    if n < MIN_POLICIES:
        raise ValueError(f"got {n} polic{'y' if n == 1 else 'ies'}; the strategy analysis "
                         f"needs at least {MIN_POLICIES} (k-means with the silhouette "
                         "criterion needs 2 <= k <= n - 1): train more members or give "
                         "several run and sweep folders together")
    grid = population.grid
    expected_grid = config.grid.values()
    if len(grid) != len(expected_grid) or not np.allclose(grid, expected_grid):
        raise ValueError("the population was read on another observation grid than "
                         "config.grid: read it with read_population(inputs, "
                         "config.grid.values())")
    if population.descriptors.shape[1:] != (len(grid), len(ACTION_NAMES)):
        raise ValueError(f"descriptors have shape {population.descriptors.shape[1:]} per policy, "
                         f"expected ({len(grid)}, {len(ACTION_NAMES)}) for the grid")
    notes = list(population.notes)
    with _threads(threads):
        features = feature_matrix(population.descriptors, config.features)
        curve, all_labels = silhouette_curve(features, config)
        scores = curve["silhouette"]
        if not np.isfinite(scores).any():
            raise ValueError("no k in the range gave a defined silhouette: the policies are "
                             "(nearly) identical, there is nothing to cluster")
        k = int(curve["k"][int(np.nanargmax(scores))])
        labels = order_by_size(all_labels[k])
        member_silhouette = silhouette_samples(features, labels)
        ari, jaccard = (bootstrap_stability(features, labels, k, config) if config.bootstraps
                        else (np.zeros(0), np.full(k, np.nan)))
        embedding, perplexity = embed(features, config)
        members = population.members
        expected = expected_success(members)
        clusters: dict[str, Any] = {
            "cluster": np.arange(1, k + 1), "size": np.zeros(k, dtype=np.int64),
            "mean": np.zeros((k, len(grid), len(ACTION_NAMES))),
            "std": np.zeros((k, len(grid), len(ACTION_NAMES))),
            "region_probabilities": np.zeros((k, 4, len(ACTION_NAMES))),
            "phenotype": np.empty(k, dtype=object), "stability_jaccard": jaccard,
            "mean_radius_um": np.zeros(k), "mean_speed_bl_per_s": np.zeros(k),
            "silhouette": np.zeros(k)}
        stats_names = ("deployed", "successes", "success_fraction", "success_ci_low",
                       "success_ci_high", "expected_success_at_points")
        for name in stats_names:
            clusters[name] = np.zeros(k)
        for c in range(1, k + 1):
            mask = labels == c
            index = c - 1
            block = population.descriptors[mask]
            clusters["size"][index] = int(mask.sum())
            clusters["mean"][index] = block.mean(axis=0)
            clusters["std"][index] = block.std(axis=0)
            clusters["region_probabilities"][index] = region_probabilities(
                clusters["mean"][index], grid, config.rules.small_observation)
            clusters["phenotype"][index] = name_phenotype(clusters["mean"][index], grid,
                                                          config.rules)
            clusters["mean_radius_um"][index] = float(members["radius_um"][mask].mean())
            clusters["mean_speed_bl_per_s"][index] = float(members["speed_bl_per_s"][mask].mean())
            clusters["silhouette"][index] = float(member_silhouette[mask].mean())
            for name, value in _success_stats(mask, members, expected).items():
                clusters[name][index] = value
        for name in ("deployed", "successes"):
            clusters[name] = clusters[name].astype(np.int64)
        member_phenotype = clusters["phenotype"][labels - 1]
        present = [p for p in PHENOTYPES if p in set(member_phenotype)]
        phenotypes: dict[str, Any] = {
            "phenotype": np.array(present, dtype=object),
            "members": np.array([int(np.sum(member_phenotype == p)) for p in present]),
            "clusters": np.array([int(np.sum(clusters["phenotype"] == p)) for p in present])}
        for name in stats_names:
            phenotypes[name] = np.array([_success_stats(member_phenotype == p, members,
                                                        expected)[name] for p in present])
        for name in ("deployed", "successes"):
            phenotypes[name] = phenotypes[name].astype(np.int64)
        association = success_association(labels, members, config, notes)
        separations = {
            "radius": separation(features, embedding, labels, members["radius_um"], "radius",
                                 config, notes, stream=3),
            "speed": separation(features, embedding, labels, members["speed_bl_per_s"],
                                "speed", config, notes, stream=4)}
        heuristic = rule_descriptor(RunAndRotatePolicy(), grid)
        reference_features = feature_matrix(heuristic[None], config.features)[0]
        centres = np.stack([features[labels == c].mean(axis=0) for c in range(1, k + 1)])
        nearest = int(np.argmin(np.linalg.norm(centres - reference_features, axis=1))) + 1
        reference = {"name": "run-and-rotate", "descriptor": heuristic,
                     "phenotype": name_phenotype(heuristic, grid, config.rules),
                     "nearest_cluster": nearest}
    return StrategyAnalysis(
        features=features, k=k, labels=labels, curve=curve, member_silhouette=member_silhouette,
        embedding=embedding, perplexity=perplexity, stability_ari=ari, clusters=clusters,
        phenotypes=phenotypes, success_association=association, separation=separations,
        reference=reference, notes=tuple(notes))


def _stability_summary(ari: np.ndarray) -> dict[str, float]:
    if len(ari) == 0:
        return {"bootstraps": 0, "ari_mean": math.nan, "ari_q05": math.nan, "ari_q95": math.nan}
    return {"bootstraps": len(ari), "ari_mean": float(ari.mean()),
            "ari_q05": float(np.quantile(ari, 0.05)), "ari_q95": float(np.quantile(ari, 0.95))}


def summary(analysis: StrategyAnalysis, population: Population) -> dict[str, Any]:
    """The headline numbers as plain data (summary.json)."""
    clusters, phenotypes = analysis.clusters, analysis.phenotypes
    return {
        "policies": population.size,
        "deployed": int(population.members["deployed"].sum()),
        "k": analysis.k,
        "silhouette_curve": {int(k): float(s) for k, s in zip(
            analysis.curve["k"], analysis.curve["silhouette"], strict=True)},
        "perplexity": analysis.perplexity,
        "stability": _stability_summary(analysis.stability_ari),
        "clusters": [{name: _plain(clusters[name][i]) for name in CLUSTER_FIELDS}
                     for i in range(analysis.k)],
        "phenotypes": [{name: _plain(values[i]) for name, values in phenotypes.items()}
                       for i in range(len(phenotypes["phenotype"]))],
        "success_association": analysis.success_association,
        "separation": analysis.separation,
        "run_and_rotate": {"phenotype": analysis.reference["phenotype"],
                           "nearest_cluster": analysis.reference["nearest_cluster"]},
        "notes": list(analysis.notes),
    }


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_strategies(analysis: StrategyAnalysis, population: Population, config: StrategyConfig,
                     out: str | Path, inputs: Sequence[str | Path]) -> dict[str, Path]:
    """Write ``out/strategies.h5``, ``out/clusters.csv`` and ``out/summary.json`` atomically."""
    import h5py

    from taichi_capillary.io import atomic_h5, atomic_path, code_version, write_json

    out = Path(out)
    text = h5py.string_dtype()
    resolved = {**to_dict(config), "inputs": [str(p) for p in inputs]}
    paths = {"h5": out / "strategies.h5", "csv": out / "clusters.csv",
             "summary": out / "summary.json"}
    with atomic_h5(paths["h5"], config=resolved, seed=config.seed) as handle:
        handle.attrs["k"] = analysis.k
        handle.attrs["perplexity"] = analysis.perplexity
        handle.attrs["features"] = config.features
        handle.attrs["actions"] = list(ACTION_NAMES)
        handle.attrs["notes"] = list(analysis.notes) or [""]
        handle.attrs["clusters"] = "numbered 1 … k by size, largest first"
        handle["observation_grid"] = population.grid
        handle["descriptors"] = population.descriptors
        handle["descriptors"].attrs["meaning"] = "π(a | o) [policy, grid point, action]"
        handle["features"] = analysis.features
        handle["embedding"] = analysis.embedding
        handle["labels"] = analysis.labels
        handle["k"] = analysis.k
        handle["member_silhouette"] = analysis.member_silhouette
        curve = handle.create_group("silhouette")
        for name, values in analysis.curve.items():
            curve[name] = values
        stability = handle.create_group("stability")
        stability["ari"] = analysis.stability_ari
        stability["cluster_jaccard"] = analysis.clusters["stability_jaccard"]
        group = handle.create_group("members")
        for name, values in population.members.items():
            if values.dtype == object:
                group.create_dataset(name, data=[str(v) for v in values], dtype=text)
            else:
                group[name] = values
            group[name].attrs["meaning"] = MEMBER_FIELDS[name]
        group.create_dataset(
            "phenotype", dtype=text,
            data=[str(p) for p in analysis.clusters["phenotype"][analysis.labels - 1]])
        group["phenotype"].attrs["meaning"] = "phenotype of the member's cluster"
        for title, table in (("clusters", analysis.clusters), ("phenotypes", analysis.phenotypes)):
            group = handle.create_group(title)
            for name, values in table.items():
                if np.asarray(values).dtype == object:
                    group.create_dataset(name, data=[str(v) for v in values], dtype=text)
                else:
                    group[name] = values
        handle["clusters/region_probabilities"].attrs["regions"] = ["LN", "SN", "SP", "LP"]
        group = handle.create_group("success_association")
        for name, value in analysis.success_association.items():
            group.attrs[name] = value
        for name, values in analysis.separation.items():
            group = handle.create_group(f"separation/{name}")
            for key, value in values.items():
                group.attrs[key] = value
        group = handle.create_group("reference/run_and_rotate")
        group["descriptor"] = analysis.reference["descriptor"]
        group.attrs["phenotype"] = analysis.reference["phenotype"]
        group.attrs["nearest_cluster"] = analysis.reference["nearest_cluster"]
    with atomic_path(paths["csv"]) as tmp:
        with tmp.open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(CLUSTER_FIELDS)
            for i in range(analysis.k):
                row = []
                for name in CLUSTER_FIELDS:
                    value = _plain(analysis.clusters[name][i])
                    row.append(f"{value:.6g}" if isinstance(value, float) else value)
                writer.writerow(row)
    write_json(paths["summary"], {**summary(analysis, population), "config": resolved,
                                  "code_version": code_version()})
    return paths
