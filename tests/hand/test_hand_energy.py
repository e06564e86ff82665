"""Energy terms and the grasp energy the optimiser runs (GraspEnergy): exact signed distances,
naive references, gradients, zeros at valid poses."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sparsedff.field.field import FeatureField
from sparsedff.hand.energy import (
    EnergyWeights,
    GraspEnergy,
    e_feature,
    e_joint_limits,
    e_self_penetration,
    self_penetration_pairs,
)
from sparsedff.hand.geometry import CollisionPrimitives, LinkPoints, PRIMITIVE_TYPES, PosedPrimitives
from sparsedff.hand.model import HandModel
from sparsedff.hand.penetration import (
    _near_pairs,
    e_penetration,
    sdf_box,
    sdf_capsule,
    sdf_cylinder,
    sdf_ellipsoid,
    sdf_sphere,
    signed_distance,
)
from sparsedff.hand.surface import SurfaceSamplingConfig, sample_query_points
from sparsedff.transforms import make_transform, quat_to_matrix

F64 = torch.float64


def t(*values: float) -> torch.Tensor:
    return torch.tensor(values, dtype=F64)


def single(kind: str, size: tuple[float, float, float]) -> CollisionPrimitives:
    """One primitive of a kind on link 0 at the link origin."""
    s = np.asarray(size, dtype=np.float64)
    half = {"sphere": [s[0]] * 3, "capsule": [s[0], s[0], s[1] + s[0]], "cylinder": [s[0], s[0], s[1]]}
    return CollisionPrimitives(
        names=(kind,),
        types=np.asarray([PRIMITIVE_TYPES.index(kind)]),
        links=np.zeros(1, dtype=np.int64),
        sizes=s[None],
        T_link_geom=np.eye(4)[None],
        half_extents=np.asarray(half.get(kind, s), dtype=np.float64)[None],
    )


def posed(prims: CollisionPrimitives, T: torch.Tensor) -> PosedPrimitives:
    """Primitives at world poses T (B, P, 4, 4)."""
    return PosedPrimitives(prims, T)


def random_pose(rng: np.random.Generator, B: int = 1, P: int = 1) -> torch.Tensor:
    R = quat_to_matrix(torch.tensor(rng.normal(size=(B, P, 4)), dtype=F64))
    return make_transform(R, torch.tensor(rng.normal(size=(B, P, 3)) * 0.1, dtype=F64))


def to_world(T: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    return local @ T[:3, :3].T + T[:3, 3]


# ----------------------------------------------------------------------------- signed distances


@pytest.mark.parametrize(
    ("kind", "size", "point", "expected"),
    [
        ("sphere", (0.02, 0, 0), (0.005, 0, 0), -0.015),
        ("sphere", (0.02, 0, 0), (0, 0.03, 0), 0.01),
        ("capsule", (0.01, 0.02, 0), (0.004, 0, 0.015), -0.006),
        ("capsule", (0.01, 0.02, 0), (0, 0, 0.026), -0.004),
        ("capsule", (0.01, 0.02, 0), (0, 0.013, -0.02), 0.003),
        ("capsule", (0.01, 0.02, 0), (0, 0, -0.035), 0.005),
        ("box", (0.03, 0.01, 0.02), (0.01, 0.007, 0.0), -0.003),
        ("box", (0.03, 0.01, 0.02), (0.0, 0.0, 0.0), -0.01),
        ("box", (0.03, 0.01, 0.02), (0.033, 0.014, 0.0), 0.005),
        ("cylinder", (0.01, 0.02, 0), (0.006, 0, 0.0), -0.004),
        ("cylinder", (0.01, 0.02, 0), (0.0, 0.0, 0.018), -0.002),
        ("cylinder", (0.01, 0.02, 0), (0.013, 0.0, 0.024), 0.005),
        ("ellipsoid", (0.03, 0.02, 0.015), (0, 0, 0.014), -0.001),
        ("ellipsoid", (0.03, 0.02, 0.015), (0.029, 0, 0), -0.001),
        ("ellipsoid", (0.03, 0.02, 0.015), (0, 0.0185, 0), -0.0015),
        ("ellipsoid", (0.03, 0.02, 0.015), (0, 0, 0), -0.015),
        ("ellipsoid", (0.03, 0.02, 0.015), (0, 0, 0.017), 0.002),
    ],
)
def test_signed_distance_values(kind: str, size: tuple[float, float, float], point: tuple[float, ...], expected: float) -> None:
    fn = {"sphere": sdf_sphere, "capsule": sdf_capsule, "box": sdf_box, "cylinder": sdf_cylinder,
          "ellipsoid": sdf_ellipsoid}[kind]
    assert float(fn(t(*point), t(*size))) == pytest.approx(expected, abs=1e-9)


def test_ellipsoid_depth_is_bounded_by_the_smallest_axis(rng: np.random.Generator) -> None:
    size = t(0.04, 0.02, 0.01)
    p = torch.tensor(rng.uniform(-1, 1, (2000, 3)), dtype=F64) * size
    d = sdf_ellipsoid(p, size.expand_as(p))
    inside = ((p / size) ** 2).sum(-1) < 1
    assert (d[inside] <= 0).all() and (d[~inside] >= 0).all()
    assert (d >= -0.01 - 1e-12).all()


# ----------------------------------------------------------------------------- penetration


@pytest.mark.parametrize("kind", PRIMITIVE_TYPES)
def test_penetration_exact_depth_in_a_posed_primitive(kind: str, rng: np.random.Generator) -> None:
    size = {"sphere": (0.02, 0, 0), "capsule": (0.01, 0.02, 0), "box": (0.03, 0.01, 0.02),
            "cylinder": (0.01, 0.02, 0), "ellipsoid": (0.03, 0.02, 0.015)}[kind]
    inside_local = {"sphere": (0.005, 0, 0), "capsule": (0.004, 0, 0.015), "box": (0.01, 0.007, 0),
                    "cylinder": (0.006, 0, 0), "ellipsoid": (0, 0, 0.014)}[kind]
    depth = {"sphere": 0.015, "capsule": 0.006, "box": 0.003, "cylinder": 0.004, "ellipsoid": 0.001}[kind]
    T = random_pose(rng)
    inside = to_world(T[0, 0], t(*inside_local))
    outside = to_world(T[0, 0], t(0.0, 0.0, 0.08))
    cloud = torch.stack([inside, outside])
    e = e_penetration(cloud, posed(single(kind, size), T))
    assert e.shape == (1,)
    assert float(e[0]) == pytest.approx(depth, abs=1e-9)
    assert float(e_penetration(outside[None], posed(single(kind, size), T))[0]) == 0.0


def test_penetration_agrees_with_dense_signed_distance(shadow: HandModel, rng: np.random.Generator) -> None:
    B = 4
    q = torch.tensor(rng.uniform(0, 1, (B, 22)) * (shadow.joint_limits[:, 1] - shadow.joint_limits[:, 0])
                     + shadow.joint_limits[:, 0])
    pos = torch.tensor(rng.normal(size=(B, 3)) * 0.01)
    rot = quat_to_matrix(torch.tensor(rng.normal(size=(B, 4))))
    T = shadow.forward(pos, rot, q)
    cloud = torch.tensor(rng.uniform(-0.12, 0.12, (3000, 3)) + [0, 0, 0.08])
    pp = shadow.posed_primitives(T)
    dense = signed_distance(cloud, pp)
    expected_max = torch.relu(-dense.min(dim=-1).values).sum(-1)
    expected_sum = torch.relu(-dense).sum(dim=(-2, -1))
    assert (expected_max > 0).all()
    assert torch.allclose(e_penetration(cloud, pp), expected_max, atol=1e-12)
    assert torch.allclose(e_penetration(cloud, pp, combine="sum"), expected_sum, atol=1e-12)
    batched = cloud.expand(B, -1, -1)
    assert torch.allclose(e_penetration(batched, pp), expected_max, atol=1e-12)


def test_overlapping_primitives_count_a_point_once() -> None:
    prims = CollisionPrimitives(
        names=("a", "b"),
        types=np.asarray([PRIMITIVE_TYPES.index("sphere")] * 2),
        links=np.zeros(2, dtype=np.int64),
        sizes=np.asarray([[0.02, 0, 0], [0.02, 0, 0]]),
        T_link_geom=np.stack([np.eye(4)] * 2),
        half_extents=np.full((2, 3), 0.02),
    )
    T = torch.eye(4, dtype=F64).repeat(1, 2, 1, 1)
    T[0, 1, 0, 3] = 0.01
    point = t(0.005, 0.0, 0.0)[None]
    pp = posed(prims, T)
    assert float(e_penetration(point, pp)[0]) == pytest.approx(0.015)
    assert float(e_penetration(point, pp, combine="sum")[0]) == pytest.approx(0.015 + 0.015)


def test_penetration_gradcheck(rng: np.random.Generator) -> None:
    prims = CollisionPrimitives(
        names=tuple(PRIMITIVE_TYPES),
        types=np.arange(len(PRIMITIVE_TYPES)),
        links=np.zeros(len(PRIMITIVE_TYPES), dtype=np.int64),
        sizes=np.asarray([[0.03, 0, 0], [0.02, 0.03, 0], [0.04, 0.03, 0.025], [0.02, 0.03, 0], [0.03, 0.02, 0.025]]),
        T_link_geom=np.stack([np.eye(4)] * len(PRIMITIVE_TYPES)),
        half_extents=np.asarray([[0.03] * 3, [0.02, 0.02, 0.05], [0.04, 0.03, 0.025], [0.02, 0.02, 0.03], [0.03, 0.02, 0.025]]),
    )
    T = random_pose(rng, B=2, P=len(PRIMITIVE_TYPES))
    centres = T[0, :, :3, 3]
    cloud = (centres[:, None, :] + torch.tensor(rng.normal(size=(5, 3, 3)) * 0.006)).reshape(-1, 3)
    rot = T[..., :3, :3].clone().requires_grad_()
    trans = T[..., :3, 3].clone().requires_grad_()
    cloud.requires_grad_()

    def energy(points: torch.Tensor, r: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return e_penetration(points, posed(prims, make_transform(r, p)))

    assert float(energy(cloud, rot, trans).detach()[0]) > 0
    assert torch.autograd.gradcheck(energy, (cloud, rot, trans))


def test_penetration_gradcheck_through_fk(shadow: HandModel, rng: np.random.Generator) -> None:
    base = torch.tensor(shadow.default_q())[None] + 0.3
    q0 = torch.clamp(base, torch.tensor(shadow.joint_limits[:, 0]), torch.tensor(shadow.joint_limits[:, 1]))
    eye = torch.eye(3, dtype=F64)[None]
    T0 = shadow.forward(torch.zeros(1, 3, dtype=F64), eye, q0)
    keypoints = shadow.keypoints_world(T0)[0].detach()
    cloud = keypoints + torch.tensor(rng.normal(size=keypoints.shape) * 0.002)
    q = q0.clone().requires_grad_()
    pos = torch.zeros(1, 3, dtype=F64, requires_grad=True)

    def energy(p: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        return e_penetration(cloud, shadow.posed_primitives(shadow.forward(p, eye, j)))

    assert float(energy(pos, q).detach()[0]) > 0
    assert torch.autograd.gradcheck(energy, (pos, q))


def test_open_hand_far_from_a_small_cloud_has_zero_energy(shadow: HandModel, rng: np.random.Generator) -> None:
    B = 3
    q = torch.tensor(shadow.default_q()).repeat(B, 1)
    t, R = torch.zeros(B, 3, dtype=F64), torch.eye(3, dtype=F64).repeat(B, 1, 1)
    cloud = torch.tensor(rng.normal(size=(500, 3)) * 0.02 + [0.0, -0.15, 0.1])
    query = sample_query_points(shadow, SurfaceSamplingConfig(num_points=40))
    zero_field = lambda x: torch.zeros(*x.shape[:-1], 4, dtype=x.dtype)  # noqa: E731
    energy = GraspEnergy(shadow, zero_field, torch.zeros(len(query), 4, dtype=F64), query)
    terms = energy.terms(t, R, q, cloud)
    for value in (terms.penetration, terms.self_penetration, terms.joint_limits, terms.feature, terms.total()):
        assert torch.equal(value, torch.zeros(B, dtype=F64))
    assert torch.equal(energy(t, R, q, cloud), torch.zeros(B, dtype=F64))


# ----------------------------------------------------------------------------- self-penetration


def test_default_open_hand_has_zero_self_penetration(shadow: HandModel) -> None:
    q = torch.tensor(shadow.default_q())[None]
    T = shadow.forward(torch.zeros(1, 3, dtype=F64), torch.eye(3, dtype=F64)[None], q)
    e = e_self_penetration(shadow.keypoints_world(T), shadow.keypoints.links, link_parents=shadow.link_parents)
    assert float(e[0]) == 0.0


def test_fist_has_self_penetration(shadow: HandModel) -> None:
    """Fingers curled into the palm and the thumb across them cost something."""
    q = torch.tensor(shadow.joint_limits[:, 1].copy())[None]
    q[0, shadow.joint_index("THJ0")] = -1.0
    T = shadow.forward(torch.zeros(1, 3, dtype=F64), torch.eye(3, dtype=F64)[None], q)
    e = e_self_penetration(shadow.keypoints_world(T), shadow.keypoints.links, link_parents=shadow.link_parents)
    assert float(e[0]) > 0.01


def test_self_penetration_value_and_exclusions() -> None:
    parents = np.asarray([-1, 0, 1, 0])
    links = np.asarray([0, 1, 2, 3])
    # links 1 and 3 are children of 0 (adjacent to it); 2 is a grandchild of 0.
    points = t(0, 0, 0, 0.005, 0, 0, 0.01, 0, 0, 0.0, 0.012, 0).reshape(1, 4, 3)
    i, j = self_penetration_pairs(links, parents)
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == {(0, 2), (1, 3), (2, 3)}
    d = {pair: float(torch.linalg.vector_norm(points[0, pair[0]] - points[0, pair[1]])) for pair in zip(i, j, strict=True)}
    expected = 2 * sum(max(0.02 - v, 0.0) for v in d.values())
    assert float(e_self_penetration(points, links, link_parents=parents)[0]) == pytest.approx(expected)
    same_link = e_self_penetration(points, np.zeros(4, dtype=np.int64))
    assert float(same_link[0]) == 0.0
    assert float(e_self_penetration(points, links, 0.001, link_parents=parents)[0]) == 0.0


def test_adjacency_skips_links_without_keypoints() -> None:
    """A proximal phalanx is adjacent to the palm across the geometry-less knuckle."""
    parents = np.asarray([-1, 0, 1, 2])
    links = np.asarray([0, 2, 3])
    i, j = self_penetration_pairs(links, parents)
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == {(0, 2)}


def test_self_penetration_gradcheck(rng: np.random.Generator) -> None:
    links = np.asarray([0, 1, 2, 3, 4, 5])
    kp = torch.tensor(rng.normal(size=(2, 6, 3)) * 0.008, requires_grad=True)
    assert torch.autograd.gradcheck(lambda k: e_self_penetration(k, links), (kp,))


# ----------------------------------------------------------------------------- joint limits, features


def test_joint_limits_zero_inside_and_exact_outside() -> None:
    lo, hi = t(0.0, -1.0, -math.inf), t(1.0, 1.0, math.inf)
    inside = t(0.5, 0.0, 100.0)[None]
    outside = t(1.25, -1.5, -100.0)[None]
    assert float(e_joint_limits(inside, lo, hi)[0]) == 0.0
    assert float(e_joint_limits(outside, lo, hi)[0]) == pytest.approx(0.25 + 0.5)
    q = t(1.25, -1.5, 0.3, 0.5, 0.2, -0.5).reshape(2, 3).requires_grad_()
    assert torch.autograd.gradcheck(lambda x: e_joint_limits(x, lo, hi), (q,))


def test_shadow_limits_energy(shadow: HandModel) -> None:
    lo, hi = shadow.limits(F64)
    q = torch.tensor(shadow.default_q())[None]
    assert float(e_joint_limits(q, lo, hi)[0]) == 0.0
    q[0, shadow.joint_index("FFJ2")] = -0.1
    q[0, shadow.joint_index("THJ4")] = 1.147
    assert float(e_joint_limits(q, lo, hi)[0]) == pytest.approx(0.2)


def test_feature_term(rng: np.random.Generator) -> None:
    f_src = torch.tensor(rng.normal(size=(7, 5)), requires_grad=True)
    f_tgt = torch.tensor(rng.normal(size=(3, 7, 5)), requires_grad=True)
    e = e_feature(f_src, f_tgt)
    assert e.shape == (3,)
    assert torch.allclose(e, (f_src[None] - f_tgt).abs().mean(dim=(1, 2)))
    assert torch.allclose(e_feature(f_tgt, f_tgt), torch.zeros(3, dtype=F64))
    assert torch.allclose(e_feature(f_src.expand(3, -1, -1), f_tgt), e)
    assert torch.autograd.gradcheck(e_feature, (f_src, f_tgt))


def test_weights_are_the_papers() -> None:
    w = EnergyWeights()
    assert (w.feature, w.penetration, w.self_penetration, w.joint_limits) == (1.0, 0.1, 0.01, 0.01)
    assert w.self_penetration_delta_m == 0.02
    with pytest.raises(ValueError):
        EnergyWeights(penetration=-1.0)


def test_grasp_energy_total_and_dict(shadow: HandModel) -> None:
    B = 2
    q = torch.tensor(shadow.default_q()).repeat(B, 1)
    q[:, shadow.joint_index("FFJ2")] = -0.5
    t, R = torch.zeros(B, 3, dtype=F64), torch.eye(3, dtype=F64).repeat(B, 1, 1)
    cloud = shadow.keypoints_world(shadow.forward(t, R, q))[0].detach()
    query = sample_query_points(shadow, SurfaceSamplingConfig(num_points=40))
    ones = lambda x: torch.ones(*x.shape[:-1], 3, dtype=x.dtype)  # noqa: E731
    w = EnergyWeights()
    energy = GraspEnergy(shadow, ones, torch.zeros(len(query), 3, dtype=F64), query, w)
    terms = energy.terms(t, R, q, cloud)
    expected = terms.feature + 0.1 * terms.penetration + 0.01 * terms.self_penetration + 0.01 * terms.joint_limits
    assert torch.allclose(terms.total(w), expected)
    assert torch.equal(energy(t, R, q, cloud), terms.total(w))
    assert energy.term_names == ("feature", "penetration", "self_penetration", "joint_limits")
    record = terms.as_dict(0)
    assert set(record) == {"total", "feature", "penetration", "self_penetration", "joint_limits"}
    assert record["joint_limits"] == pytest.approx(0.5)
    assert record["feature"] == pytest.approx(1.0)
    assert record["penetration"] > 0
    assert torch.equal(energy.terms(t, R, q, cloud, scale=2.5).penetration, 2.5 * terms.penetration)
    with pytest.raises(TypeError, match="nearest_distance"):
        GraspEnergy(shadow, ones, torch.zeros(len(query), 3), query, d_src=torch.zeros(len(query)))


def test_near_pairs_hold_every_point_inside_a_primitive(shadow: HandModel, rng: np.random.Generator) -> None:
    """The box prefilter keeps every pair with a positive depth, in (b, p, n) order, for
    shared and per-batch clouds, also when most boxes are far from the cloud."""
    B = 6
    q = torch.tensor(rng.uniform(0, 1, (B, 22)) * (shadow.joint_limits[:, 1] - shadow.joint_limits[:, 0])
                     + shadow.joint_limits[:, 0])
    pos = torch.tensor(rng.normal(size=(B, 3)) * 0.01)
    pos[3:] += 0.5  # three hands far from the cloud
    rot = quat_to_matrix(torch.tensor(rng.normal(size=(B, 4))))
    pp = shadow.posed_primitives(shadow.forward(pos, rot, q))
    cloud = torch.tensor(rng.uniform(-0.1, 0.1, (2000, 3)) + [0, 0, 0.08])
    inside = signed_distance(cloud, pp) < 0  # (B, N, P)
    for points in (cloud, cloud.expand(B, -1, -1).clone()):
        b, p, n = _near_pairs(points, pp.T_world_geom, pp.primitives.half_extents)
        found = torch.zeros_like(inside)
        found[b, n, p] = True
        assert inside.any() and not (inside & ~found).any()
        key = (b * pp.T_world_geom.shape[1] + p) * cloud.shape[0] + n
        assert bool((key[1:] > key[:-1]).all())
    far = cloud + 5.0
    assert all(t.numel() == 0 for t in _near_pairs(far, pp.T_world_geom, pp.primitives.half_extents))


def test_surface_distance_is_zero_at_the_demo_capped_and_differentiable(rng) -> None:
    from sparsedff.hand.energy import e_surface_distance

    d_src = torch.tensor(rng.uniform(0.0, 0.08, size=20))
    assert torch.allclose(e_surface_distance(d_src, d_src[None].repeat(3, 1)), torch.zeros(3, dtype=torch.float64))
    far = torch.full((1, 20), 0.5, dtype=torch.float64)
    expected = (0.05 - d_src.clamp(max=0.05)).mean()
    assert torch.allclose(e_surface_distance(d_src, far, cap_m=0.05), expected[None])
    shifted = (d_src + 0.01)[None]
    assert e_surface_distance(d_src, shifted, cap_m=1.0).item() == pytest.approx(0.01)
    d_tgt = torch.tensor(rng.uniform(0.0, 0.04, size=(2, 20)), requires_grad=True)
    assert torch.autograd.gradcheck(lambda d: e_surface_distance(d_src, d, 0.05), (d_tgt,))


def test_contact_points_weigh_in_the_surface_distance_as_configured(rng) -> None:
    from sparsedff.hand.energy import contact_point_weight, e_surface_distance

    d_src = torch.tensor(rng.uniform(0.0, 0.04, size=30))
    d_tgt = torch.tensor(rng.uniform(0.0, 0.04, size=(2, 30)), requires_grad=True)
    assert contact_point_weight(d_src, EnergyWeights()) is None  # the default: every point alike
    assert contact_point_weight(d_src + 0.02, EnergyWeights(contact_weight=3.0)) is None  # no contact point
    weight = contact_point_weight(d_src, EnergyWeights(contact_weight=3.0, contact_m=0.01))
    assert torch.equal(weight == 3.0, d_src < 0.01) and torch.equal(weight == 1.0, d_src >= 0.01)
    ones = torch.ones(30, dtype=torch.float64)
    assert torch.allclose(e_surface_distance(d_src, d_tgt, 0.05, ones), e_surface_distance(d_src, d_tgt, 0.05))
    gap = (d_tgt.detach() - d_src).abs()
    contact, other = d_src < 0.01, d_src >= 0.01
    want = (3.0 * gap[:, contact].sum(-1) + gap[:, other].sum(-1)) / (3.0 * contact.sum() + other.sum())
    assert torch.allclose(e_surface_distance(d_src, d_tgt.detach(), 0.05, weight), want)
    assert torch.autograd.gradcheck(lambda d: e_surface_distance(d_src, d, 0.05, weight), (d_tgt,))


def test_joint_prior_is_the_mean_joint_distance_and_differentiable(rng) -> None:
    from sparsedff.hand.energy import e_joint_prior

    prior = torch.tensor(rng.uniform(-1, 1, 18))
    q = torch.tensor(rng.uniform(-1, 1, (4, 18)), requires_grad=True)
    assert torch.allclose(e_joint_prior(prior[None].repeat(2, 1), prior), torch.zeros(2, dtype=torch.float64))
    assert torch.allclose(e_joint_prior(q, prior), (q - prior).abs().mean(-1))
    assert e_joint_prior((prior + 0.05)[None], prior).item() == pytest.approx(0.05)
    assert torch.autograd.gradcheck(lambda x: e_joint_prior(x, prior), (q,))


# ----------------------------------------------------------------------------- the grasp energy against naive references


def _naive_field(field: FeatureField, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The field's definition by brute force, (…, 3) → features (…, C) and distances to the
    nearest point (…,): the k nearest of all points, w ∝ 1/(d² + ε), the far blend
    (1 − s)·f + s·neutral with s = t²/(1 + t²), t = max(d − c, 0)/c."""
    flat = x.reshape(-1, 3)
    d2 = ((flat[:, None, :] - field.points.to(x.dtype)[None]) ** 2).sum(-1)
    d2k, idx = torch.topk(d2, field.k, dim=1, largest=False)
    w = 1.0 / (d2k + field.eps)
    f = ((w / w.sum(1, keepdim=True))[:, :, None] * field.features.to(x.dtype)[idx]).sum(1)
    d = torch.sqrt(d2k[:, 0])
    if field.cutoff_m is not None:
        t = torch.clamp(d - field.cutoff_m, min=0.0) / field.cutoff_m
        s = (t * t / (1.0 + t * t))[:, None]
        f = (1.0 - s) * f + s * field.neutral.to(x.dtype)
    return f.reshape(*x.shape[:-1], -1), d.reshape(x.shape[:-1])


