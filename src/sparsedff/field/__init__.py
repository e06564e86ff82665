"""The feature field: refinement network φ (paper §3.1), point pruning (§3.2) and the kNN IDW
field over the pruned cloud.

Public API:

* :mod:`~sparsedff.field.refine` — :class:`RefineConfig` (defined in
  :mod:`~sparsedff.field.refine_config`), :func:`train_refiner`, :class:`TrainedRefiner`,
  :func:`save_refiner`, :func:`load_refiner`;
* :mod:`~sparsedff.field.pairs` — :func:`find_positive_pairs` (cross-view positives);
* :mod:`~sparsedff.field.prune` — :func:`prune_votes`, :func:`calibrate_delta` and
  ``prune`` (import it from the submodule, ``from sparsedff.field.prune import prune``: a
  package-level ``prune`` would shadow the submodule ``sparsedff.field.prune``);
* :mod:`~sparsedff.field.field` — :class:`FeatureField`, :func:`dense_reference_query`;
* :mod:`~sparsedff.field.nearest` — ``nearest_feature`` (nearest neighbour in feature space);
* :mod:`~sparsedff.field.fast_query` — :class:`~sparsedff.field.fast_query.FastFieldQuery`, the
  field for the optimiser's moving batch of query points (its feature term fused);
* :mod:`~sparsedff.field.threads` — :func:`torch_threads`.
"""

from sparsedff.field.field import FeatureField, dense_reference_query
from sparsedff.field.prune import calibrate_delta, keep_count, prune_votes
from sparsedff.field.pairs import find_positive_pairs
from sparsedff.field.refine import (
    RefineConfig,
    Refiner,
    TrainedRefiner,
    info_nce_loss,
    load_refiner,
    resolve_positive_radius,
    save_refiner,
    train_refiner,
)
from sparsedff.field.threads import torch_threads

__all__ = [
    "FeatureField",
    "RefineConfig",
    "Refiner",
    "TrainedRefiner",
    "calibrate_delta",
    "dense_reference_query",
    "find_positive_pairs",
    "info_nce_loss",
    "keep_count",
    "load_refiner",
    "prune_votes",
    "resolve_positive_radius",
    "save_refiner",
    "torch_threads",
    "train_refiner",
]
