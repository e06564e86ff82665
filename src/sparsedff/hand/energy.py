"""The grasp energy of the end-effector optimisation (paper §3.3, eq. 4–6; DexGraspNet conventions).

:class:`GraspEnergy` is the energy that :func:`~sparsedff.hand.optimize.optimize_grasp`
minimises and reports — the optimiser evaluates nothing else; its docstring states every term,
weight and shape as computed. The terms are the functions below (the penetration term and the
primitives' signed distances are in :mod:`sparsedff.hand.penetration`); each returns one value
per batch element ``(B,)`` and is differentiable with respect to its tensor inputs:

* :func:`e_feature` — mean absolute difference of the query points' features, averaged over
  points and channels (the paper's ``|·|``; ``torch.nn.L1Loss`` with its default mean, as in
  the reference code). :class:`GraspEnergy` evaluates it, for a
  :class:`~sparsedff.field.field.FeatureField` target, fused with the field's far blend
  (:meth:`~sparsedff.field.fast_query.FastFieldQuery.feature_energy`).
* :func:`~sparsedff.hand.penetration.e_penetration` — ``Σ_x∈X 1[x inside the hand] · d(x,
  ∂hand)``, the depth of every object point inside the hand's collision primitives (a point
  inside several counts once, with its largest depth), summed over points.
* :func:`e_self_penetration` — ``Σ_{p≠q} max(δ - ‖p - q‖, 0)`` over keypoints on different
  links, δ = 2 cm, summed over ordered pairs as the paper's double sum (each unordered pair
  counts twice). Pairs on the same link and on *adjacent* links are left out: link ``a`` and
  its nearest ancestor that carries keypoints (e.g. a proximal phalanx and the palm, across
  a geometry-less body), because they touch at their joint by construction.
* :func:`e_joint_limits` — ``Σ_j max(lo_j - q_j, 0) + max(q_j - hi_j, 0)``, the L1 violation.
* :func:`e_surface_distance` — beyond the paper, ``λdist · E_dist``: the mean change of each
  query point's distance to the object surface against the demonstration (off with
  ``surface_distance=0``; see the function).
* :func:`e_joint_prior` — beyond the paper, ``λprior · E_prior``: the free joints' mean
  distance to the demonstration's (off with ``joint_prior=0``).
* :func:`~sparsedff.hand.inside.e_inside` — beyond the paper, ``λin · E_in``: how deep the
  hand's cores are below the target surface, seen through the cloud's normals (off with
  ``inside=0`` or without normals).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field

from sparsedff.field.fast_query import FastFieldQuery, field_function
from sparsedff.hand.chain import chain_gradient
from sparsedff.hand.geometry import LinkPoints
from sparsedff.hand.inside import TargetSurface, e_inside
from sparsedff.hand.model import HandModel
from sparsedff.hand.penetration import e_penetration

#: Default λdist of the surface-distance term (per metre), chosen on validation placements.
SURFACE_DISTANCE_WEIGHT = 0.5
#: Default λprior of the joint-prior term (per radian), chosen on validation placements.
JOINT_PRIOR_WEIGHT = 0.0
#: Default λin of the inside term (per metre): off (tried on validation placements, docs/hand.md).
INSIDE_WEIGHT = 0.0


class EnergyWeights(BaseModel):
    """Weights of the energy terms; the defaults are the paper's (λpen, λspen, λpose)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    feature: float = Field(1.0, ge=0, description="Weight of the feature term E_feat.")
    penetration: float = Field(0.1, ge=0, description="λpen, weight of hand–object penetration.")
    self_penetration: float = Field(0.01, ge=0, description="λspen, weight of self-penetration.")
    joint_limits: float = Field(0.01, ge=0, description="λpose, weight of the joint-limit term.")
    self_penetration_delta_m: float = Field(
        0.02, gt=0, description="δ of the self-penetration term, metres (2 cm as in DexGraspNet)."
    )
    surface_distance: float = Field(
        SURFACE_DISTANCE_WEIGHT, ge=0,
        description="λdist, weight of E_dist per metre (not in the paper; 0 turns it off; chosen on "
        "validation placements, docs/hand.md).",
    )
    surface_distance_cap_m: float = Field(
        0.05, gt=0, description="Distances beyond this count as this in E_dist (the field's cutoff)."
    )
    contact_weight: float = Field(
        1.0, gt=0,
        description="Weight in E_dist of the demo's contact points (query points within contact_m of "
        "the source surface) against the others' 1: above 1 the points that touch in the demo are "
        "asked to touch the target more than the rest to keep their clearance (1 = every point alike).",
    )
    contact_m: float = Field(
        0.01, gt=0, description="A query point closer than this to the source surface in the demo is a contact point."
    )
    joint_prior: float = Field(
        JOINT_PRIOR_WEIGHT, ge=0,
        description="λprior, weight of E_prior per radian: the free joints' mean distance to the demo's "
        "(not in the paper; 0 turns it off; chosen on validation placements, docs/hand.md).",
    )

    inside: float = Field(
        INSIDE_WEIGHT, ge=0,
        description="λin, weight of E_in per metre: the hand's cores below the target surface, seen "
        "through the cloud's normals (:func:`~sparsedff.hand.inside.e_inside`; not in the paper; 0 turns it "
        "off; the target cloud needs normals). Tried on validation placements and not adopted: docs/hand.md.",
    )
    inside_neighbours: int = Field(
        4, ge=1, description="m, the nearest cloud points whose tangent planes E_in averages."
    )
    inside_reach_m: float = Field(
        0.03, gt=0, description="Keypoints farther than this from the target cloud cost nothing in E_in."
    )

    def overridden(self, **values: float | None) -> EnergyWeights:
        """These weights with each given value that is not ``None`` in place of the field's (the
        optional weight options of ``transfer`` and ``bench run``)."""
        return self.model_copy(update={k: v for k, v in values.items() if v is not None})