def _naive_terms(hand: HandModel, field: FeatureField, f_src: torch.Tensor, query: LinkPoints, t: torch.Tensor,
                 R: torch.Tensor, q: torch.Tensor, cloud: torch.Tensor, w: EnergyWeights, d_src: torch.Tensor,
                 q_prior: torch.Tensor) -> dict[str, torch.Tensor]:
    """Every term of GraspEnergy's docstring written out: the field by brute force, the
    penetration from the dense signed distances, the self-penetration pair by pair."""
    T = hand.forward(t, R, q)
    f_tgt, nearest = _naive_field(field, query.points_world(T))
    depth = torch.relu(-signed_distance(cloud, hand.posed_primitives(T)).min(-1).values)
    keypoints = hand.keypoints_world(T)
    spen = torch.zeros(len(t), dtype=t.dtype)
    for i, j in zip(*self_penetration_pairs(hand.keypoints.links, hand.link_parents), strict=True):
        spen = spen + 2.0 * torch.relu(w.self_penetration_delta_m - (keypoints[:, i] - keypoints[:, j]).norm(dim=-1))
    lo, hi = (torch.tensor(hand.joint_limits[:, c]) for c in (0, 1))
    cap = w.surface_distance_cap_m
    contact = torch.tensor([w.contact_weight if d < w.contact_m else 1.0 for d in d_src.tolist()], dtype=t.dtype)
    terms = {
        "feature": (f_tgt - f_src).abs().mean(dim=(1, 2)),
        "penetration": depth.sum(-1),
        "self_penetration": spen,
        "joint_limits": (torch.clamp(lo - q, min=0) + torch.clamp(q - hi, min=0)).sum(-1),
        "surface_distance": ((nearest.clamp(max=cap) - d_src.clamp(max=cap)).abs() * contact).sum(-1) / contact.sum(),
        "joint_prior": (hand.reduce(q) - q_prior).abs().mean(-1),
    }
    terms["total"] = sum(getattr(w, name) * value for name, value in terms.items())
    return terms


