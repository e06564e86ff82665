"""Initial hand poses for the end-effector optimisation (paper §3.3; DESIGN §1).

The optimiser (:mod:`sparsedff.hand.optimize`) runs B restarts in one batch; this module chooses
where they start. Two sources of restarts are combined (:func:`initial_poses`):

* **Around the cloud** (:func:`restarts_around_cloud`). The demonstration's wrist offset from the
  source object's centroid is rotated about the vertical axis (world z) through the target
  cloud's centroid by stratified yaws (``2π (i + u) / n``, one shared random ``u``), plus a small
  tilt about a random horizontal axis. The hand keeps the demo's joint angles, opened by a
  fraction towards the flat hand. These cover every approach direction around the object.
* **Feature-guided** (:func:`feature_guided_guess`). Source points within ``region_radius_m`` of
  the demo hand's keypoints (the demo region) are matched to target points by *mutual nearest
  neighbours of cosine similarity* (features normalised to unit length; each region point's
  best target point whose best region point is that same point). A rigid transform
  ``T_tgt_src`` is fitted robustly (:mod:`sparsedff.hand.rigid_fit`): RANSAC over 3-point
  samples (vectorised Kabsch on all samples at once, samples rejected early unless their three
  pairwise distances agree within 10 % between source and target and span at least a
  centimetre), then Kabsch refinement on the inliers (residual below ``inlier_threshold_m``),
  repeated until the inlier set stops changing.
  The demo pose moved by ``T_tgt_src`` is the guess; its support is the inlier fraction of the
  mutual matches. With adequate support (``min_inlier_fraction`` and ``min_inliers``) the guess
  and ``feature_restarts - 1`` small perturbations of it replace as many around-the-cloud
  restarts; otherwise all restarts go around the cloud. ``feature_guided=False`` turns it off
  (the ablation).

Everything is deterministic for a seed. Frames: positions are world metres; ``rotations`` are
``R_world_root`` (the Shadow Hand's root frame is ``palm``, see :mod:`sparsedff.hand.model`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch
from pykdtree.kdtree import KDTree
from pydantic import BaseModel, ConfigDict, Field

from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose
from sparsedff.hand.rigid_fit import RigidFit, ransac_rigid
from sparsedff.transforms import axis_angle_to_matrix_np

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class InitConfig(BaseModel):
    """How the restarts are initialised (the mix of feature-guided and around-the-cloud poses)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    feature_guided: bool = Field(
        True, description="Use the feature-guided rigid guess (False: around-the-cloud only, the ablation)."
    )
    feature_restarts: int = Field(
        4, ge=1, description="Restarts seeded by an adequate feature-guided guess: the guess plus perturbations."
    )
    region_radius_m: float = Field(
        0.08, gt=0, description="Demo region: source points within this distance of a demo hand keypoint, metres."
    )
    max_region_points: int = Field(
        1000, ge=3, description="Region points matched at most (a deterministic random subset beyond)."
    )
    max_target_points: int = Field(
        4000, ge=3, description="Target points matched at most (a deterministic random subset beyond)."
    )
    inlier_threshold_m: float = Field(
        0.015, gt=0, description="RANSAC/Kabsch inlier residual, metres (1.5 cm)."
    )
    ransac_samples: int = Field(2000, ge=1, description="3-point RANSAC hypotheses drawn.")
    min_inlier_fraction: float = Field(
        0.2, ge=0, le=1, description="Least inlier fraction of the mutual matches for the guess to be used."
    )
    min_inliers: int = Field(6, ge=3, description="Least number of inliers for the guess to be used.")
    perturb_rotation_deg: float = Field(
        10.0, ge=0, description="Perturbations of the guess: rotation angle up to this, about the palm."
    )
    perturb_translation_m: float = Field(
        0.01, ge=0, description="Perturbations of the guess: translation up to this per axis, metres."
    )
    tilt_deg: float = Field(
        10.0, ge=0, description="Around-the-cloud restarts: tilt up to this about a random horizontal axis."
    )
    open_fraction: float = Field(
        0.2, ge=0, le=1, description="Demo joints blended this far towards the flat hand (default_q)."
    )
    seed: int = Field(0, description="Seed of every random draw here.")