@dataclass(frozen=True)
class EnergyTerms:
    """The energy terms of a batch, each ``(B,)``; ``surface_distance``, ``joint_prior`` and
    ``inside`` are ``None`` when their term is off."""

    feature: torch.Tensor
    penetration: torch.Tensor
    self_penetration: torch.Tensor
    joint_limits: torch.Tensor
    surface_distance: torch.Tensor | None = None
    joint_prior: torch.Tensor | None = None
    inside: torch.Tensor | None = None

    def total(self, weights: EnergyWeights | None = None) -> torch.Tensor:
        """(B,) weighted sum."""
        w = weights or EnergyWeights()
        total = (
            w.feature * self.feature
            + w.penetration * self.penetration
            + w.self_penetration * self.self_penetration
            + w.joint_limits * self.joint_limits
        )
        if self.surface_distance is not None:
            total = total + w.surface_distance * self.surface_distance
        if self.joint_prior is not None:
            total = total + w.joint_prior * self.joint_prior
        if self.inside is not None:
            total = total + w.inside * self.inside
        return total

    def detached(self) -> EnergyTerms:
        """These terms without their autograd history."""
        return self._map(torch.Tensor.detach)

    def cpu(self) -> EnergyTerms:
        """The terms detached and on the CPU (each term's ``.cpu()``: the same tensors there)."""
        return self._map(lambda v: v.detach().cpu())

    def _map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> EnergyTerms:
        values = (getattr(self, f.name) for f in dataclasses.fields(self))
        return EnergyTerms(*(None if v is None else fn(v) for v in values))

    def as_dict(self, index: int, weights: EnergyWeights | None = None) -> dict[str, float]:
        """One batch element as the ``energy`` object of a result file (DESIGN §3.3);
        ``surface_distance``, ``joint_prior`` and ``inside`` only when their term is on."""
        out = {
            "total": float(self.total(weights)[index]),
            "feature": float(self.feature[index]),
            "penetration": float(self.penetration[index]),
            "self_penetration": float(self.self_penetration[index]),
            "joint_limits": float(self.joint_limits[index]),
        }
        if self.surface_distance is not None:
            out["surface_distance"] = float(self.surface_distance[index])
        if self.joint_prior is not None:
            out["joint_prior"] = float(self.joint_prior[index])
        if self.inside is not None:
            out["inside"] = float(self.inside[index])
        return out


