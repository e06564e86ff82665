"""Oracles for diagnosis (issue 14): benchmark-only methods that replace one stage of the
method by the simulation's ground truth, so that a table of them says which stage fails.

- ``oracle-pose``: the demo moved with the object's true motion and executed as is — the
  ceiling of the execution and of the demo. Same-object tasks only (an articulated toy moves
  its demo with its root body); across objects there is no true motion and the oracle does not
  apply.
- ``oracle-features``: the full method's cloud, optimiser and energy on features that are right
  by construction — the ceiling of the optimiser and the energy given perfect features. For the
  same object each target point gets the source feature of its ground-truth counterpart (the
  point carried through the body it lies on into the source scene, the nearest source point on
  that body); across objects both sides get :func:`part_features` of the simulator's part labels.

These read ``gt.json`` and its label images, so they live here, on the evaluation side: no
``fit`` or ``transfer`` path can reach them (the benchmark names them in
:data:`ORACLES`, apart from the methods).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

#: Oracle name → the benchmark method whose fitted model (cloud, φ, pruning, demo) it starts
#: from (``None``: it needs no model).
ORACLES: dict[str, str | None] = {"oracle-pose": None, "oracle-features": "sparsedff"}

#: Weight of the within-part position against the one-hot part code in :func:`part_features`:
#: two points of one part are at most √3·0.5 ≈ 0.87 apart, two parts √2 ≈ 1.41.
POSITION_WEIGHT = 0.5


def same_object(task: Any) -> bool:
    """Whether a task's demo and target are the same object at the same scale (the oracle pose
    and the counterpart features exist): the monkey among clutter or hugging the big bear is
    the monkey (:data:`sparsedff.sim.objects.ALIASES`)."""
    from sparsedff.sim.objects import base_object

    return base_object(task.demo.object) == base_object(task.target.object) and task.demo.scale == task.target.scale


def applies(method: str, task: Any) -> bool:
    """Whether ``method`` can run on ``task`` (``oracle-pose`` needs the same object)."""
    return method != "oracle-pose" or same_object(task)


def oracle_pose(demo: Any, source_gt: Mapping[str, Any], target_gt: Mapping[str, Any]) -> Any:
    """The demo moved rigidly with the object's root body from the source to the target scene."""
    from sparsedff.sim.demo_store import replace_demo

    T_src = np.asarray(source_gt["object"]["world_from_object"], dtype=np.float64)
    T_tgt = np.asarray(target_gt["object"]["world_from_object"], dtype=np.float64)
    return replace_demo(demo, T_src, T_tgt)