@pytest.fixture
def grasp_case(shadow: HandModel, rng: np.random.Generator):
    """Three poses (open, fist, out of range) next to a cloud around the open hand's
    keypoints, with a field over the cloud (far points blend), demo features, distances, joints."""
    q = torch.tensor(shadow.default_q()).repeat(3, 1)
    q[1] = torch.tensor(shadow.joint_limits[:, 1])
    q[1, shadow.joint_index("THJ0")] = -1.0
    q[2] = q[2] + torch.tensor(rng.normal(scale=0.4, size=q.shape[1]))
    t = torch.tensor(rng.normal(scale=0.005, size=(3, 3)))
    R = quat_to_matrix(torch.tensor(rng.normal(scale=0.05, size=(3, 4)) + [1.0, 0, 0, 0]))
    keypoints = shadow.keypoints_world(shadow.forward(t[:1], R[:1], q[:1]))[0].detach()
    cloud = (keypoints[rng.integers(0, len(keypoints), 600)] + torch.tensor(rng.normal(scale=0.01, size=(600, 3))))
    field = FeatureField(cloud.numpy(), rng.normal(size=(600, 5)), k=4, cutoff_m=0.01, neutral="mean")
    query = sample_query_points(shadow, SurfaceSamplingConfig(num_points=60))
    f_src = torch.tensor(rng.normal(size=(len(query), 5)))
    d_src = torch.tensor(rng.uniform(0.0, 0.06, size=len(query)))
    q_prior = shadow.reduce(torch.tensor(shadow.default_q())[None])[0] + 0.1
    return t, R, q, cloud, field, query, f_src, d_src, q_prior