@dataclass(frozen=True)
class InitialPoses:
    """B starting poses of the optimiser.

    Attributes:
        positions: (B, 3) float64 world positions of the root frame, metres.
        rotations: (B, 3, 3) float64 ``R_world_root``.
        q: (B, J) float64 joint vectors (the optimiser keeps only the free joints and
            re-expands the coupled ones).
        labels: (B,) where each came from: ``"feature"``, ``"feature-perturbed"``, ``"yaw"``.
    """

    positions: FloatArray
    rotations: FloatArray
    q: FloatArray
    labels: tuple[str, ...]

    def __post_init__(self) -> None:
        B = self.positions.shape[0]
        if (
            self.positions.shape != (B, 3)
            or self.rotations.shape != (B, 3, 3)
            or self.q.ndim != 2
            or self.q.shape[0] != B
            or len(self.labels) != B
        ):
            raise ValueError(
                f"inconsistent initial poses: positions {self.positions.shape}, rotations "
                f"{self.rotations.shape}, q {self.q.shape}, {len(self.labels)} labels"
            )

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    @classmethod
    def from_poses(cls, hand: HandModel, poses: Sequence[HandPose], label: str = "given") -> InitialPoses:
        """Stack :class:`HandPose` objects (all labelled ``label``)."""
        arrays = [p.to_arrays(hand) for p in poses]
        return cls(
            positions=np.stack([a[0] for a in arrays]),
            rotations=np.stack([a[1] for a in arrays]),
            q=np.stack([a[2] for a in arrays]),
            labels=(label,) * len(arrays),
        )

    @classmethod
    def concat(cls, parts: Sequence[InitialPoses]) -> InitialPoses:
        """Concatenate along the batch."""
        return cls(
            positions=np.concatenate([p.positions for p in parts]),
            rotations=np.concatenate([p.rotations for p in parts]),
            q=np.concatenate([p.q for p in parts]),
            labels=tuple(label for p in parts for label in p.labels),
        )

    def pose(self, hand: HandModel, index: int) -> HandPose:
        """One restart as a :class:`HandPose`."""
        return HandPose.from_arrays(hand, self.positions[index], self.rotations[index], self.q[index])


@dataclass(frozen=True)
class FeatureGuess:
    """The feature-guided initial pose.

    Attributes:
        pose: the demo pose moved by ``fit.T`` (``T_tgt_src``), joints unchanged.
        fit: the rigid fit of the mutual matches.
        num_matches: number of mutual nearest-neighbour matches.
        source_index: (M,) indices into the source points of the matches.
        target_index: (M,) indices into the target points of the matches.
    """

    pose: HandPose
    fit: RigidFit
    num_matches: int
    source_index: IntArray
    target_index: IntArray

    @property
    def inlier_fraction(self) -> float:
        """The fit's inlier fraction of the matches."""
        return self.fit.inlier_fraction


# ---------------------------------------------------------------------- rotations


def _random_rotations(rng: np.random.Generator, n: int, max_angle: float) -> FloatArray:
    """(n, 3, 3) rotations about uniform random axes by angles uniform in [0, max_angle]."""
    axes = rng.normal(size=(n, 3))
    return axis_angle_to_matrix_np(axes, rng.uniform(0.0, max_angle, size=n))


def _open(hand: HandModel, q: FloatArray, fraction: float) -> FloatArray:
    """Blend joint vectors ``(..., J)`` towards the flat hand in free-joint space, re-expanded."""
    q_free = hand.reduce(torch.as_tensor(q, dtype=torch.float64))
    flat = hand.reduce(torch.as_tensor(hand.default_q(), dtype=torch.float64))
    return hand.expand((1.0 - fraction) * q_free + fraction * flat).numpy()