# ---------------------------------------------------------------------- energies


def e_feature(f_src: torch.Tensor, f_tgt: torch.Tensor) -> torch.Tensor:
    """Feature term: mean over points and channels of ``|f_src - f_tgt|``.

    Args:
        f_src: (Q, C) or (B, Q, C) features of the demonstration's query points.
        f_tgt: (B, Q, C) features of the candidate poses' query points.

    Returns:
        (B,)
    """
    return (f_src - f_tgt).abs().mean(dim=(-2, -1))


def e_surface_distance(d_src: torch.Tensor, d_tgt: torch.Tensor, cap_m: float = 0.05,
                       point_weight: torch.Tensor | None = None) -> torch.Tensor:
    """Surface-distance term: mean over points of ``|min(d_tgt, cap) − min(d_src, cap)|``
    (weighted by ``point_weight`` when given).

    Each hand query point should keep the distance to the object's surface (the nearest cloud
    point) that it had in the demonstration. The feature term alone does not ask for this
    where the features of the two objects differ (another instance or category): far from
    every cloud point the field fades to the neutral feature, and a hand hovering off the
    object can then match the demo's many off-surface points better than a hand at a
    dissimilar surface. Not in the paper (docs/hand.md measures it).

    Args:
        d_src: (Q,) distances of the demo's query points to the source cloud, metres.
        d_tgt: (B, Q) distances of the candidates' query points to the target cloud.
        cap_m: distances beyond this count as this.
        point_weight: (Q,) non-negative weights of the points, not all 0 (``None``: the plain
            mean): ``Σ_q w_q |…| / Σ_q w_q`` (:func:`contact_point_weight`).

    Returns:
        (B,) metres.
    """
    gap = (d_tgt.clamp(max=cap_m) - d_src.clamp(max=cap_m)).abs()
    if point_weight is None:
        return gap.mean(dim=-1)
    w = point_weight.to(gap.dtype)
    return (gap * w).sum(dim=-1) / w.sum()


def contact_point_weight(d_src: torch.Tensor, weights: EnergyWeights) -> torch.Tensor | None:
    """(Q,) the weight of each query point in ``E_dist``: ``contact_weight`` for the demo's contact
    points (``d_src < contact_m``), 1 for the others; ``None`` (the plain mean) when
    ``contact_weight`` is 1 or the demo has no contact point."""
    contact = d_src < weights.contact_m
    if weights.contact_weight == 1.0 or not bool(contact.any()):
        return None
    return torch.where(contact, weights.contact_weight, 1.0).to(d_src.dtype)


def e_joint_prior(q_free: torch.Tensor, q_prior: torch.Tensor) -> torch.Tensor:
    """Joint-prior term: mean over the free joints of ``|q − q_prior|``.

    The feature term hardly constrains the joints: starting at the true pose with perfect
    features, it alone moves the drill demo's joints by 0.06–0.12 rad rms (docs/benchmark.md,
    the diagnosis), and a grasp like the drill's fails under joint errors of that size. This
    keeps the demo's hand shape where nothing in the target asks for another. Not in the paper.

    Args:
        q_free: (B, F) free joints of the candidates.
        q_prior: (F,) free joints of the demonstration.

    Returns:
        (B,) radians.
    """
    return (q_free - q_prior).abs().mean(dim=-1)



