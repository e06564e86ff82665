"""sparsedff.transforms: every function against scipy's ``Rotation``, the numpy and torch variants
against each other, round trips, orthonormality, gradients and batch shapes.

Quaternions are (w, x, y, z); scipy is called with ``scalar_first=True``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from sparsedff.transforms import (
    axis_angle_to_matrix_np,
    inverse_transform_np,
    make_transform,
    make_transform_np,
    matrix_to_quat_np,
    matrix_to_rotation_6d,
    mean_rotation_np,
    quat_multiply_np,
    quat_to_matrix,
    quat_to_matrix_np,
    rotation_6d_to_matrix,
    rotation_between_np,
    rotvec_to_matrix_np,
    skew_np,
    transform_points,
    transform_points_np,
    yaw_matrix_np,
    yaw_quat_np,
)

F64 = torch.float64
HALF_TURNS = [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]


def random_rotations(rng: np.random.Generator, *shape: int) -> np.ndarray:
    n = int(np.prod(shape))
    return Rotation.random(n, random_state=int(rng.integers(1 << 31))).as_matrix().reshape(*shape, 3, 3)


def assert_rotations(R: np.ndarray) -> None:
    """Orthonormal with determinant +1."""
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def canonical(q: np.ndarray) -> np.ndarray:
    """The sign convention of :func:`matrix_to_quat_np`: w >= 0."""
    return np.where(q[..., :1] < 0, -q, q)


# ----------------------------------------------------------------------------- axis-angle


def test_skew_is_the_cross_product(rng: np.random.Generator) -> None:
    v, u = rng.normal(size=(2, 6, 3))
    np.testing.assert_allclose((skew_np(v) @ u[..., None])[..., 0], np.cross(v, u), atol=1e-15)
    np.testing.assert_array_equal(skew_np(v), -np.swapaxes(skew_np(v), -1, -2))


def test_axis_angle_matches_scipy(rng: np.random.Generator) -> None:
    axis = rng.normal(size=(4, 5, 3))
    angle = rng.uniform(-7, 7, size=(4, 5))
    R = axis_angle_to_matrix_np(axis, angle)
    assert R.shape == (4, 5, 3, 3)
    unit = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    np.testing.assert_allclose(R, Rotation.from_rotvec((unit * angle[..., None]).reshape(-1, 3)).as_matrix()
                               .reshape(4, 5, 3, 3), atol=1e-14)
    assert_rotations(R)
    np.testing.assert_allclose((R @ unit[..., None])[..., 0], unit, atol=1e-14)  # the axis is fixed
    # A quarter turn about +z takes +x to +y (right-handed).
    np.testing.assert_allclose(axis_angle_to_matrix_np([0, 0, 1], np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_axis_angle_broadcasts_one_axis_over_many_angles(rng: np.random.Generator) -> None:
    axis = rng.normal(size=3)
    angles = rng.uniform(-3, 3, size=7)
    R = axis_angle_to_matrix_np(axis, angles)
    assert R.shape == (7, 3, 3)
    for r, a in zip(R, angles, strict=True):
        np.testing.assert_array_equal(r, axis_angle_to_matrix_np(axis, a))
    assert axis_angle_to_matrix_np(axis, 0.3).shape == (3, 3)


def test_axis_angle_operation_orders(rng: np.random.Generator) -> None:
    """The two association orders are the formulas they name, to the bit; they agree to rounding."""
    for _ in range(50):
        v = rng.normal(size=3)
        k = v / np.linalg.norm(v)
        t = rng.uniform(-4, 4)
        K = skew_np(k)
        np.testing.assert_array_equal(axis_angle_to_matrix_np(k, t, normalize=False),
                                      np.eye(3) + np.sin(t) * K + (1.0 - np.cos(t)) * (K @ K))
        scaled = axis_angle_to_matrix_np(k, t, normalize=False, scale_first=True)
        np.testing.assert_array_equal(scaled, np.eye(3) + np.sin(t) * K + ((1.0 - np.cos(t)) * K) @ K)
        np.testing.assert_allclose(scaled, axis_angle_to_matrix_np(v, t), atol=1e-15)


def test_rotvec_to_matrix(rng: np.random.Generator) -> None:
    v = rng.normal(size=(2, 3, 3))
    R = rotvec_to_matrix_np(v)
    assert R.shape == (2, 3, 3, 3) and rotvec_to_matrix_np(v[0, 0]).shape == (3, 3)
    np.testing.assert_allclose(R, axis_angle_to_matrix_np(v, np.linalg.norm(v, axis=-1)), atol=1e-14)
    np.testing.assert_array_equal(rotvec_to_matrix_np(v[1, 2]), Rotation.from_rotvec(v[1, 2]).as_matrix())


def test_rotation_between(rng: np.random.Generator) -> None:
    for _ in range(50):
        a, b = rng.normal(size=(2, 3))
        R = rotation_between_np(a, b)
        assert_rotations(R)
        np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
        # The shortest arc: the axis a × b is fixed.
        axis = np.cross(a, b)
        np.testing.assert_allclose(R @ axis, axis, atol=1e-12)
        # Opposite directions: a half-turn.
        H = rotation_between_np(a, -2 * a)
        assert_rotations(H)
        np.testing.assert_allclose(H @ a, -a, atol=1e-12)
    np.testing.assert_array_equal(rotation_between_np((0, 0, 1), (0, 0, 3)), np.eye(3))
    np.testing.assert_allclose(rotation_between_np((1, 0, 0), (-1, 0, 0)) @ [1, 0, 0], [-1, 0, 0], atol=1e-15)


def test_mean_rotation(rng: np.random.Generator) -> None:
    R = random_rotations(rng)
    w = rng.normal(size=3) * 0.1
    pair = np.stack([R @ rotvec_to_matrix_np(w), R @ rotvec_to_matrix_np(-w)])
    np.testing.assert_allclose(mean_rotation_np(pair), R, atol=1e-12)
    np.testing.assert_allclose(mean_rotation_np(R[None]), R, atol=1e-12)
    many = random_rotations(rng, 9)
    np.testing.assert_array_equal(mean_rotation_np(many), Rotation.from_matrix(many).mean().as_matrix())


# ----------------------------------------------------------------------------- quaternions


def test_quat_to_matrix_matches_scipy(rng: np.random.Generator) -> None:
    q = rng.normal(size=(3, 4, 4)) * rng.uniform(0.1, 10, size=(3, 4, 1))  # not unit: normalised
    R = quat_to_matrix_np(q)
    assert R.shape == (3, 4, 3, 3)
    np.testing.assert_allclose(R, Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_matrix()
                               .reshape(3, 4, 3, 3), atol=1e-14)
    assert_rotations(R)
    unit = q / np.linalg.norm(q, axis=-1, keepdims=True)
    np.testing.assert_allclose(quat_to_matrix_np(unit, normalize=False), R, atol=1e-15)
    np.testing.assert_array_equal(quat_to_matrix_np(q[0, 0]), R[0, 0])
    np.testing.assert_array_equal(quat_to_matrix_np(-q), R)  # q and -q: the same rotation


def test_quat_to_matrix_numpy_equals_torch(rng: np.random.Generator) -> None:
    """Bit for bit in float64 (the hand's numpy path was computed with the torch function)."""
    q = rng.normal(size=(5, 7, 4))
    np.testing.assert_array_equal(quat_to_matrix(torch.tensor(q, dtype=F64)).numpy(), quat_to_matrix_np(q))
    unit = q / np.linalg.norm(q, axis=-1, keepdims=True)
    np.testing.assert_array_equal(quat_to_matrix(torch.tensor(unit), normalize=False).numpy(),
                                  quat_to_matrix_np(unit, normalize=False))
    R32 = quat_to_matrix(torch.tensor(q, dtype=torch.float32))
    assert R32.dtype == torch.float32
    np.testing.assert_allclose(R32.numpy(), quat_to_matrix_np(q), atol=1e-6)


def test_quat_to_matrix_gradcheck(rng: np.random.Generator) -> None:
    q = torch.tensor(rng.normal(size=(3, 4)), dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(quat_to_matrix, (q,))


def test_matrix_to_quat_matches_scipy_and_round_trips(rng: np.random.Generator) -> None:
    R = np.concatenate([random_rotations(rng, 200), np.stack(HALF_TURNS), np.eye(3)[None]])
    for trace_first in (False, True):
        q = matrix_to_quat_np(R, trace_first=trace_first)
        assert q.shape == (len(R), 4)
        assert np.all(q[:, 0] >= 0)
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)
        np.testing.assert_allclose(q, canonical(Rotation.from_matrix(R).as_quat(scalar_first=True)), atol=1e-14)
        np.testing.assert_allclose(quat_to_matrix_np(q), R, atol=1e-14)  # matrix → quat → matrix
    np.testing.assert_allclose(matrix_to_quat_np(R), matrix_to_quat_np(R, trace_first=True), atol=1e-15)


def test_matrix_to_quat_batches_and_the_sign_convention(rng: np.random.Generator) -> None:
    q = canonical(rng.normal(size=(2, 5, 4)))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    back = matrix_to_quat_np(quat_to_matrix_np(q))  # quat → matrix → quat, w >= 0
    assert back.shape == (2, 5, 4)
    np.testing.assert_allclose(back, q, atol=1e-14)
    np.testing.assert_allclose(matrix_to_quat_np(quat_to_matrix_np(-q)), q, atol=1e-14)
    np.testing.assert_array_equal(back[1, 3], matrix_to_quat_np(quat_to_matrix_np(q[1, 3])))
    assert matrix_to_quat_np(np.zeros((0, 3, 3))).shape == (0, 4)
    for H in HALF_TURNS:
        np.testing.assert_allclose(quat_to_matrix_np(matrix_to_quat_np(H)), H, atol=1e-15)


def test_quat_multiply_composes_rotations(rng: np.random.Generator) -> None:
    a = rng.normal(size=(5, 1, 4)) * 3.0  # not unit: normalised
    b = rng.normal(size=(1, 3, 4))
    ab = quat_multiply_np(a, b)
    assert ab.shape == (5, 3, 4)
    np.testing.assert_allclose(np.linalg.norm(ab, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix_np(ab), quat_to_matrix_np(a) @ quat_to_matrix_np(b), atol=1e-14)
    for i, j in ((0, 0), (4, 2)):
        scipy = (Rotation.from_quat(a[i, 0], scalar_first=True) * Rotation.from_quat(b[0, j], scalar_first=True))
        np.testing.assert_allclose(ab[i, j], scipy.as_quat(scalar_first=True), atol=1e-15)
    np.testing.assert_allclose(quat_multiply_np((1.0, 0.0, 0.0, 0.0), b[0, 1]), b[0, 1] / np.linalg.norm(b[0, 1]),
                               atol=1e-16)
    with pytest.raises(ValueError, match="zero-norm"):
        quat_multiply_np((0.0, 0.0, 0.0, 0.0), b[0, 0])


# ----------------------------------------------------------------------------- yaw


def test_yaw(rng: np.random.Generator) -> None:
    deg = rng.uniform(-720, 720, size=(4, 6))
    R, q = yaw_matrix_np(deg), yaw_quat_np(deg)
    assert R.shape == (4, 6, 3, 3) and q.shape == (4, 6, 4)
    scipy = Rotation.from_euler("z", deg.reshape(-1, 1), degrees=True)
    np.testing.assert_allclose(R, scipy.as_matrix().reshape(4, 6, 3, 3), atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix_np(q), R, atol=1e-15)
    np.testing.assert_allclose(np.abs(q), np.abs(scipy.as_quat(scalar_first=True).reshape(4, 6, 4)), atol=1e-15)
    np.testing.assert_allclose(yaw_matrix_np(90.0) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_array_equal(yaw_quat_np(0.0), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(yaw_matrix_np(deg)[2, 5], yaw_matrix_np(deg[2, 5]))


# ----------------------------------------------------------------------------- 6D representation


def test_rotation_6d_is_a_rotation_and_differentiable(rng: np.random.Generator) -> None:
    d6 = torch.tensor(rng.normal(size=(64, 6)), dtype=F64, requires_grad=True)
    R = rotation_6d_to_matrix(d6)
    eye = torch.eye(3, dtype=F64)
    assert torch.allclose(R @ R.transpose(-1, -2), eye.expand(64, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(64, dtype=F64))
    # The first column is a1's direction; the second lies in the a1–a2 plane.
    a1 = d6[:, :3] / d6[:, :3].norm(dim=1, keepdim=True)
    assert torch.allclose(R[:, :, 0], a1)
    assert torch.allclose((R[:, :, 2] * d6[:, 3:]).sum(-1), torch.zeros(64, dtype=F64), atol=1e-12)
    R.sum().backward()
    assert d6.grad is not None and torch.isfinite(d6.grad).all() and d6.grad.abs().sum() > 0
    assert torch.autograd.gradcheck(rotation_6d_to_matrix, (d6[:4].detach().requires_grad_(),))
    # Round trip on rotations.
    assert torch.allclose(rotation_6d_to_matrix(matrix_to_rotation_6d(R)), R, atol=1e-12)


def test_rotation_6d_batches_and_matches_the_columns(rng: np.random.Generator) -> None:
    R = torch.tensor(random_rotations(rng, 2, 3))
    d6 = matrix_to_rotation_6d(R)
    assert d6.shape == (2, 3, 6)
    assert torch.equal(d6[..., :3], R[..., :, 0]) and torch.equal(d6[..., 3:], R[..., :, 1])
    assert rotation_6d_to_matrix(d6).shape == (2, 3, 3, 3)
    assert torch.allclose(rotation_6d_to_matrix(d6), R, atol=1e-12)
    assert rotation_6d_to_matrix(d6.float()).dtype == torch.float32


# ----------------------------------------------------------------------------- rigid transforms


def test_make_transform_numpy_equals_torch(rng: np.random.Generator) -> None:
    R, t = random_rotations(rng, 4, 2), rng.normal(size=(4, 2, 3))
    T = make_transform_np(R, t)
    assert T.shape == (4, 2, 4, 4)
    np.testing.assert_array_equal(T, make_transform(torch.tensor(R), torch.tensor(t)).numpy())
    np.testing.assert_array_equal(T[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (4, 2, 4)))
    assert make_transform_np(R[0, 0], t[0, 0]).shape == (4, 4)
    assert make_transform_np(np.eye(3), t).shape == (4, 2, 4, 4)  # broadcast


def test_inverse_and_transform_points(rng: np.random.Generator) -> None:
    T = make_transform_np(random_rotations(rng, 5), rng.normal(size=(5, 3)))
    inv = inverse_transform_np(T)
    np.testing.assert_allclose(T @ inv, np.broadcast_to(np.eye(4), T.shape), atol=1e-14)
    np.testing.assert_allclose(inv, np.linalg.inv(T), atol=1e-14)
    np.testing.assert_array_equal(inverse_transform_np(T[2]), inv[2])
    p = rng.normal(size=(7, 3))
    moved = transform_points_np(T[1], p)
    np.testing.assert_allclose(moved, (T[1] @ np.c_[p, np.ones(7)].T).T[:, :3], atol=1e-14)
    np.testing.assert_allclose(transform_points_np(inv[1], moved), p, atol=1e-14)
    # torch: one transform per point, broadcast.
    torch_moved = transform_points(torch.tensor(T[1]), torch.tensor(p))
    np.testing.assert_allclose(torch_moved.numpy(), moved, atol=1e-15)
    per_point = transform_points(torch.tensor(T)[:, None], torch.tensor(p)[None])
    assert per_point.shape == (5, 7, 3)
    np.testing.assert_allclose(per_point[3].numpy(), transform_points_np(T[3], p), atol=1e-15)
