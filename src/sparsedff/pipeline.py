"""The method's stages on scenes: build the source field (``fit``), apply the trained model to a
new scene, and dense correspondence (``corr``).

Data flow: scene → cloud (fuse, crop, mask, table removal, voxels) → per-point 2D features
(lifted through the pixel ↔ point correspondence) → φ (trained on the source only, applied
unchanged elsewhere) → feature-voting pruning → kNN field. Nothing here reads ground truth.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from sparsedff.device import is_cpu
from sparsedff.errors import InputError
from sparsedff.features.base import Backbone, lift
from sparsedff.features.registry import backbone_options, make_backbone
from sparsedff.field.field import FeatureField
from sparsedff.field.nearest import nearest_feature
from sparsedff.field.prune import calibrate_and_prune, prune
from sparsedff.field.refine import TrainedRefiner, train_refiner
from sparsedff.hand.pose import HandPose
from sparsedff.model import FieldModel, FitConfig, SourceCloud
from sparsedff.scene.clean import prepare_cloud
from sparsedff.scene.geometry import PointCloud
from sparsedff.scene.types import Scene

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class SceneFeatures:
    """A scene's cleaned cloud with its final per-point features.

    Attributes:
        cloud: the kept points (after pruning), with view ids and pixels.
        features: (N, D) float32 features aligned with ``cloud``.
        timing_s: seconds per stage: ``features`` (2D backbone and lifting), ``refine``, ``prune``.
    """

    cloud: PointCloud
    features: npt.NDArray[np.float32]
    timing_s: dict[str, float]


def cleaned_cloud(scene: Scene, config: FitConfig) -> PointCloud:
    """The cleaned cloud (before pruning) that the model's features are computed on.

    The object mask is used only if every view has one; then the table is not in the cloud and
    RANSAC table removal is skipped, as in the paper (SAM masks for single objects, RANSAC for
    multi-object scenes).
    """
    use_mask = config.cloud.use_mask and all(v.mask is not None for v in scene.views)
    update = {"use_mask": use_mask, "remove_table": config.cloud.remove_table and not use_mask}
    return prepare_cloud(scene, config.cloud.model_copy(update=update))


def _raw_features(scene: Scene, config: FitConfig, backbone: Backbone) -> tuple[PointCloud, npt.NDArray[np.float32], float]:
    t = time.perf_counter()
    cloud = cleaned_cloud(scene, config)
    features = lift(scene, cloud, backbone)
    return cloud, features, time.perf_counter() - t


def backbone_on(config: FitConfig, device: str | torch.device = "cpu") -> Backbone:
    """The config's 2D backbone, a network one (DINOv2) moved to ``device``
    (:mod:`sparsedff.device`); the weights-free ones are NumPy and ignore it."""
    backbone = make_backbone(config.backbone, **config.backbone_options)
    move = getattr(backbone, "to", None)
    return move(device) if move is not None and not is_cpu(device) else backbone


def raw_features(
    scene: Scene, config: FitConfig, *, device: str | torch.device = "cpu"
) -> tuple[PointCloud, npt.NDArray[np.float32], dict[str, object], float]:
    """A scene's cleaned cloud and its (N, C) raw backbone features, the backbone's resolved
    options and the seconds it took: the part of :func:`fit` and :func:`scene_features` that
    methods with the same backbone and cloud settings share. A network backbone (DINOv2) runs
    on ``device`` (:mod:`sparsedff.device`); the weights-free ones are NumPy on the CPU."""
    backbone = backbone_on(config, device)
    cloud, raw, seconds = _raw_features(scene, config, backbone)
    return cloud, np.ascontiguousarray(raw, dtype=np.float32), backbone_options(backbone), seconds


def fit(
    scene: Scene,
    demo: HandPose,
    config: FitConfig | None = None,
    progress: Callable[[int, float], None] | None = None,
    *,
    device: str | torch.device = "cpu",
) -> FieldModel:
    """Build the source field: lift features, train φ on cross-view pairs, prune.

    Args:
        scene: the source scene (:func:`sparsedff.scene.io.read_scene`).
        demo: the demonstrated hand pose on it (world frame).
        config: the fit's settings (default: :class:`~sparsedff.model.FitConfig`'s, the
            ``sparsedff`` method; ``get_method(name).fit_config()`` for another).
        progress: called with (iteration, loss) during φ's training.
        device: where the backbone and φ run (:func:`sparsedff.device.resolve_device`'s
            result or ``"cpu"``); the model is the same CPU object either way.

    Returns:
        The model (:func:`sparsedff.model.save_model` writes it as ``fit --out`` does).

    Example:
        >>> model = fit(read_scene("out/demo/source"), read_pose("out/demo/demo.json")[0])  # doctest: +SKIP

    Raises:
        InputError: for an empty cloud or views that do not overlap (no contrastive positives).
    """
    config = config or FitConfig()
    cloud, raw, options, t_features = raw_features(scene, config, device=device)
    model = fit_features(cloud, raw, config, demo, options, label=scene.label, progress=progress, device=device)
    model.info["timing_s"] = {"features": t_features, **model.info["timing_s"]}
    return model


def fit_features(
    cloud: PointCloud,
    raw: npt.NDArray[np.float32],
    config: FitConfig,
    demo: HandPose,
    backbone_opts: Mapping[str, object],
    *,
    label: str = "scene",
    refiner: TrainedRefiner | None = None,
    progress: Callable[[int, float], None] | None = None,
    device: str | torch.device = "cpu",
) -> FieldModel:
    """:func:`fit` from the source's cleaned cloud and (N, C) raw backbone features.

    Args:
        cloud, raw: the source's cleaned cloud and its raw features (:func:`raw_features`).
        config: the method.
        demo: the demo hand pose (stored only).
        backbone_opts: the backbone's resolved options (stored in the model's config).
        label: the scene's name in error messages.
        refiner: an already trained φ for ``config.refine`` on this cloud (methods that differ
            only in pruning share it), or ``None`` to train one.
        progress: ``progress(step, loss)`` during φ training.
        device: where φ trains and runs.
    """
    config = config.model_copy(update={"backbone_options": dict(backbone_opts)})
    t = time.perf_counter()
    features = raw
    if config.refine is None:
        refiner = None
    else:
        if refiner is None:
            refiner = train_refiner(raw, cloud.points, cloud.view_id, config.refine, progress, source=label,
                                    device=device)
        features = refiner.apply(raw, device=device)
    t_refine = time.perf_counter() - t

    t = time.perf_counter()
    fused = len(cloud)
    delta = None
    if config.prune.enabled:
        p = config.prune
        keep, delta = calibrate_and_prune(cloud.points, features, p.keep_fraction, p.radius_m, p.delta_quantile, p.mode,
                                          p.max_neighbors)
        cloud, features = cloud.select(keep), features[keep]
    t_prune = time.perf_counter() - t

    info = {
        "scene": label,
        "points": len(cloud),
        "fused_points": fused,
        "positive_pairs": None if refiner is None else refiner.n_pairs,
        "positive_radius_m": None if refiner is None else refiner.positive_radius,
        "timing_s": {"refine": t_refine, "prune": t_prune},
    }
    source = SourceCloud(cloud.points, np.ascontiguousarray(features, dtype=np.float32), cloud.view_id.astype(np.int64))
    return FieldModel(config, int(raw.shape[1]), delta, refiner, source, demo, info)


def scene_features(model: FieldModel, scene: Scene, *, device: str | torch.device = "cpu") -> SceneFeatures:
    """Apply a fitted model to a (new) scene: same cloud pipeline, same backbone, φ unchanged,
    same pruning parameters and δ; the backbone and φ on ``device``."""
    cloud, raw, _, t_features = raw_features(scene, model.config, device=device)
    target = apply_features(model, cloud, raw, label=scene.label, device=device)
    return replace(target, timing_s={"features": t_features, **target.timing_s})


def apply_features(model: FieldModel, cloud: PointCloud, raw: npt.NDArray[np.float32], label: str = "scene",
                   *, device: str | torch.device = "cpu") -> SceneFeatures:
    """:func:`scene_features` from a scene's cleaned cloud and (N, C) raw features: φ
    unchanged (run on ``device``), the same pruning parameters and δ. ``timing_s`` has
    ``refine`` and ``prune``.

    Raises:
        InputError: when ``C`` is not the model's feature dimension.
    """
    if raw.shape[1] != model.feature_dim:
        raise InputError(label, f"backbone gives {raw.shape[1]} features, the model expects {model.feature_dim}")
    t = time.perf_counter()
    features = raw if model.refiner is None else model.refiner.apply(raw, device=device)
    t_refine = time.perf_counter() - t
    t = time.perf_counter()
    if model.delta is not None:
        keep = _prune(cloud, features, model.config, model.delta)
        cloud, features = cloud.select(keep), features[keep]
    t_prune = time.perf_counter() - t
    return SceneFeatures(cloud, np.ascontiguousarray(features, dtype=np.float32), {"refine": t_refine, "prune": t_prune})


def source_field(model: FieldModel, *, device: str | torch.device = "cpu") -> FeatureField:
    """The kNN field over the model's pruned source cloud, on ``device``."""
    return FeatureField(model.source.points, model.source.features, k=model.config.field.k, cutoff_m=model.config.field.cutoff_m,
                        device=device)