def _cache_key(link_ids: npt.ArrayLike, link_parents: npt.ArrayLike | None,
               exclude: Sequence[tuple[int, int]] = ()) -> tuple[bytes, bytes | None, frozenset[frozenset[int]]]:
    ids = np.ascontiguousarray(np.asarray(link_ids, dtype=np.int64)).tobytes()
    excluded = frozenset(frozenset((int(a), int(b))) for a, b in exclude)
    if link_parents is None:
        return ids, None, excluded
    return ids, np.ascontiguousarray(np.asarray(link_parents, dtype=np.int64)).tobytes(), excluded


@functools.lru_cache(maxsize=16)
def _pairs(link_ids: bytes, link_parents: bytes | None,
           exclude: frozenset[frozenset[int]] = frozenset()) -> tuple[npt.NDArray[np.int64], ...]:
    ids = np.frombuffer(link_ids, dtype=np.int64)
    carrying = set(ids.tolist())
    geometric_parent: dict[int, int] = {}
    if link_parents is not None:
        parents = np.frombuffer(link_parents, dtype=np.int64)
        for link in carrying:
            a = int(parents[link])
            while a >= 0 and a not in carrying:
                a = int(parents[a])
            geometric_parent[link] = a
    gp = np.asarray([geometric_parent.get(int(l), -1) for l in ids], dtype=np.int64)
    i, j = np.triu_indices(len(ids), k=1)
    keep = (ids[i] != ids[j]) & (gp[i] != ids[j]) & (gp[j] != ids[i])
    if exclude:
        keep &= np.asarray([frozenset((int(a), int(b))) not in exclude for a, b in zip(ids[i], ids[j], strict=True)],
                           dtype=bool)
    return i[keep], j[keep]


@functools.lru_cache(maxsize=16)
def _pair_mask(link_ids: bytes, link_parents: bytes | None,
               exclude: frozenset[frozenset[int]] = frozenset()) -> npt.NDArray[np.bool_]:
    K = len(link_ids) // 8
    i, j = _pairs(link_ids, link_parents, exclude)
    mask = np.zeros((K, K), dtype=np.bool_)
    mask[i, j] = True
    return mask


