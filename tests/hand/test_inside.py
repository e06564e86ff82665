"""The inside term (:mod:`sparsedff.hand.inside`): the hand's cores below the target surface."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsedff.hand.geometry import primitive_keypoint_radii, primitive_keypoints
from sparsedff.hand.inside import TargetSurface, _e_inside_naive, e_inside
from sparsedff.hand.model import HandModel
from scipy.spatial.transform import Rotation


def _plane(n: int = 41, half: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """A grid on z = 0 with normals +z (the object below it)."""
    g = np.linspace(-half, half, n)
    xy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    points = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
    return points, np.tile([0.0, 0.0, 1.0], (len(points), 1))


def _random_cloud(rng: np.random.Generator, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    points = rng.normal(size=(n, 3)) * 0.04
    normals = rng.normal(size=(n, 3))
    return points, normals / np.linalg.norm(normals, axis=1, keepdims=True)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_the_naive_reference_in_value_and_gradient(seed: int) -> None:
    rng = np.random.default_rng(seed)
    points, normals = _random_cloud(rng)
    x = torch.tensor(rng.normal(size=(3, 25, 3)) * 0.05, requires_grad=True)
    radii = torch.as_tensor(rng.uniform(0.005, 0.015, 25))
    fast = e_inside(x, radii, TargetSurface.build(points, normals))
    (g_fast,) = torch.autograd.grad(fast.sum(), x)
    naive = _e_inside_naive(x, radii, points, normals)
    (g_naive,) = torch.autograd.grad(naive.sum(), x)
    assert fast.shape == (3,) and fast.max() > 0
    torch.testing.assert_close(fast, naive, rtol=1e-12, atol=1e-15)
    torch.testing.assert_close(g_fast, g_naive, rtol=1e-12, atol=1e-15)


def test_depth_below_a_plane() -> None:
    """A core 1 cm below the surface of radius 8 mm is 18 mm deep; one 5 mm above it 3 mm; one
    farther above than its radius and one beyond ``reach`` (in the air or deep inside) cost 0."""
    surface = TargetSurface.build(*_plane())
    z = torch.tensor([-0.01, 0.005, 0.02, 0.05, -0.05], dtype=torch.float64)
    x = torch.stack([torch.zeros(5, dtype=torch.float64), torch.zeros(5, dtype=torch.float64), z], -1)[:, None, :]
    r = torch.tensor([0.008], dtype=torch.float64)
    got = e_inside(x, r, surface)
    torch.testing.assert_close(got, torch.tensor([0.018, 0.003, 0.0, 0.0, 0.0], dtype=torch.float64))


def test_the_gradient_pushes_out_along_the_normal() -> None:
    surface = TargetSurface.build(*_plane())
    x = torch.tensor([[[0.01, -0.02, -0.004]]], dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(e_inside(x, torch.tensor([0.01], dtype=torch.float64), surface).sum(), x)
    torch.testing.assert_close(g, torch.tensor([[[0.0, 0.0, -1.0]]], dtype=torch.float64))


def test_invariant_under_a_rigid_motion_of_everything() -> None:
    rng = np.random.default_rng(5)
    points, normals = _random_cloud(rng)
    x = rng.normal(size=(2, 30, 3)) * 0.05
    radii = torch.full((30,), 0.01, dtype=torch.float64)
    R, t = Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3)
    before = e_inside(torch.as_tensor(x), radii, TargetSurface.build(points, normals))
    after = e_inside(torch.as_tensor(x @ R.T + t), radii, TargetSurface.build(points @ R.T + t, normals @ R.T))
    torch.testing.assert_close(before, after, rtol=1e-9, atol=1e-12)


def test_float32_keypoints_give_a_float32_energy() -> None:
    surface = TargetSurface.build(*_plane())
    x = torch.tensor([[[0.0, 0.0, -0.01]]], dtype=torch.float32)
    got = e_inside(x, torch.tensor([0.01], dtype=torch.float64), surface)
    assert got.dtype == torch.float32 and abs(float(got[0]) - 0.02) < 1e-6


def test_a_surface_needs_matching_points_and_normals() -> None:
    with pytest.raises(ValueError, match="normals"):
        TargetSurface.build(np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="N ≥ 1"):
        TargetSurface.build(np.zeros((0, 3)), np.zeros((0, 3)))


def test_keypoint_radii_are_the_depth_of_each_keypoint_in_its_primitive(shadow: HandModel) -> None:
    """Each keypoint lies on its primitive's core: the primitive's signed distance there is minus
    the keypoint's radius (exact for capsules, spheres and boxes, the built-in hands' primitives;
    a cylinder's axis ends lie on its flat caps)."""
    from sparsedff.hand.hands import load_hand
    from sparsedff.hand.penetration import signed_distance

    for hand in (shadow, load_hand("panda-gripper")):
        keypoints, radii = primitive_keypoints(hand.primitives, 0.015), primitive_keypoint_radii(hand.primitives, 0.015)
        assert radii.shape == (len(keypoints),) and np.all(radii > 0)
        np.testing.assert_array_equal(hand.keypoint_radii, primitive_keypoint_radii(hand.primitives, hand_spacing(hand)))
        T = hand.forward(*(torch.as_tensor(v)[None] for v in (np.zeros(3), np.eye(3), hand.default_q())))
        world = keypoints.points_world(T)[0]
        sdf = signed_distance(world, hand.posed_primitives(T))[0]  # (K, P)
        own = sdf.min(dim=1).values  # the deepest primitive: its own (or a bigger one it lies in)
        assert torch.all(own <= -torch.as_tensor(radii) + 1e-9)


