"""Initial poses: rigid fitting (Kabsch, RANSAC), feature matching, restarts and their mix."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsedff.hand.init import (
    InitConfig,
    InitialPoses,
    demo_region,
    feature_guided_guess,
    initial_poses,
    mutual_nearest_neighbours,
    restarts_around_cloud,
)
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose
from sparsedff.hand.rigid_fit import _distinct_triples, kabsch, ransac_rigid
from sparsedff.transforms import axis_angle_to_matrix_np


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def angle_between(R1: np.ndarray, R2: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R1.T @ R2) - 1) / 2, -1, 1)))


def demo_pose(hand: HandModel, position: tuple[float, float, float] = (0.1, 0.0, 0.05)) -> HandPose:
    """The palm facing −x, fingers up, mildly flexed (couplings applied)."""
    R = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    q = hand.default_q()
    for name in ("FFJ2", "MFJ2", "RFJ2", "LFJ2"):
        q[hand.joint_index(name)] = 0.5
    for name in ("FFJ1", "MFJ1", "RFJ1", "LFJ1"):
        q[hand.joint_index(name)] = 0.4
    q = hand.expand(hand.reduce(torch.as_tensor(q))).numpy()
    return HandPose.from_arrays(hand, np.asarray(position), R, q)


# ----------------------------------------------------------------------------- rigid fits


def test_kabsch_exact_batched_and_weighted(rng: np.random.Generator) -> None:
    x = rng.normal(size=(4, 20, 3))
    R = np.stack([random_rotation(rng) for _ in range(4)])
    t = rng.normal(size=(4, 3))
    y = np.einsum("bij,bmj->bmi", R, x) + t[:, None]
    R_fit, t_fit = kabsch(x, y)
    assert np.allclose(R_fit, R, atol=1e-10) and np.allclose(t_fit, t, atol=1e-10)
    # A reflected target still yields a proper rotation.
    R_ref, _ = kabsch(x[0], x[0] * np.array([1, 1, -1]))
    assert np.isclose(np.linalg.det(R_ref), 1.0)
    # Zero-weight outliers do not matter.
    y_bad = y[0].copy()
    y_bad[:5] += 1.0
    w = np.ones(20)
    w[:5] = 0
    R_w, t_w = kabsch(x[0], y_bad, w)
    assert np.allclose(R_w, R[0], atol=1e-10) and np.allclose(t_w, t[0], atol=1e-10)


def test_distinct_triples(rng: np.random.Generator) -> None:
    for M in (3, 4, 10, 1000):
        tri = _distinct_triples(rng, M, 5000)
        assert tri.min() >= 0 and tri.max() < M
        assert np.all((tri[:, 0] != tri[:, 1]) & (tri[:, 0] != tri[:, 2]) & (tri[:, 1] != tri[:, 2]))
    assert len({tuple(sorted(t)) for t in _distinct_triples(rng, 4, 2000).tolist()}) == 4


@pytest.mark.parametrize("outlier_fraction", [0.5, 0.7])
def test_ransac_recovers_transform_with_outliers(rng: np.random.Generator, outlier_fraction: float) -> None:
    M = 300
    x = rng.uniform(-0.06, 0.06, size=(M, 3))
    R = random_rotation(rng)
    t = rng.uniform(-0.1, 0.1, size=3)
    y = x @ R.T + t + rng.normal(scale=0.002, size=(M, 3))
    outliers = rng.random(M) < outlier_fraction
    y[outliers] = rng.uniform(-0.15, 0.15, size=(int(outliers.sum()), 3))
    fit = ransac_rigid(x, y, threshold=0.015, samples=2000, seed=3)
    R_ref, t_ref = kabsch(x[~outliers], y[~outliers])  # naive Kabsch on the true inliers
    assert angle_between(fit.T[:3, :3], R_ref) < np.radians(0.5)
    assert np.linalg.norm(fit.T[:3, 3] - t_ref) < 0.002
    assert angle_between(fit.T[:3, :3], R) < np.radians(1.0)
    # Nearly all true inliers are found; outliers only where they happen to fall near the fit.
    assert fit.inliers[~outliers].mean() > 0.99
    assert fit.inliers[outliers].mean() < 0.05
    assert fit.rmse < 0.006
    again = ransac_rigid(x, y, threshold=0.015, samples=2000, seed=3)
    assert np.array_equal(again.T, fit.T) and np.array_equal(again.inliers, fit.inliers)


def test_ransac_degenerate_inputs() -> None:
    none = ransac_rigid(np.zeros((2, 3)), np.zeros((2, 3)))
    assert np.array_equal(none.T, np.eye(4)) and none.num_inliers == 0 and none.inlier_fraction == 0.0
    collinear = np.stack([np.linspace(0, 0.1, 10), np.zeros(10), np.zeros(10)], 1)
    fit = ransac_rigid(collinear, collinear, min_span=0.2)  # no sample spans 20 cm
    assert fit.num_inliers == 0


# ----------------------------------------------------------------------------- matching


def test_mutual_nearest_neighbours_against_naive(rng: np.random.Generator) -> None:
    a = rng.normal(size=(150, 8))
    b = rng.normal(size=(230, 8))
    i, j = mutual_nearest_neighbours(a, b, block=37)
    an = a / np.linalg.norm(a, axis=1, keepdims=True)
    bn = b / np.linalg.norm(b, axis=1, keepdims=True)
    S = an @ bn.T
    fwd, back = S.argmax(1), S.argmax(0)
    expected = np.flatnonzero(back[fwd] == np.arange(150))
    assert np.array_equal(i, expected) and np.array_equal(j, fwd[expected])
    assert mutual_nearest_neighbours(a[:0], b)[0].size == 0


def smooth_features(x: np.ndarray, C: int = 24, length: float = 0.03, seed: int = 7) -> np.ndarray:
    """Random Fourier features of the (object-frame) coordinates: smooth, distinctive."""
    r = np.random.default_rng(seed)
    W = r.normal(size=(3, C)) / length
    return np.cos(x @ W + r.uniform(0, 2 * np.pi, C)).astype(np.float32)


def sphere_cloud(rng: np.random.Generator, n: int, radius: float = 0.05) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_demo_region(shadow: HandModel, rng: np.random.Generator) -> None:
    demo = demo_pose(shadow)
    x = rng.uniform(-0.3, 0.3, size=(2000, 3))
    mask = demo_region(shadow, demo, x, 0.05)
    assert 0 < mask.sum() < 2000
    p, R, q = demo.to_arrays(shadow)
    T = shadow.forward(torch.as_tensor(p)[None], torch.as_tensor(R)[None], torch.as_tensor(q)[None])
    keypoints = shadow.keypoints_world(T)[0].numpy()
    d = np.linalg.norm(x[:, None] - keypoints[None], axis=-1).min(1)
    assert np.array_equal(mask, d <= 0.05)


def test_feature_guided_guess_recovers_rigid_motion(shadow: HandModel, rng: np.random.Generator) -> None:
    obj_s, obj_t = sphere_cloud(rng, 2000), sphere_cloud(rng, 2000)
    f_s, f_t = smooth_features(obj_s), smooth_features(obj_t)
    R = axis_angle_to_matrix_np([0, 0, 1], 2.3)
    t = np.array([0.05, -0.07, 0.0])
    tgt = obj_t @ R.T + t
    demo = demo_pose(shadow)
    guess = feature_guided_guess(obj_s, f_s, tgt, f_t, demo, 0.08, hand=shadow)
    assert guess.num_matches >= 20 and guess.inlier_fraction > 0.5
    p, R_demo, q = demo.to_arrays(shadow)
    assert np.linalg.norm(guess.pose.position - (R @ p + t)) < 0.01
    assert angle_between(guess.pose.rotation, R @ R_demo) < np.radians(5)
    assert guess.pose.joints == demo.joints
    # The matched source points lie in the demo region.
    assert demo_region(shadow, demo, obj_s[guess.source_index], 0.08).all()


# ----------------------------------------------------------------------------- restarts


def test_restarts_around_cloud_yaw_stratified(shadow: HandModel, rng: np.random.Generator) -> None:
    src_c = np.array([0.0, 0.0, 0.05])
    tgt = sphere_cloud(rng, 500) + np.array([0.2, -0.1, 0.05])
    demo = demo_pose(shadow)
    B = 8
    init = restarts_around_cloud(tgt, demo, B, 5, hand=shadow, source_centroid=src_c, tilt_deg=0.0,
                                 open_fraction=0.0)
    assert len(init) == B and init.labels == ("yaw",) * B
    offsets = init.positions - tgt.mean(0)
    demo_offset = demo.position - src_c
    assert np.allclose(np.linalg.norm(offsets, axis=1), np.linalg.norm(demo_offset))
    assert np.allclose(offsets[:, 2], demo_offset[2])
    yaw = np.arctan2(offsets[:, 1], offsets[:, 0]) - np.arctan2(demo_offset[1], demo_offset[0])
    steps = np.mod(np.diff(yaw), 2 * np.pi)
    assert np.allclose(steps, 2 * np.pi / B)
    # Orientation turned by the same yaw, joints kept.
    for b in range(B):
        assert np.allclose(init.rotations[b], axis_angle_to_matrix_np([0, 0, 1], yaw[b]) @ demo.rotation, atol=1e-9)
    assert np.allclose(init.q, demo.to_arrays(shadow)[2])
    # Tilt and opening.
    tilted = restarts_around_cloud(tgt, demo, B, 5, hand=shadow, source_centroid=src_c, tilt_deg=10.0,
                                   open_fraction=0.5)
    angles = [angle_between(a, b) for a, b in zip(tilted.rotations, init.rotations, strict=True)]
    assert 0 < max(angles) <= np.radians(10) + 1e-9
    q_demo = demo.to_arrays(shadow)[2]
    assert np.allclose(tilted.q[0], 0.5 * q_demo + 0.5 * shadow.default_q(), atol=1e-12)
    assert np.abs(shadow.coupling_residual(torch.as_tensor(tilted.q)).numpy()).max() < 1e-12
    again = restarts_around_cloud(tgt, demo, B, 5, hand=shadow, source_centroid=src_c, tilt_deg=10.0,
                                  open_fraction=0.5)
    assert np.array_equal(again.positions, tilted.positions) and np.array_equal(again.rotations, tilted.rotations)


def test_initial_poses_mix(shadow: HandModel, rng: np.random.Generator) -> None:
    obj_s, obj_t = sphere_cloud(rng, 1500), sphere_cloud(rng, 1500)
    f_s, f_t = smooth_features(obj_s), smooth_features(obj_t)
    tgt = obj_t @ axis_angle_to_matrix_np([0, 0, 1], 1.0).T + np.array([0.03, 0.0, 0.0])
    demo = demo_pose(shadow)
    kw = dict(src_points=obj_s, tgt_points=tgt, src_features=f_s, tgt_features=f_t)
    on = initial_poses(shadow, demo, 16, **kw)
    assert on.used_guess and on.guess is not None
    assert on.poses.labels == ("feature",) + ("feature-perturbed",) * 3 + ("yaw",) * 12
    assert np.allclose(on.poses.positions[0], on.guess.pose.position)
    off = initial_poses(shadow, demo, 16, config=InitConfig(feature_guided=False), **kw)
    assert off.guess is None and not off.used_guess and off.poses.labels == ("yaw",) * 16
    noise = dict(kw, tgt_features=rng.normal(size=f_t.shape).astype(np.float32))
    weak = initial_poses(shadow, demo, 16, config=InitConfig(min_inlier_fraction=0.6), **noise)
    assert weak.guess is not None and not weak.used_guess and weak.poses.labels == ("yaw",) * 16
    few = initial_poses(shadow, demo, 2, **kw)
    assert few.poses.labels == ("feature", "feature-perturbed")
    # Perturbations stay close to the guess.
    for b in range(1, 4):
        assert np.abs(on.poses.positions[b] - on.guess.pose.position).max() <= 0.01 + 1e-12
        assert angle_between(on.poses.rotations[b], on.guess.pose.rotation) <= np.radians(10) + 1e-9
    again = initial_poses(shadow, demo, 16, **kw)
    assert np.array_equal(again.poses.positions, on.poses.positions)


def test_initial_poses_container(shadow: HandModel) -> None:
    demo = demo_pose(shadow)
    stacked = InitialPoses.from_poses(shadow, [demo, demo], "given")
    assert len(stacked) == 2 and stacked.labels == ("given", "given")
    both = InitialPoses.concat([stacked, stacked])
    assert len(both) == 4
    back = both.pose(shadow, 3)
    assert np.allclose(back.position, demo.position) and back.joints == pytest.approx(demo.joints)
    with pytest.raises(ValueError):
        InitialPoses(np.zeros((2, 3)), np.zeros((3, 3, 3)), np.zeros((2, 22)), ("a", "b"))
