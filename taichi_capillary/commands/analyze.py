"""``capillary analyze``: analyses of trained policies (``analyze strategies``)."""

from __future__ import annotations

import argparse
import math
import tomllib
from pathlib import Path

from taichi_capillary.commands._common import add_group, formatter


def register(subparsers) -> None:
    _, group = add_group(subparsers, "analyze", "analyses of trained policies")
    parser = group.add_parser(
        "strategies",
        help="cluster trained policies by behaviour and name their phenotypes (Figure 3)",
        description=(
            "Evaluate every member checkpoint of the given training run folders and "
            "phase-diagram sweep folders on a fixed grid of observations (its action "
            "probabilities pi(a | o)), cluster these descriptors with k-means (k chosen by the "
            "mean silhouette over a range of k), test the clusters' stability by bootstrap "
            "(adjusted Rand index), embed them with t-SNE (PCA initialisation), name each "
            "cluster's phenotype (Run-and-Rotate CW/CCW, Brownian Piloting, Search-and-Sit, "
            "Gradient Gliding, unnamed), and measure success per cluster and phenotype and the "
            "separation of the policies by robot size and speed. Writes DIR/strategies.h5, "
            "DIR/clusters.csv and DIR/summary.json; draw them with figures/fig3_strategies.py. "
            "Thresholds and estimators: taichi_capillary/analysis/phenotypes.py and "
            "strategies.py."
        ),
        formatter_class=formatter(),
    )
    parser.add_argument("inputs", nargs="+", type=Path, metavar="RUN_OR_SWEEP",
                        help="training run folders (capillary train --out) and sweep folders "
                        "(sweeps/phase_diagram.py --out)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--config", type=Path,
                        help="TOML file with StrategyConfig values (grid, rules, k range, ...)")
    parser.add_argument("--seed", type=int, help="seed of k-means, t-SNE, bootstraps (default: 0)")
    parser.add_argument("--k-min", type=int, help="smallest k tried (default: 2)")
    parser.add_argument("--k-max", type=int, help="largest k tried (default: 15)")
    parser.add_argument("--perplexity", type=float,
                        help="t-SNE perplexity (default: 30, capped at (n - 1)/3)")
    parser.add_argument("--bootstraps", type=int, help="bootstrap resamples (default: 100)")
    parser.add_argument("--permutations", type=int,
                        help="permutations of the null distributions (default: 200)")
    parser.add_argument("--features", choices=["probability", "hellinger"],
                        help="what is clustered: the probabilities or their square roots "
                        "(default: probability)")
    parser.add_argument("--threads", type=int, default=1,
                        help="CPU threads for scikit-learn and torch")
    parser.set_defaults(func=run_strategies)


def _config(args: argparse.Namespace):
    from taichi_capillary.analysis import StrategyConfig
    from taichi_capillary.config import from_mapping

    values = {}
    if args.config is not None:
        if not args.config.exists():
            raise FileNotFoundError(f"config file {args.config} does not exist")
        with args.config.open("rb") as handle:
            values = tomllib.load(handle)
    return from_mapping(StrategyConfig, values, seed=args.seed, k_min=args.k_min,
                        k_max=args.k_max, perplexity=args.perplexity,
                        bootstraps=args.bootstraps, permutations=args.permutations,
                        features=args.features)


def _interval(low: float, high: float) -> str:
    return "n/a" if math.isnan(low) else f"[{low:.2f}, {high:.2f}]"


def run_strategies(args: argparse.Namespace) -> int:
    import torch

    from taichi_capillary.analysis import analyse, read_population, summary, write_strategies

    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be at least 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    config = _config(args)
    population = read_population(args.inputs, config.grid.values())
    analysis = analyse(population, config, threads=args.threads)
    paths = write_strategies(analysis, population, config, args.out, args.inputs)
    numbers = summary(analysis, population)
    for note in numbers["notes"]:
        print(f"note: {note}")
    print(f"{numbers['policies']} policies ({numbers['deployed']} with a deployment result); "
          f"k = {numbers['k']} (largest mean silhouette); t-SNE perplexity "
          f"{numbers['perplexity']:.3g}")
    print("silhouette: " + ", ".join(f"k={k}: {s:.3f}"
                                     for k, s in numbers["silhouette_curve"].items()))
    stability = numbers["stability"]
    if stability["bootstraps"]:
        print(f"bootstrap ARI ({stability['bootstraps']} resamples): mean "
              f"{stability['ari_mean']:.3f}, 5-95 % [{stability['ari_q05']:.3f}, "
              f"{stability['ari_q95']:.3f}]")
    print(f"{'cluster':>7} {'size':>4} {'phenotype':<19} {'a_um':>5} {'n_bl/s':>6} "
          f"{'success':>11} {'95% CI':>13} {'expected':>8} {'jaccard':>7}")
    for row in numbers["clusters"]:
        success = (f"{row['successes']}/{row['deployed']}" if row["deployed"] else "-")
        print(f"{row['cluster']:>7} {row['size']:>4} {row['phenotype']:<19} "
              f"{row['mean_radius_um']:>5.2f} {row['mean_speed_bl_per_s']:>6.2f} "
              f"{success:>11} {_interval(row['success_ci_low'], row['success_ci_high']):>13} "
              f"{row['expected_success_at_points']:>8.2f} {row['stability_jaccard']:>7.2f}")
    print("phenotypes:")
    for row in numbers["phenotypes"]:
        success = (f"{row['successes']}/{row['deployed']} = {row['success_fraction']:.2f} "
                   f"{_interval(row['success_ci_low'], row['success_ci_high'])}, expected at "
                   f"its points {row['expected_success_at_points']:.2f}"
                   if row["deployed"] else "no deployment results")
        print(f"  {row['phenotype']:<19} {row['members']:>4} members in {row['clusters']} "
              f"cluster(s); success {success}")
    association = numbers["success_association"]
    if not math.isnan(association["p_value"]):
        print(f"success vs cluster: chi2 = {association['chi_square']:.2f}, permutation p = "
              f"{association['p_value']:.3f}")
    for name, values in numbers["separation"].items():
        if math.isnan(values["silhouette_embedding"]):
            continue
        print(f"separation by {name} ({int(values['classes'])} classes): silhouette "
              f"{values['silhouette_embedding']:.3f} in the embedding (p = "
              f"{values['p_embedding']:.3f}), {values['silhouette_features']:.3f} in feature "
              f"space (p = {values['p_features']:.3f}); AMI with the clusters "
              f"{values['ami_clusters']:.3f}")
    print(f"the run-and-rotate heuristic is {numbers['run_and_rotate']['phenotype']} and "
          f"nearest to cluster {numbers['run_and_rotate']['nearest_cluster']}")
    print(f"wrote {paths['h5']}, {paths['csv']} and {paths['summary']}")
    return 0