def hand_spacing(hand: HandModel) -> float:
    """The keypoint spacing the hand was built with (its keypoints' count tells)."""
    for spacing in (0.015, 0.01, 0.02):
        if len(primitive_keypoints(hand.primitives, spacing)) == len(hand.keypoints):
            return spacing
    raise AssertionError("unknown keypoint spacing")


def _box_cloud(rng: np.random.Generator, n: int = 3000, half=(0.05, 0.03, 0.075)) -> tuple[np.ndarray, np.ndarray]:
    """Points on a box's faces with their outward normals, the box standing on z = 0."""
    h = np.asarray(half)
    axis = rng.integers(0, 3, n)
    sign = rng.choice([-1.0, 1.0], n)
    points = rng.uniform(-h, h, (n, 3))
    points[np.arange(n), axis] = sign * h[axis]
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return points + [0.0, 0.0, h[2]], normals


def _hand_in_box(hand: HandModel) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two poses of the open hand: its root at the box's centre (inside) and 30 cm above it."""
    t = torch.tensor([[0.0, 0.0, 0.075], [0.0, 0.0, 0.4]], dtype=torch.float64)
    R = torch.eye(3, dtype=torch.float64).expand(2, 3, 3).clone()
    q = torch.as_tensor(hand.default_q(), dtype=torch.float64).expand(2, -1).clone()
    return t, R, q


def test_the_energy_adds_the_term_and_its_gradient_is_autograds(shadow: HandModel) -> None:
    from sparsedff.field.field import FeatureField
    from sparsedff.hand.energy import EnergyWeights, GraspEnergy
    from sparsedff.hand.optimize import query_points

    rng = np.random.default_rng(3)
    points, normals = _box_cloud(rng)
    field = FeatureField(points, rng.normal(size=(len(points), 8)).astype(np.float32))
    query = query_points(shadow)
    f_src = torch.as_tensor(rng.normal(size=(len(query), 8)), dtype=torch.float64)
    weights = EnergyWeights(inside=0.7)
    on = GraspEnergy(shadow, field, f_src, query, weights, surface=TargetSurface.build(points, normals))
    off = GraspEnergy(shadow, field, f_src, query, weights)
    assert on.term_names[-1] == "inside" and "inside" not in off.term_names
    assert "inside" not in GraspEnergy(shadow, field, f_src, query, EnergyWeights(inside=0.0),
                                       surface=TargetSurface.build(points, normals)).term_names
    t, R, q = _hand_in_box(shadow)
    cloud = torch.as_tensor(points)
    a, b = on.terms(t, R, q, cloud), off.terms(t, R, q, cloud)
    assert float(a.inside[0]) > 0.1 and float(a.inside[1]) == 0.0
    torch.testing.assert_close(a.total(weights) - b.total(weights), 0.7 * a.inside, rtol=1e-12, atol=1e-12)
    assert set(a.as_dict(0, weights)) == set(b.as_dict(0, weights)) | {"inside"}
    t.requires_grad_(), R.requires_grad_(), q.requires_grad_()
    expected = torch.autograd.grad(on.terms(t, R, q, cloud).total(weights).sum(), (t, R, q))
    _, grads = on.terms_and_gradient(t.detach(), R.detach(), q.detach(), cloud)
    for got, want in zip(grads, expected, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-12)


def test_the_optimiser_moves_a_hand_out_of_the_box(shadow: HandModel) -> None:
    """Started with its palm inside a box, the hand ends with less of itself inside when the term
    is on; with the term off (no normals) its energy has no ``inside``."""
    from sparsedff.field.field import FeatureField
    from sparsedff.hand.energy import EnergyWeights
    from sparsedff.hand.init import InitialPoses
    from sparsedff.hand.optimize import OptimizeConfig, optimize_grasp, query_points
    from sparsedff.hand.surface import SurfaceSamplingConfig

    rng = np.random.default_rng(4)
    points, normals = _box_cloud(rng)
    features = np.zeros((len(points), 4), dtype=np.float32)
    cfg = OptimizeConfig(restarts=1, iterations=40, surface=SurfaceSamplingConfig(num_points=100), halve_at=(), threads=1,
                         weights=EnergyWeights(inside=1.0))
    query = query_points(shadow, cfg)
    f_src = np.zeros((len(query), 4), dtype=np.float32)
    t, R, q = _hand_in_box(shadow)
    init = InitialPoses(t[:1].numpy(), R[:1].numpy(), q[:1].numpy(), ("given",))
    field = FeatureField(points, features)
    moved = optimize_grasp(shadow, field, f_src, query, points, init, cfg, object_normals=normals)
    stayed = optimize_grasp(shadow, field, f_src, query, points, init, cfg.model_copy(update={"iterations": 0}),
                            object_normals=normals)
    assert moved.energy["inside"] < 0.5 * stayed.energy["inside"]
    assert "inside" not in optimize_grasp(shadow, field, f_src, query, points, init, cfg).energy