# ---------------------------------------------------------------------- around the cloud


def restarts_around_cloud(
    object_points: npt.ArrayLike,
    demo_pose: HandPose,
    B: int,
    seed: int = 0,
    *,
    hand: HandModel,
    source_centroid: npt.ArrayLike,
    tilt_deg: float = 10.0,
    open_fraction: float = 0.2,
) -> InitialPoses:
    """B wrist poses around the target cloud at stratified yaws.

    Restart i rotates the demo's offset from the source centroid, ``p_demo - c_src``, and its
    orientation by ``R_i = R_tilt,i · R_z(yaw_i)`` about the target centroid ``c_tgt``:
    ``p_i = c_tgt + R_i (p_demo - c_src)``, ``R_world_root,i = R_i R_demo``, with
    ``yaw_i = 2π (i + u) / B`` (``u`` uniform, shared) and a tilt about a random horizontal axis
    by up to ``tilt_deg``. Joints: the demo's, opened by ``open_fraction`` towards the flat hand.

    Args:
        object_points: (N, 3) target cloud, world metres.
        demo_pose: the demonstration (source scene) pose.
        B: number of restarts.
        seed: seed of ``u``, the tilt axes and angles.
        hand: the hand (joint order, couplings).
        source_centroid: (3,) centroid of the source object cloud, world metres.
        tilt_deg: largest tilt, degrees.
        open_fraction: 0 keeps the demo's joints, 1 the flat hand.
    """
    if B < 0:
        raise ValueError(f"B must be non-negative, got {B}")
    x = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    c_tgt = x.mean(0)
    c_src = np.asarray(source_centroid, dtype=np.float64).reshape(3)
    p, R, q = demo_pose.to_arrays(hand)
    rng = np.random.default_rng(seed)
    yaws = 2.0 * np.pi * (np.arange(B) + rng.uniform()) / max(B, 1)
    Rz = axis_angle_to_matrix_np(np.tile([0.0, 0.0, 1.0], (B, 1)), yaws)
    phi = rng.uniform(0.0, 2.0 * np.pi, size=B)
    horizontal = np.stack([np.cos(phi), np.sin(phi), np.zeros(B)], -1)
    R_tilt = axis_angle_to_matrix_np(horizontal, rng.uniform(-1.0, 1.0, size=B) * np.radians(tilt_deg))
    R_i = R_tilt @ Rz
    q_open = _open(hand, q, open_fraction)
    return InitialPoses(
        positions=c_tgt + (R_i @ (p - c_src)[:, None])[..., 0],
        rotations=R_i @ R,
        q=np.tile(q_open, (B, 1)),
        labels=("yaw",) * B,
    )


# ---------------------------------------------------------------------- feature matching


def _unit(f: FloatArray) -> FloatArray:
    return f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)


def mutual_nearest_neighbours(
    src_features: npt.ArrayLike, tgt_features: npt.ArrayLike, block: int = 1024
) -> tuple[IntArray, IntArray]:
    """Mutual nearest neighbours by cosine similarity.

    Args:
        src_features: (M, C) features.
        tgt_features: (N, C) features.
        block: source rows per similarity block (bounds the (block, N) temporary).

    Returns:
        ``(i, j)`` index arrays (K,): ``j`` is the target most similar to source ``i`` and
        ``i`` the source most similar to target ``j`` (ties: the lowest index).
    """
    a = _unit(np.asarray(src_features, dtype=np.float32))
    b = _unit(np.asarray(tgt_features, dtype=np.float32))
    M, N = a.shape[0], b.shape[0]
    if M == 0 or N == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    fwd = np.empty(M, dtype=np.int64)
    back_best = np.full(N, -np.inf, dtype=np.float32)
    back = np.zeros(N, dtype=np.int64)
    for s in range(0, M, block):
        S = a[s : s + block] @ b.T
        fwd[s : s + block] = S.argmax(1)
        col = S.argmax(0)
        val = S[col, np.arange(N)]
        better = val > back_best
        back_best[better] = val[better]
        back[better] = col[better] + s
    i = np.arange(M)
    mutual = back[fwd] == i
    return i[mutual], fwd[mutual]