def self_penetration_pairs(
    link_ids: npt.ArrayLike, link_parents: npt.ArrayLike | None = None, exclude: Sequence[tuple[int, int]] = ()
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Keypoint pairs ``(i, j)``, ``i < j``, that the self-penetration term looks at.

    Args:
        link_ids: (K,) link of each keypoint.
        link_parents: (L,) parent link of each link (-1 for the root); without it only pairs
            on the same link are left out.
        exclude: link pairs left out too (:attr:`HandModel.self_collision_exclude`).
    """
    i, j = _pairs(*_cache_key(link_ids, link_parents, exclude))
    return i, j


def e_self_penetration(
    keypoints: torch.Tensor,
    link_ids: npt.ArrayLike,
    delta: float = 0.02,
    *,
    link_parents: npt.ArrayLike | None = None,
    exclude: Sequence[tuple[int, int]] = (),
) -> torch.Tensor:
    """Self-penetration: ``Σ_{p≠q} max(δ - ‖p - q‖, 0)`` over keypoints of non-adjacent links.

    Args:
        keypoints: (B, K, 3) world keypoints (:meth:`HandModel.keypoints_world`).
        link_ids: (K,) link of each keypoint.
        delta: δ, metres.
        link_parents: (L,) link parents (:attr:`HandModel.link_parents`) to leave out adjacent
            links; ``None`` leaves out only same-link pairs.
        exclude: link pairs left out too (:attr:`HandModel.self_collision_exclude`).

    Returns:
        (B,) metres, each unordered pair counted twice (ordered pairs, as in the paper).

    Distances come from one batched Gram matrix of the centred keypoints (cheaper on the CPU
    than gathering the pairs); the centring keeps float32 cancellation below 1e-7 m.
    """
    pairs = _pair_mask(*_cache_key(link_ids, link_parents, exclude))
    mask = torch.from_numpy(pairs).to(dtype=keypoints.dtype, device=keypoints.device)
    c = keypoints - keypoints.mean(dim=1, keepdim=True)
    sq = (c * c).sum(-1)
    d2 = torch.baddbmm(sq.unsqueeze(-1) + sq.unsqueeze(-2), c, c.transpose(1, 2), alpha=-2.0)
    d = torch.sqrt(d2.clamp_min(1e-12))
    return 2.0 * (torch.relu(delta - d) * mask).sum(dim=(-2, -1))


def e_joint_limits(q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Joint-limit term: L1 violation ``Σ_j max(lo_j - q_j, 0) + max(q_j - hi_j, 0)``.

    Args:
        q: (B, J) joint vector.
        lower, upper: (J,) limits (``±inf`` for unlimited joints).

    Returns:
        (B,) radians (metres for slides).
    """
    return (torch.relu(lower - q) + torch.relu(q - upper)).sum(-1)


# ---------------------------------------------------------------------- the grasp energy


class GraspEnergy:
    """The energy of B hand poses on a target field: what the optimiser minimises and reports.

    Shapes: B poses (restarts), Q query points on the hand, C feature channels, N object
    points, K keypoints, J joints (22 for the Shadow Hand), F free joints (18). For a pose
    with root position ``t`` (B, 3), rotation ``R`` (B, 3, 3) (``R_world_root``) and joints
    ``q`` (B, J) (couplings applied: :meth:`HandModel.expand`), forward kinematics ``T`` (B,
    L, 4, 4) places the query points ``x`` (B, Q, 3), the collision primitives and the
    keypoints in the world, and::

        E = w_feat·E_feat + λpen·E_pen + λspen·E_spen + λpose·E_pose [+ λdist·E_dist] [+ λprior·E_prior] [+ λin·E_in]

    (B,), summed left to right in this order (:meth:`EnergyTerms.total`), with
    :class:`EnergyWeights`' defaults w_feat = 1, λpen = 0.1, λspen = 0.01, λpose = 0.01 (the
    paper's), λdist = 0.5 and λprior = 0 (beyond the paper; a weight of 0 turns its term off,
    ``None`` in :class:`EnergyTerms`):

    * ``E_feat = 1/(Q·C) Σ_{q,c} |f(x_q)_c − f_src[q, c]|``, ``f`` the target field. A
      :class:`~sparsedff.field.field.FeatureField` is evaluated by
      :class:`~sparsedff.field.fast_query.FastFieldQuery` (the field's kNN IDW and far blend,
      fused with the L1; ``knn_candidates`` = K' reuses neighbours between calls, exactly),
      any other callable ``(…, 3) → (…, C)`` as it is, with :func:`e_feature`.
    * ``E_pen = scale · Σ_{n<N} max_p relu(−sdf_p(X_n))`` over the ``object_points`` X (N, 3),
      metres (:func:`~sparsedff.hand.penetration.e_penetration`); ``scale`` = N_all / N turns
      the sum over a subset into an estimate of the sum over the whole cloud.
    * ``E_spen = Σ_{i≠j} max(δ − ‖k_i − k_j‖, 0)`` over ordered pairs of the K keypoints on
      different, non-adjacent links, δ = ``self_penetration_delta_m`` (2 cm)
      (:func:`e_self_penetration`).
    * ``E_pose = Σ_{j<J} relu(lo_j − q_j) + relu(q_j − hi_j)`` (:func:`e_joint_limits`).
    * ``E_dist = 1/Q Σ_q |min(d(x_q), cap) − min(d_src[q], cap)|``, ``d`` the distance to the
      nearest point of the target field (the same neighbour search as ``E_feat``; any other
      callable needs ``nearest_distance``), cap = ``surface_distance_cap_m`` (5 cm), with
      ``d_src`` given (:func:`e_surface_distance`); with ``contact_weight`` w ≠ 1 the mean is
      weighted, w for the demo's contact points (``d_src < contact_m``), 1 for the others
      (:func:`contact_point_weight`).
    * ``E_prior = 1/F Σ_f |q_free,f − q_prior,f|``, ``q_free`` (B, F) = ``hand.reduce(q)``,
      with ``q_prior`` given (:func:`e_joint_prior`).
    * ``E_in = Σ_k relu(r_k − s(x_k))`` over the K keypoints within reach of the target cloud,
      ``s`` the signed distance to the cloud's local tangent planes (its normals face out of the
      object), with ``surface`` given (:func:`~sparsedff.hand.inside.e_inside`): a link whose
      core has gone through the observed surface, which ``E_pen`` does not see.

    Computed in the dtype of ``t, R, q`` (the optimiser: float32 during the iterations, on a
    subset of the cloud; float64 and every point at the end, :meth:`exact`); differentiable in
    ``t, R, q``.

    Args:
        hand: the hand.
        target_field: the target scene's field.
        f_src: (Q, C) the demonstration's features at the query points.
        query: the Q query points (the ones that produced ``f_src``).
        weights: the weights (default :class:`EnergyWeights`).
        d_src: (Q,) the demonstration's query points' distances to the source cloud, metres:
            turns on ``E_dist`` (when its weight is positive).
        q_prior: (F,) the demonstration's free joints: turns on ``E_prior`` (when its weight is
            positive).
        knn_candidates: K' of :class:`~sparsedff.field.fast_query.FastFieldQuery` (``None`` =
            search every call).
        surface: the target cloud with its normals (:class:`~sparsedff.hand.inside.TargetSurface`):
            turns on ``E_in`` (when its weight is positive).
    """

    def __init__(
        self,
        hand: HandModel,
        target_field: Callable[[torch.Tensor], torch.Tensor],
        f_src: torch.Tensor,
        query: LinkPoints,
        weights: EnergyWeights | None = None,
        *,
        d_src: torch.Tensor | None = None,
        q_prior: torch.Tensor | None = None,
        knn_candidates: int | None = None,
        surface: TargetSurface | None = None,
    ) -> None:
        self.hand = hand
        self.weights = weights or EnergyWeights()
        self.target_field = target_field
        self.field = field_function(target_field, knn_candidates)
        self.f_src = f_src
        self.query = query
        self.d_src = d_src if self.weights.surface_distance > 0 else None
        self.point_weight = None if self.d_src is None else contact_point_weight(self.d_src, self.weights)
        self.q_prior = q_prior if self.weights.joint_prior > 0 else None
        self.surface = surface if self.weights.inside > 0 else None
        self._radii = None if self.surface is None else torch.as_tensor(hand.keypoint_radii)  # (K,), converted once
        if self.d_src is not None and not isinstance(self.field, FastFieldQuery) and not hasattr(self.field, "nearest_distance"):
            raise TypeError("the surface-distance term needs a field with nearest_distance(q)")

    @property
    def term_names(self) -> tuple[str, ...]:
        """The terms that are on, in :class:`EnergyTerms` order."""
        names = ("feature", "penetration", "self_penetration", "joint_limits")
        return (names + ("surface_distance",) * (self.d_src is not None) + ("joint_prior",) * (self.q_prior is not None)
                + ("inside",) * (self.surface is not None))

    def exact(self) -> GraspEnergy:
        """This energy in float64 with every neighbour searched (``knn_candidates=None``): the
        optimiser's final evaluation (call it with float64 poses and every object point)."""
        return GraspEnergy(
            self.hand, self.target_field, self.f_src.double(), self.query, self.weights,
            d_src=None if self.d_src is None else self.d_src.double(),
            q_prior=None if self.q_prior is None else self.q_prior.double(), surface=self.surface,
        )

    def terms(
        self, t: torch.Tensor, R: torch.Tensor, q: torch.Tensor, object_points: torch.Tensor, scale: float = 1.0
    ) -> EnergyTerms:
        """Every term (each (B,)) at poses ``t`` (B, 3), ``R`` (B, 3, 3), ``q`` (B, J), for
        ``object_points`` (N, 3) with ``E_pen`` multiplied by ``scale``."""
        return self.terms_at(self.hand.forward(t, R, q), q, object_points, scale)

    def terms_and_gradient(
        self, t: torch.Tensor, R: torch.Tensor, q: torch.Tensor, object_points: torch.Tensor, scale: float = 1.0
    ) -> tuple[EnergyTerms, tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """:meth:`terms` (detached) and the gradient of the summed total ``Σ_b E_b`` with respect
        to ``t`` (B, 3), ``R`` (B, 3, 3) and ``q`` (B, J): autograd from the terms to the link
        poses, then :func:`~sparsedff.hand.chain.chain_gradient` (virtual work) instead of
        autograd through the forward kinematics."""
        with torch.no_grad():
            T = self.hand.forward(t, R, q)
        T = T.requires_grad_(True)
        q_leaf = q.detach().requires_grad_(True)
        with torch.enable_grad():
            terms = self.terms_at(T, q_leaf, object_points, scale, sampled=True)
            grad_T, grad_q = torch.autograd.grad(terms.total(self.weights).sum(), (T, q_leaf))
        with torch.no_grad():
            grad_t, grad_R, grad_chain = chain_gradient(self.hand, t, R, q, T.detach(), grad_T)
        return terms.detached(), (grad_t, grad_R, grad_chain + grad_q)

    def terms_at(
        self, T: torch.Tensor, q: torch.Tensor, object_points: torch.Tensor, scale: float = 1.0, *, sampled: bool = False
    ) -> EnergyTerms:
        """:meth:`terms` at link poses ``T`` (B, L, 4, 4) (``hand.forward(t, R, q)``) and joints
        ``q`` (B, J); ``sampled`` as in :meth:`FastFieldQuery.feature_energy
        <sparsedff.field.fast_query.FastFieldQuery.feature_energy>`."""
        hand = self.hand
        points = self.query.points_world(T)
        feature, nearest = self._feature(points, sampled)
        distance = None
        if self.d_src is not None:
            distance = e_surface_distance(self.d_src.to(points.dtype), nearest, self.weights.surface_distance_cap_m,
                                          self.point_weight)
        pen = e_penetration(object_points, hand.posed_primitives(T))
        keypoints = hand.keypoints_world(T)
        spen = e_self_penetration(
            keypoints,
            hand.keypoints.links,
            self.weights.self_penetration_delta_m,
            link_parents=hand.link_parents,
            exclude=hand.self_collision_exclude,
        )
        return EnergyTerms(
            feature=feature,
            penetration=pen * scale if scale != 1.0 else pen,
            self_penetration=spen,
            joint_limits=e_joint_limits(q, *hand.limits(q.dtype, q.device)),
            surface_distance=distance,
            joint_prior=None if self.q_prior is None else e_joint_prior(hand.reduce(q), self.q_prior.to(q.dtype)),
            inside=None if self.surface is None else e_inside(
                keypoints, self._radii.to(keypoints.device), self.surface,
                neighbours=self.weights.inside_neighbours, reach_m=self.weights.inside_reach_m),
        )

    def __call__(
        self, t: torch.Tensor, R: torch.Tensor, q: torch.Tensor, object_points: torch.Tensor, scale: float = 1.0
    ) -> torch.Tensor:
        """(B,) the weighted total ``E`` (:meth:`terms`, then :meth:`EnergyTerms.total`)."""
        return self.terms(t, R, q, object_points, scale).total(self.weights)

    def _feature(self, points: torch.Tensor, sampled: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``E_feat`` (B,) at (B, Q, 3) query points, and their distances to the target cloud
        (B, Q) when ``E_dist`` is on (always, for a FeatureField: the same search gives it)."""
        if isinstance(self.field, FastFieldQuery):
            return self.field.feature_energy(self.f_src, points, sampled=sampled)
        feature = e_feature(self.f_src, self.field(points))
        nearest = self.field.nearest_distance(points) if self.d_src is not None else None  # type: ignore[attr-defined]
        return feature, nearest
