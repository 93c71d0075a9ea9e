"""Analyses of trained policies (docs/model.md#analysis): what the policies do, as clusters of
behaviour with phenotype names (``strategies``).

Layer: composes ``deployment`` (checkpoint evaluation), ``sweeps`` (member results) and ``envs``;
only the ``commands`` import it.
"""

from taichi_capillary.analysis.descriptors import (
    MEMBER_FIELDS,
    Population,
    policy_descriptors,
    read_population,
    rule_descriptor,
)
from taichi_capillary.analysis.phenotypes import (
    PHENOTYPES,
    ObservationGrid,
    PhenotypeRules,
    name_phenotype,
    region_probabilities,
)
from taichi_capillary.analysis.strategies import (
    StrategyAnalysis,
    StrategyConfig,
    analyse,
    summary,
    write_strategies,
)

__all__ = ["MEMBER_FIELDS", "PHENOTYPES", "ObservationGrid", "PhenotypeRules", "Population",
           "StrategyAnalysis", "StrategyConfig", "analyse", "name_phenotype",
           "policy_descriptors", "read_population", "region_probabilities", "rule_descriptor",
           "summary", "write_strategies"]
