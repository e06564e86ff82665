"""Grasp transfer: a fitted model and a new scene in, an optimised hand pose out (paper §3.3).

Stages: target features (the model's cloud pipeline, backbone, φ and pruning, unchanged) →
target field → demo features ``f(Q|β̂, X̂)`` on the source field → initial poses (feature-guided
rigid guess + restarts around the target cloud) → batched optimisation of the energy
``E_feat + λpen·E_pen + λspen·E_spen + λpose·E_pose + λdist·E_dist`` (the last beyond the
paper, :func:`sparsedff.hand.energy.e_surface_distance`; ``λdist = 0`` is the paper's energy)
→ closing onto the target where the demo touched the source (beyond the paper,
:mod:`sparsedff.hand.closing`; ``ClosingConfig(enabled=False)`` returns the optimum as it is).
Nothing here reads ground truth.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from sparsedff.errors import InputError
from sparsedff.hand.closing import ClosingConfig, close_onto, demo_contacts
from sparsedff.hand.init import InitConfig, initial_poses
from sparsedff.hand.hands import load_hand
from sparsedff.hand.model import HandModel
from sparsedff.hand.optimize import (
    OptimizeConfig,
    optimize_grasp,
    query_points,
    source_distances,
    source_features,
)
from sparsedff.hand.pose import HandPose
from sparsedff.hand.result import OptimizeResult
from sparsedff.model import FieldModel
from sparsedff.pipeline import SceneFeatures, scene_features, source_field, target_field
from sparsedff.scene.types import Scene
from sparsedff.versions import software_versions

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class TransferResult:
    """The optimised pose (a DESIGN §3.3 result) with the optimiser's full outcome."""

    pose: HandPose
    optimization: OptimizeResult
    target: SceneFeatures
    used_feature_guess: bool


def optimization_record(result: OptimizeResult) -> dict[str, object]:
    """What a result file keeps of the optimisation when it was recorded (``transfer --record``):
    every restart's start label, final position and final total; the best restart's index, its
    per-iteration energy terms and its trajectory (palm positions)."""
    best = result.best_index
    out: dict[str, object] = {
        "best_index": best,
        "labels": list(result.labels),
        "restart_positions": result.final.positions.round(6).tolist(),
        "restart_totals": [float(v) for v in result.restart_totals],
        "history": {k: [float(x) if math.isfinite(x) else None for x in v[:, best]]
                    for k, v in (result.term_history or {}).items()},
    }
    if result.trajectory is not None:
        out["trajectory"] = {"iterations": result.trajectory.iterations.tolist(),
                             "positions": result.trajectory.positions.round(6).tolist()}
    return out


def for_hand(hand: HandModel, config: OptimizeConfig | None = None) -> OptimizeConfig:
    """``config`` (default: the defaults) with the hand's own settings where ``config`` does not set
    them: its description's ``restarts`` (a field set explicitly, e.g. by ``--restarts``, wins)."""
    config = config or OptimizeConfig()
    if hand.restarts is None or "restarts" in config.model_fields_set:
        return config
    return config.model_copy(update={"restarts": hand.restarts})


def transfer(
    model: FieldModel,
    scene: Scene,
    hand: HandModel | None = None,
    optimize: OptimizeConfig | None = None,
    init: InitConfig | None = None,
    inputs: dict[str, str] | None = None,
    *,
    closing: ClosingConfig | None = None,
    device: str | torch.device = "cpu",
) -> TransferResult:
    """Optimise the demo's grasp on ``scene`` with the model's fields.

    Example:
        >>> result = transfer(load_model("out/demo/model"), read_scene("out/demo/target"))  # doctest: +SKIP
        >>> result.pose.write("grasp.json")  # doctest: +SKIP

    Args:
        model: from ``fit``; its demo pose is the grasp to transfer.
        scene: the target scene (never its ground truth).
        hand: the hand the demo was recorded with (default: the Shadow Hand).
        optimize: optimiser settings (restarts, iterations, weights, seed).
        init: initialisation settings (``feature_guided=False`` for the ablation).
        inputs: paths to record in the result (``model``, ``scene``).
        closing: closing onto the target after the optimisation (default on).
        device: where the backbone, φ, the fields and the optimiser run
            (:func:`sparsedff.device.resolve_device`'s result, or ``"cpu"``: today's path).
    """
    return transfer_features(model, scene_features(model, scene, device=device), hand or load_hand(), optimize, init,
                             inputs, closing=closing, device=device)


def transfer_features(
    model: FieldModel,
    target: SceneFeatures,
    hand: HandModel,
    optimize: OptimizeConfig | None = None,
    init: InitConfig | None = None,
    inputs: dict[str, str] | None = None,
    *,
    closing: ClosingConfig | None = None,
    device: str | torch.device = "cpu",
) -> TransferResult:
    """:func:`transfer` on a target whose features are already computed
    (:func:`sparsedff.pipeline.scene_features`, or :func:`~sparsedff.pipeline.apply_features`
    on raw features that several models share). ``target.timing_s`` is counted in the result's
    ``timing_s`` (a missing ``features`` stage counts as 0). The fields and the optimiser run
    on ``device``."""
    optimize = for_hand(hand, optimize)
    if optimize.weights.inside > 0 and target.cloud.normals is None:
        raise InputError("--inside-weight", "the target cloud has no normals (the model's cloud.normals_radius_m is "
                         "not set: a model fitted before the inside term; fit it again)")
    timing: dict[str, float] = {"features": 0.0, **target.timing_s}

    t = time.perf_counter()
    src = source_field(model, device=device)
    tgt = target_field(model, target, device=device)
    query = query_points(hand, optimize)
    f_src = source_features(hand, src, model.demo, query)
    d_src = source_distances(hand, src, model.demo, query)
    timing["field"] = time.perf_counter() - t

    t = time.perf_counter()
    starts = initial_poses(
        hand,
        model.demo,
        optimize.restarts,
        src_points=model.source.points,
        tgt_points=target.cloud.points,
        src_features=model.source.features,
        tgt_features=target.features,
        config=init,
    )
    timing["init"] = time.perf_counter() - t

    result = optimize_grasp(hand, tgt, f_src, query, target.cloud.points, starts.poses, optimize, d_src=d_src,
                            q_prior=model.demo.to_arrays(hand)[2], object_normals=target.cloud.normals)
    timing["optimize"] = result.timing_s["total"]

    t = time.perf_counter()
    closing = closing or ClosingConfig()
    closed = close_onto(hand, result.pose, target.cloud.points, demo_contacts(hand, model.demo, model.source.points, closing),
                        closing)
    timing["closing"] = time.perf_counter() - t
    timing["total"] = sum(timing[k] for k in ("features", "refine", "prune", "field", "init", "optimize", "closing"))
    record = {
        "software": software_versions(),
        "config": {"optimize": {**optimize.model_dump(mode="json"), "threads": result.threads,
                                "thread_steps": result.thread_steps_record},
                   "init": (init or InitConfig()).model_dump(mode="json"),
                   "closing": closing.model_dump(mode="json"),
                   "fit": model.config.model_dump(mode="json"), "device": str(tgt.device)},
        "closing": closed.record(),
    }
    if result.term_history is not None:
        record["optimization"] = optimization_record(result)
    pose = replace(closed.pose, timing_s=timing, inputs={k: str(Path(v)) for k, v in (inputs or {}).items()},
                   extra={**result.pose.extra, **record})
    return TransferResult(pose, result, target, starts.used_guess)