class _PlainField:
    """A field that GraspEnergy calls as it is (not a FeatureField): features and distances."""

    def __init__(self, field: FeatureField) -> None:
        self.inner = field

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return self.inner.query(x)[0]

    def nearest_distance(self, x: torch.Tensor) -> torch.Tensor:
        return self.inner.nearest_distance(x)


@pytest.mark.parametrize(("plain", "contact"), [(False, 1.0), (True, 1.0), (False, 4.0), (True, 0.5)])
def test_grasp_energy_equals_the_naive_terms(shadow: HandModel, grasp_case, plain: bool, contact: float) -> None:
    """Every term of the energy the optimiser evaluates — the fused fast field query for a
    FeatureField, e_feature on any other callable — equals its definition written out."""
    t, R, q, cloud, field, query, f_src, d_src, q_prior = grasp_case
    w = EnergyWeights(joint_prior=0.3, contact_weight=contact)
    energy = GraspEnergy(shadow, _PlainField(field) if plain else field, f_src, query, w, d_src=d_src, q_prior=q_prior)
    assert energy.term_names == ("feature", "penetration", "self_penetration", "joint_limits", "surface_distance",
                                 "joint_prior")
    got = energy.terms(t, R, q, cloud)
    want = _naive_terms(shadow, field, f_src, query, t, R, q, cloud, w, d_src, q_prior)
    for name in energy.term_names:
        assert torch.allclose(getattr(got, name), want[name], rtol=1e-9, atol=1e-12), name
    assert torch.allclose(energy(t, R, q, cloud), want["total"], rtol=1e-9, atol=1e-12)
    assert (want["penetration"] > 0).any() and (want["self_penetration"] > 0).any() and (want["joint_limits"] > 0).any()
    off = GraspEnergy(shadow, field, f_src, query, EnergyWeights(surface_distance=0.0), d_src=d_src, q_prior=q_prior)
    assert off.term_names == ("feature", "penetration", "self_penetration", "joint_limits")
    assert off.terms(t, R, q, cloud).surface_distance is None and off.terms(t, R, q, cloud).joint_prior is None