def point_labels(gt: Any, cloud: Any, view_names: Sequence[str]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(N,) part index (into ``PART_VOCABULARY``, 0 = not the object) and (N,) body index
    (into ``gt.raw["object"]["bodies"]``, −1 = not the object) of each cloud point, read off
    the label images at the pixel it came from.

    Args:
        gt: the scene's :class:`~sparsedff.sim.groundtruth.GroundTruth`.
        cloud: a :class:`~sparsedff.scene.geometry.PointCloud` of that scene (``view_id``, ``pixel``).
        view_names: the scene's view names, in ``view_id`` order.
    """
    part = np.zeros(len(cloud.points), dtype=np.int64)
    body = np.full(len(cloud.points), -1, dtype=np.int64)
    for i, name in enumerate(view_names):
        rows = np.flatnonzero(cloud.view_id == i)
        if not len(rows):
            continue
        u, v = cloud.pixel[rows, 0], cloud.pixel[rows, 1]
        part[rows] = gt.part_labels(name)[v, u]
        body[rows] = gt.body_labels(name)[v, u].astype(np.int64) - 1
    return part, body


def _background(n: int, dim: int) -> npt.NDArray[np.float32]:
    """(n, dim + 1) features of points that are not the object: a dimension of their own."""
    out = np.zeros((n, dim + 1), dtype=np.float32)
    out[:, dim] = 1.0
    return out


def counterpart_features(
    target_points: npt.NDArray[np.float64],
    target_body: npt.NDArray[np.int64],
    target_poses: npt.NDArray[np.float64],
    source_points: npt.NDArray[np.float64],
    source_body: npt.NDArray[np.int64],
    source_poses: npt.NDArray[np.float64],
    source_features: npt.NDArray[np.float32],
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Features right by construction for the same object.

    Each target point on body ``b`` is carried into the source scene
    (``T_src[b] · T_tgt[b]⁻¹ · p``) and takes the feature of the nearest source point on the
    same body. Points that are not the object (on either side) get a dimension of their own.

    Args:
        target_points: (N, 3) world points of the target cloud; ``target_body`` (N,) their
            body index (−1: not the object); ``target_poses`` (K, 4, 4) world-from-body.
        source_points, source_body, source_poses: the same for the source cloud (M points).
        source_features: (M, D) the source cloud's features.

    Returns:
        (M, D + 1) source features (with the extra dimension) and (N, D + 1) target features.
    """
    dim = source_features.shape[1]
    src = np.concatenate([source_features, np.zeros((len(source_features), 1), np.float32)], axis=1)
    src[source_body < 0] = _background(int((source_body < 0).sum()), dim)
    tgt = _background(len(target_points), dim)
    for b in range(len(target_poses)):
        on_target, on_source = np.flatnonzero(target_body == b), np.flatnonzero(source_body == b)
        if not len(on_target) or not len(on_source):
            continue
        T = source_poses[b] @ np.linalg.inv(target_poses[b])
        carried = target_points[on_target] @ T[:3, :3].T + T[:3, 3]
        _, nearest = cKDTree(source_points[on_source]).query(carried)
        tgt[on_target] = src[on_source[nearest]]
    return src, tgt


def part_features(
    points: npt.NDArray[np.float64], part: npt.NDArray[np.int64], world_from_object: npt.NDArray[np.float64],
    num_parts: int,
) -> npt.NDArray[np.float32]:
    """Features of the simulator's part labels: a one-hot of the point's part, then its position
    within the part's box in the object frame normalised to [0, 1]³ (× :data:`POSITION_WEIGHT`),
    then the not-the-object dimension.

    Args:
        points: (N, 3) world points; ``part`` (N,) part index (0: not the object).
        world_from_object: (4, 4) the object frame (its root body).
        num_parts: the vocabulary's size (index 0 included).

    Returns:
        (N, num_parts + 4) float32.
    """
    inv = np.linalg.inv(world_from_object)
    local = points @ inv[:3, :3].T + inv[:3, 3]
    out = np.zeros((len(points), num_parts + 4), dtype=np.float32)
    for k in np.unique(part):
        rows = np.flatnonzero(part == k)
        if k == 0:
            out[rows, -1] = 1.0
            continue
        lo, hi = local[rows].min(0), local[rows].max(0)
        out[rows, k] = 1.0
        out[rows, num_parts:num_parts + 3] = POSITION_WEIGHT * (local[rows] - lo) / np.maximum(hi - lo, 1e-9)
    return out


def oracle_field(task: Any, model: Any, target: Any, source_cloud: Any, source_names: Sequence[str], target_names: Sequence[str],
                 source_gt: Any, target_gt: Any) -> tuple[Any, Any]:
    """The model and target features of ``oracle-features``.

    Args:
        task: the suite's task (:func:`same_object` decides the construction).
        model: the method's fitted :class:`~sparsedff.model.FieldModel`.
        target: its :class:`~sparsedff.pipeline.SceneFeatures` on the target (pruned cloud).
        source_cloud: the source scene's cleaned cloud, a superset of ``model.source.points``
            (their labels are read at its pixels).
        source_names, target_names: view names of the two scenes, in ``view_id`` order.
        source_gt, target_gt: the scenes' :class:`~sparsedff.sim.groundtruth.GroundTruth`.

    Returns:
        ``(model, target)`` with the features replaced (the clouds, φ and demo unchanged).
    """
    from sparsedff.sim.assets import PART_VOCABULARY

    distance, index = cKDTree(source_cloud.points).query(model.source.points)
    if distance.max() > 1e-9:
        raise ValueError("the model's source cloud is not a subset of the scene's cleaned cloud")
    kept_source = source_cloud.select(index)
    src_part, src_body = point_labels(source_gt, kept_source, source_names)
    tgt_part, tgt_body = point_labels(target_gt, target.cloud, target_names)
    if same_object(task):
        poses = [np.stack([np.asarray(b["world_from_body"], np.float64) for b in gt.raw["object"]["bodies"]])
                 for gt in (source_gt, target_gt)]
        src_f, tgt_f = counterpart_features(target.cloud.points, tgt_body, poses[1], model.source.points, src_body, poses[0],
                                            model.source.features)
    else:
        n = len(PART_VOCABULARY)
        src_f = part_features(model.source.points, src_part, source_gt.world_from_object, n)
        tgt_f = part_features(target.cloud.points, tgt_part, target_gt.world_from_object, n)
    oracle_model = replace(model, source=replace(model.source, features=np.ascontiguousarray(src_f)))
    return oracle_model, replace(target, features=np.ascontiguousarray(tgt_f))