def _subset(rng: np.random.Generator, n: int, limit: int) -> IntArray:
    """Sorted indices of a random subset of at most ``limit`` of ``n`` items (all if n ≤ limit)."""
    if n <= limit:
        return np.arange(n, dtype=np.int64)
    return np.sort(rng.choice(n, size=limit, replace=False)).astype(np.int64)


def demo_region(
    hand: HandModel, demo_pose: HandPose, src_points: npt.ArrayLike, radius: float
) -> npt.NDArray[np.bool_]:
    """(M,) mask of source points within ``radius`` of a keypoint of the demo hand."""
    p, R, q = demo_pose.to_arrays(hand)
    T = hand.forward(
        torch.as_tensor(p)[None], torch.as_tensor(R)[None], torch.as_tensor(q)[None]
    )
    keypoints = hand.keypoints_world(T)[0].numpy()
    x = np.asarray(src_points, dtype=np.float64).reshape(-1, 3)
    d, _ = KDTree(keypoints).query(x, k=1)
    return np.asarray(d <= radius)


def feature_guided_guess(
    src_points: npt.ArrayLike,
    src_features: npt.ArrayLike,
    tgt_points: npt.ArrayLike,
    tgt_features: npt.ArrayLike,
    demo_pose: HandPose,
    region_radius: float = 0.08,
    *,
    hand: HandModel,
    config: InitConfig | None = None,
) -> FeatureGuess:
    """Transfer the demo pose by a rigid fit of feature matches between the demo region and the target.

    Args:
        src_points: (M, 3) source cloud, world metres.
        src_features: (M, C) its features.
        tgt_points: (N, 3) target cloud, world metres.
        tgt_features: (N, C) its features (same C).
        demo_pose: the demonstration pose in the source scene.
        region_radius: demo region radius, metres (overrides ``config.region_radius_m``).
        hand: the hand (demo keypoints).
        config: subset sizes, RANSAC threshold, samples and seed.

    Returns:
        :class:`FeatureGuess` (``pose`` = ``T_tgt_src · demo``; check ``inlier_fraction``).
    """
    cfg = config or InitConfig()
    xs = np.asarray(src_points, dtype=np.float64).reshape(-1, 3)
    xt = np.asarray(tgt_points, dtype=np.float64).reshape(-1, 3)
    fs = np.asarray(src_features)
    ft = np.asarray(tgt_features)
    if fs.shape[0] != xs.shape[0] or ft.shape[0] != xt.shape[0] or fs.shape[1:] != ft.shape[1:]:
        raise ValueError(
            f"points and features disagree: source {xs.shape}/{fs.shape}, target {xt.shape}/{ft.shape}"
        )
    rng = np.random.default_rng(cfg.seed)
    region = np.flatnonzero(demo_region(hand, demo_pose, xs, region_radius))
    region = region[_subset(rng, region.size, cfg.max_region_points)]
    target = _subset(rng, xt.shape[0], cfg.max_target_points)
    i, j = mutual_nearest_neighbours(fs[region], ft[target])
    si, tj = region[i], target[j]
    fit = ransac_rigid(
        xs[si], xt[tj], threshold=cfg.inlier_threshold_m, samples=cfg.ransac_samples, seed=cfg.seed
    )
    p, R, q = demo_pose.to_arrays(hand)
    R_fit, t_fit = fit.T[:3, :3], fit.T[:3, 3]
    pose = HandPose.from_arrays(hand, R_fit @ p + t_fit, R_fit @ R, q)
    return FeatureGuess(pose=pose, fit=fit, num_matches=int(si.size), source_index=si, target_index=tj)


