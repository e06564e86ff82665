"""The correspondence benchmark's metrics and ground-truth mappings (evaluation side).

NumPy on arrays (and, in :func:`view_consistency`, SciPy's k-d tree and
:func:`sparsedff.field.nearest.nearest_feature`): nothing here imports the simulator or MuJoCo,
so the metrics can be used and tested without them. See
:mod:`sparsedff.bench.corr` for how the benchmark pools them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def rigid_truth(points: FloatArray, world_from_source: FloatArray, world_from_target: FloatArray) -> FloatArray:
    """(N, 3) source-scene points → where the rigid motion ``T_tgt · T_src⁻¹`` takes them."""
    motion = np.asarray(world_from_target) @ np.linalg.inv(np.asarray(world_from_source))
    return np.asarray(points) @ motion[:3, :3].T + motion[:3, 3]


def body_truth(
    points: FloatArray,
    body: IntArray,
    source_poses: Sequence[FloatArray],
    target_poses: Sequence[FloatArray],
) -> FloatArray:
    """(N, 3) source points on bodies ``body`` (N,) (index into the pose lists; −1 = unknown,
    giving NaN) → the same body-local points after re-posing: ``T_tgt[b] · T_src[b]⁻¹ · x``."""
    pts = np.asarray(points, dtype=np.float64)
    out = np.full_like(pts, np.nan)
    body = np.asarray(body)
    for b in np.unique(body[body >= 0]):
        sel = body == b
        out[sel] = rigid_truth(pts[sel], source_poses[b], target_poses[b])
    return out


def error_metrics(errors_m: npt.ArrayLike) -> dict[str, float | int | None]:
    """Median error (cm) and fractions within 1, 2, 5 cm of (N,) errors in metres (NaN ignored)."""
    e = np.asarray(errors_m, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"n": 0, "median_cm": None, "within_1cm": None, "within_2cm": None, "within_5cm": None}
    return {
        "n": int(e.size),
        "median_cm": float(100.0 * np.median(e)),
        "within_1cm": float(np.mean(e < 0.01)),
        "within_2cm": float(np.mean(e < 0.02)),
        "within_5cm": float(np.mean(e < 0.05)),
    }


def part_accuracy(query_parts: npt.ArrayLike, matched_parts: npt.ArrayLike, allowed: Iterable[int] | None = None) -> tuple[float | None, int]:
    """Part-transfer accuracy: the fraction of queries whose matched point has the query's part
    label. Queries labelled 0 (background) are not counted, nor, when ``allowed`` is given,
    queries whose part is not in it (a part the target object does not have). A match on the
    background (0) counts as wrong. Returns ``(accuracy or None, number counted)``."""
    q = np.asarray(query_parts).astype(np.int64)
    m = np.asarray(matched_parts).astype(np.int64)
    ok = q > 0
    if allowed is not None:
        ok &= np.isin(q, np.fromiter(allowed, dtype=np.int64))
    n = int(ok.sum())
    return (float(np.mean(q[ok] == m[ok])) if n else None), n


def axis_errors(truth: FloatArray, matched: FloatArray, world_from_object: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Errors about an object's vertical axis (its frame's z axis through the frame origin).

    Both point sets are expressed in the object frame in cylindrical coordinates (r, θ, z).

    Returns:
        ``(angle_deg, off_axis_m)``: (N,) ``|θ_matched − θ_truth|`` wrapped to [0, 180]° and
        (N,) ``hypot(Δr, Δz)``, the error left after the best rotation about the axis.
    """
    inv = np.linalg.inv(np.asarray(world_from_object))

    def local(p: FloatArray) -> FloatArray:
        return np.asarray(p) @ inv[:3, :3].T + inv[:3, 3]

    a, b = local(truth), local(matched)
    ta, tb = np.arctan2(a[:, 1], a[:, 0]), np.arctan2(b[:, 1], b[:, 0])
    dtheta = np.abs((tb - ta + np.pi) % (2 * np.pi) - np.pi)
    dr = np.hypot(b[:, 0], b[:, 1]) - np.hypot(a[:, 0], a[:, 1])
    return np.degrees(dtheta), np.hypot(dr, b[:, 2] - a[:, 2])


def view_consistency(points: FloatArray, view_id: IntArray, features: npt.NDArray[np.float32], radius_m: float = 0.01) -> float | None:
    """Cross-view consistency of per-point features within one scene: for every point that has
    a point of another view within ``radius_m``, take the point of the *other* views whose
    feature is nearest (L2) to its own; the fraction of those matches closer than ``radius_m``.
    1 = the views agree; a per-view feature with view-dependent appearance scores lower.
    ``None`` when the views do not overlap."""
    from scipy.spatial import cKDTree

    from sparsedff.field.nearest import nearest_feature

    hits, total = 0, 0
    for v in np.unique(view_id):
        mine, other = np.flatnonzero(view_id == v), np.flatnonzero(view_id != v)
        if not mine.size or not other.size:
            continue
        d, _ = cKDTree(points[other]).query(points[mine], distance_upper_bound=radius_m)
        overlap = mine[np.isfinite(d)]
        if not overlap.size:
            continue
        j = other[nearest_feature(features[overlap], features[other])]
        hits += int(np.sum(np.linalg.norm(points[j] - points[overlap], axis=1) < radius_m))
        total += overlap.size
    return hits / total if total else None


def pixel_labels(images: Mapping[str, npt.NDArray[np.uint8]], view_names: Sequence[str], view_id: IntArray, pixel: IntArray) -> IntArray:
    """(N,) label of each point read from its own view's label image at its pixel ``(u, v)``."""
    out = np.zeros(len(view_id), dtype=np.int64)
    for v in np.unique(view_id):
        sel = view_id == v
        img = images[view_names[int(v)]]
        out[sel] = img[pixel[sel, 1], pixel[sel, 0]]
    return out