def target_field(model: FieldModel, target: SceneFeatures, *, device: str | torch.device = "cpu") -> FeatureField:
    """The kNN field over a target scene's pruned cloud, on ``device``."""
    return FeatureField(target.cloud.points, target.features, k=model.config.field.k, cutoff_m=model.config.field.cutoff_m,
                        device=device)


def correspond(model: FieldModel, target: SceneFeatures, query_points: npt.NDArray[np.float64],
               *, device: str | torch.device = "cpu") -> npt.NDArray[np.float64]:
    """Dense correspondence: for each (N, 3) source-scene query point, the target-cloud point whose
    feature is nearest (Euclidean distance) to the source field's feature at the query (the
    field and the nearest-feature search on ``device``).

    Returns (N, 3) target world points.
    """
    return target.cloud.points[correspondence_index(model, target.features, query_points, device=device)]


def correspondence_index(model: FieldModel, target_features: npt.NDArray[np.float32], query_points: npt.NDArray[np.float64],
                         *, device: str | torch.device = "cpu") -> npt.NDArray[np.int64]:
    """:func:`correspond` as (N,) indices into the target's (M, D) features (so that a caller
    can read the matched point's view and pixel)."""
    import torch

    field = source_field(model, device=device)
    with torch.no_grad():
        f_src = field(torch.as_tensor(query_points, dtype=torch.float32, device=field.device))
    return nearest_feature(f_src, target_features)


def pruning_mask(model: FieldModel, cloud: PointCloud, features: npt.NDArray[np.float32]) -> npt.NDArray[np.bool_]:
    """(N,) True for the points of a cleaned cloud with its (refined) features that the
    model's pruning keeps (all True for a model without pruning)."""
    if model.delta is None:
        return np.ones(len(cloud), dtype=bool)
    return _prune(cloud, features, model.config, model.delta)


def _prune(cloud: PointCloud, features: npt.NDArray[np.float32], config: FitConfig, delta: float) -> npt.NDArray[np.bool_]:
    p = config.prune
    return prune(cloud.points, features, p.keep_fraction, p.radius_m, delta, p.delta_quantile, p.mode, p.max_neighbors)