def perturb(
    hand: HandModel,
    pose: HandPose,
    n: int,
    *,
    rotation_deg: float,
    translation_m: float,
    open_fraction: float,
    seed: int,
) -> InitialPoses:
    """``n`` perturbations of a pose: a rotation about the palm (root) origin by up to
    ``rotation_deg`` about a random axis, a translation up to ``translation_m`` per axis, and
    the joints opened by ``open_fraction``."""
    p, R, q = pose.to_arrays(hand)
    rng = np.random.default_rng(seed)
    dR = _random_rotations(rng, n, np.radians(rotation_deg))
    dt = rng.uniform(-translation_m, translation_m, size=(n, 3))
    return InitialPoses(
        positions=p + dt,
        rotations=dR @ R,
        q=np.tile(_open(hand, q, open_fraction), (n, 1)),
        labels=("feature-perturbed",) * n,
    )


@dataclass(frozen=True)
class InitResult:
    """The restarts and what the feature-guided step found.

    Attributes:
        poses: the B initial poses.
        guess: the feature-guided guess (``None`` when turned off).
        used_guess: whether the guess had adequate support and seeded restarts.
    """

    poses: InitialPoses
    guess: FeatureGuess | None
    used_guess: bool


def initial_poses(
    hand: HandModel,
    demo_pose: HandPose,
    restarts: int,
    *,
    src_points: npt.ArrayLike,
    tgt_points: npt.ArrayLike,
    src_features: npt.ArrayLike | None = None,
    tgt_features: npt.ArrayLike | None = None,
    config: InitConfig | None = None,
) -> InitResult:
    """The optimiser's B restarts: feature-guided (if adequate) plus around-the-cloud.

    With ``config.feature_guided`` and both feature arrays given, :func:`feature_guided_guess`
    runs; if its inlier fraction is at least ``min_inlier_fraction`` and it has at least
    ``min_inliers`` inliers, the first ``min(feature_restarts, restarts)`` restarts are the guess
    (joints as in the demo) and perturbations of it; the rest come from
    :func:`restarts_around_cloud`.

    Args:
        hand: the hand.
        demo_pose: the demonstration pose (source scene).
        restarts: B.
        src_points: (M, 3) source cloud (its centroid anchors the around-the-cloud offsets).
        tgt_points: (N, 3) target cloud.
        src_features: (M, C) source features for matching.
        tgt_features: (N, C) target features for matching.
        config: the mix and its parameters.
    """
    cfg = config or InitConfig()
    xs = np.asarray(src_points, dtype=np.float64).reshape(-1, 3)
    guess = None
    used = False
    parts: list[InitialPoses] = []
    if cfg.feature_guided and src_features is not None and tgt_features is not None:
        guess = feature_guided_guess(
            xs, src_features, tgt_points, tgt_features, demo_pose, cfg.region_radius_m,
            hand=hand, config=cfg,
        )
        used = guess.fit.inlier_fraction >= cfg.min_inlier_fraction and (
            guess.fit.num_inliers >= cfg.min_inliers
        )
        if used:
            n = min(cfg.feature_restarts, restarts)
            parts.append(InitialPoses.from_poses(hand, [guess.pose], "feature"))
            if n > 1:
                parts.append(
                    perturb(
                        hand, guess.pose, n - 1, rotation_deg=cfg.perturb_rotation_deg,
                        translation_m=cfg.perturb_translation_m, open_fraction=cfg.open_fraction,
                        seed=cfg.seed + 1,
                    )
                )
    rest = restarts - sum(len(p) for p in parts)
    parts.append(
        restarts_around_cloud(
            tgt_points, demo_pose, rest, cfg.seed, hand=hand, source_centroid=xs.mean(0),
            tilt_deg=cfg.tilt_deg, open_fraction=cfg.open_fraction,
        )
    )
    return InitResult(poses=InitialPoses.concat(parts), guess=guess, used_guess=used)