def test_grasp_energy_float32_and_exact(shadow: HandModel, grasp_case) -> None:
    """float32 poses give the float64 energy to float32 rounding; ``exact`` is the same energy
    in float64 with every neighbour searched (what the optimiser evaluates at the end)."""
    t, R, q, cloud, field, query, f_src, d_src, q_prior = grasp_case
    w = EnergyWeights(joint_prior=0.3)
    f32 = GraspEnergy(shadow, field, f_src.float(), query, w, d_src=d_src.float(), q_prior=q_prior.float(),
                      knn_candidates=12)
    want = GraspEnergy(shadow, field, f_src.float().double(), query, w, d_src=d_src.float().double(),
                       q_prior=q_prior.float().double())(t, R, q, cloud)
    got = f32(t.float(), R.float(), q.float(), cloud.float())
    assert got.dtype == torch.float32 and torch.allclose(got.double(), want, rtol=1e-4, atol=1e-6)
    exact = f32.exact()
    assert exact.f_src.dtype == torch.float64 and exact.field.candidates is None
    assert torch.equal(exact(t, R, q, cloud), want)


def test_grasp_energy_gradcheck(shadow: HandModel, grasp_case, rng: np.random.Generator) -> None:
    """The total's gradient in the root position and the joints, at the open hand moved off its
    joint limits (E_pose's kinks) and at the out-of-range pose, both penetrating the cloud."""
    t, R, q, cloud, field, query, f_src, d_src, q_prior = grasp_case
    energy = GraspEnergy(shadow, field, f_src, query, EnergyWeights(joint_prior=0.3), d_src=d_src, q_prior=q_prior)
    pick = [0, 2]
    qq = (q[pick] + torch.tensor([1.0, 0.0])[:, None] * torch.tensor(rng.uniform(0.02, 0.05, q.shape[1]))).requires_grad_()
    tt = t[pick].clone().requires_grad_()
    assert (energy.terms(tt, R[pick], qq, cloud).penetration > 0).all()
    assert torch.autograd.gradcheck(lambda a, b: energy(a, R[pick], b, cloud), (tt, qq))
