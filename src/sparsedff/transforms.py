"""Rotations and rigid transforms: the one place in sparsedff that does rotation arithmetic.

Conventions, for every function here:

* A rotation matrix ``R_a_b`` ``(..., 3, 3)`` acts on column vectors, ``p_a = R_a_b @ p_b``; it
  is proper (det +1) and right-handed: a positive angle turns counter-clockwise seen from the
  tip of the axis. Angles are radians unless a name or argument says ``deg``.
* Quaternions are ``(..., 4)`` in the order ``(w, x, y, z)``, scalar first — MuJoCo's order
  (scipy's ``Rotation`` uses ``(x, y, z, w)`` unless ``scalar_first=True``). Products are
  Hamilton's, so ``quat_to_matrix_np(quat_multiply_np(a, b)) ≈ quat_to_matrix_np(a) @
  quat_to_matrix_np(b)``. ``q`` and ``-q`` are the same rotation; :func:`matrix_to_quat_np`
  returns the one with ``w >= 0``.
* A homogeneous rigid transform ``T_a_b`` ``(..., 4, 4)`` maps frame-``b`` coordinates to
  frame ``a``: ``p_a = T_a_b · p_b``; composition is the matrix product, ``T_a_c = T_a_b @
  T_b_c``, and :func:`inverse_transform_np` gives ``T_b_a``.
* The 6D rotation representation (Zhou et al., "On the Continuity of Rotation
  Representations in Neural Networks", CVPR 2019) is the first two columns of ``R``,
  concatenated: ``d6 = (R[:, 0], R[:, 1])`` ``(..., 6)``.
* ``...`` is any number of leading batch dimensions (broadcast where two inputs meet).
  Names ending in ``_np`` take array-likes and return numpy float64 arrays; the others take
  torch tensors (any float dtype and device) and are differentiable. torch is imported only
  when one of those is called, so the scene and simulation code stays free of it.

Floating point: these functions replaced several private copies, and stored results (rendered
scenes, object placements, demos, optimised poses, benchmark tables) were computed with those
copies' exact operation order. Each function keeps it bit for bit; where two call sites had
different orders, a keyword selects the order (``scale_first``, ``trace_first``), documented
at the function. Two functions call scipy, whose arithmetic the demo search was run with.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import torch

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "axis_angle_to_matrix_np",
    "inverse_transform_np",
    "make_transform",
    "make_transform_np",
    "matrix_to_quat_np",
    "matrix_to_rotation_6d",
    "mean_rotation_np",
    "quat_multiply_np",
    "quat_to_matrix",
    "quat_to_matrix_np",
    "rotation_6d_to_matrix",
    "rotation_between_np",
    "rotvec_to_matrix_np",
    "skew_np",
    "transform_points",
    "transform_points_np",
    "yaw_matrix_np",
    "yaw_quat_np",
]


# ---------------------------------------------------------------------- axis-angle


def skew_np(v: npt.ArrayLike) -> FloatArray:
    """Cross-product matrices: vectors ``(..., 3)`` → ``(..., 3, 3)`` with ``skew(v) @ u = v × u``."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def axis_angle_to_matrix_np(
    axis: npt.ArrayLike, angle: npt.ArrayLike, *, normalize: bool = True, scale_first: bool = False
) -> FloatArray:
    """Rodrigues' formula: axes ``(..., 3)`` and angles ``(...)`` (rad) → rotations ``(..., 3, 3)``.

    ``R = I + sin θ K + (1 − cos θ) K²`` with ``K = skew(axis)``: the right-handed turn by
    ``θ`` about ``axis``; axes and angles broadcast.

    Args:
        axis: ``(..., 3)`` rotation axes; normalised here unless ``normalize`` is False (then
            they must be unit vectors already).
        angle: ``(...)`` angles, radians.
        normalize: divide ``axis`` by its norm first.
        scale_first: form ``((1 − cos θ) K) K`` instead of ``(1 − cos θ) (K K)`` — equal in
            exact arithmetic, not in floating point. The benchmark's extrinsic perturbations
            and its symmetric pose errors were computed that way and keep their bits.
    """
    a = np.asarray(axis, dtype=np.float64)
    if normalize:
        a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    th = np.asarray(angle, dtype=np.float64)[..., None, None]
    K = skew_np(a)
    if scale_first:
        return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * K @ K
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)


def rotvec_to_matrix_np(rotvec: npt.ArrayLike) -> FloatArray:
    """Rotation vectors ``(..., 3)`` (axis × angle, rad) → rotations ``(..., 3, 3)``.

    scipy's ``Rotation.from_rotvec(...).as_matrix()`` (through a quaternion), whose arithmetic
    the stored demos' robustness check was drawn with; :func:`axis_angle_to_matrix_np` is the
    same rotation to rounding.
    """
    from scipy.spatial.transform import Rotation

    v = np.asarray(rotvec, dtype=np.float64)
    return Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(v.shape[:-1] + (3, 3))


def rotation_between_np(source: npt.ArrayLike, target: npt.ArrayLike) -> FloatArray:
    """The shortest-arc rotation ``(3, 3)`` taking the direction ``source`` ``(3,)`` onto ``target`` ``(3,)``.

    Rodrigues about ``source × target`` by the angle between them; for opposite directions, the
    half-turn about an axis perpendicular to ``source``.
    """
    a = np.asarray(source, dtype=np.float64)
    b = np.asarray(target, dtype=np.float64)
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    c = float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        k = np.cross(a, helper)
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    K = skew_np(axis / s)
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def mean_rotation_np(rotations: npt.ArrayLike) -> FloatArray:
    """The chordal L2 mean ``(3, 3)`` of rotations ``(N, 3, 3)``: scipy's ``Rotation.mean``.

    The rotation whose quaternion is the principal eigenvector of ``Σ q qᵀ`` (Markley et al.
    2007), i.e. the rotation minimising the sum of squared Frobenius distances.
    """
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(rotations, dtype=np.float64)).mean().as_matrix()


# ---------------------------------------------------------------------- quaternions


def quat_to_matrix_np(quat_wxyz: npt.ArrayLike, *, normalize: bool = True) -> FloatArray:
    """Quaternions ``(..., 4)`` (w, x, y, z) → rotation matrices ``(..., 3, 3)``.

    With ``normalize`` (the default) any non-zero quaternion is accepted and divided by its
    norm first; without, it must be unit already. Bit for bit the same as :func:`quat_to_matrix`
    in float64.
    """
    q = np.asarray(quat_wxyz, dtype=np.float64)
    if normalize:
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = (q[..., i] for i in range(4))
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )
    return np.stack(rows, axis=-1).reshape(q.shape[:-1] + (3, 3))


def quat_to_matrix(quat_wxyz: torch.Tensor, *, normalize: bool = True) -> torch.Tensor:
    """Quaternions ``(..., 4)`` (w, x, y, z) → rotation matrices ``(..., 3, 3)``; differentiable.

    With ``normalize`` (the default) any non-zero quaternion is accepted and divided by its
    norm first; without, it must be unit already.
    """
    import torch

    q = quat_wxyz
    if normalize:
        q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat_np(rotation: npt.ArrayLike, *, trace_first: bool = False) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` → unit quaternions ``(..., 4)`` (w, x, y, z) with ``w >= 0``.

    Shepperd's method: of ``4w², 4x², 4y², 4z²`` (read off the trace and the diagonal) the
    largest pivot is taken as the square root, the other three components come from the
    off-diagonal sums and differences, so the result is accurate for every rotation,
    half-turns included; then normalised and its sign chosen.

    Args:
        rotation: ``(..., 3, 3)`` rotation matrices.
        trace_first: the pivot rule of the procedural objects' collision shapes: the ``w`` pivot
            whenever the trace is positive, else the largest diagonal entry ``i``, with the
            radicand summed cyclically (``1 + m_ii − m_jj − m_kk``). The default takes the
            largest of ``(trace, m00, m11, m22)`` and sums the radicand in axis order. Both
            are accurate; they differ in the last bits, and stored scenes and poses keep theirs.
    """
    m = np.asarray(rotation, dtype=np.float64)
    if m.ndim > 2:
        flat = [matrix_to_quat_np(r, trace_first=trace_first) for r in m.reshape(-1, 3, 3)]
        return np.stack(flat).reshape(m.shape[:-2] + (4,)) if flat else np.zeros(m.shape[:-2] + (4,))
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace_first:
        pivot = 0 if trace > 0 else 1 + int(np.argmax(np.diag(m)))
    else:
        pivot = int(np.argmax(np.array([trace, m[0, 0], m[1, 1], m[2, 2]])))
    if pivot == 0:
        s = 2.0 * np.sqrt(max(1.0 + trace, 0.0))
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    else:
        i = pivot - 1
        j, k = (i + 1) % 3, (i + 2) % 3
        if trace_first:
            radicand = 1.0 + m[i, i] - m[j, j] - m[k, k]
        else:
            radicand = 1.0
            for d in range(3):
                radicand = radicand + m[d, d] if d == i else radicand - m[d, d]
        s = 2.0 * np.sqrt(max(radicand, 0.0))
        q = np.zeros(4)
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def _unit_quat_np(q: FloatArray) -> FloatArray:
    """``q`` ``(..., 4)`` divided by its norm, summed vector part first (scipy's order)."""
    w, x, y, z = (q[..., i] for i in range(4))
    norm = np.sqrt(((x * x + y * y) + z * z) + w * w)
    if np.any(norm == 0):
        raise ValueError("zero-norm quaternion")
    return q / norm[..., None]


def quat_multiply_np(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """The composed rotation ``a ⊗ b`` ``(..., 4)`` (w, x, y, z) of quaternions ``(..., 4)`` (broadcast).

    Rotating by the result is rotating by ``b`` first, then by ``a``. Both inputs are
    normalised first and the product is normalised, so non-unit inputs are accepted; this is
    scipy's ``Rotation.from_quat(a, scalar_first=True) * Rotation.from_quat(b, ...)``, bit for
    bit (the tabletop's object placements were composed with it). Raises ``ValueError`` on a
    zero quaternion.
    """
    p = _unit_quat_np(np.asarray(a, dtype=np.float64))
    q = _unit_quat_np(np.asarray(b, dtype=np.float64))
    pw, px, py, pz = (p[..., i] for i in range(4))
    qw, qx, qy, qz = (q[..., i] for i in range(4))
    out = np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + qw * px + (py * qz - pz * qy),
            pw * qy + qw * py + (pz * qx - px * qz),
            pw * qz + qw * pz + (px * qy - py * qx),
        ],
        axis=-1,
    )
    return _unit_quat_np(out)


# ---------------------------------------------------------------------- yaw


def yaw_matrix_np(yaw_deg: npt.ArrayLike) -> FloatArray:
    """Rotations about +z by ``yaw_deg`` ``(...)`` degrees → ``(..., 3, 3)``."""
    t = np.deg2rad(np.asarray(yaw_deg, dtype=np.float64))
    c, s = np.cos(t), np.sin(t)
    out = np.zeros(t.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1.0
    return out


def yaw_quat_np(yaw_deg: npt.ArrayLike) -> FloatArray:
    """Rotations about +z by ``yaw_deg`` ``(...)`` degrees → quaternions ``(..., 4)``, ``(cos ½θ, 0, 0, sin ½θ)``."""
    half = np.deg2rad(np.asarray(yaw_deg, dtype=np.float64)) / 2.0
    out = np.zeros(half.shape + (4,))
    out[..., 0], out[..., 3] = np.cos(half), np.sin(half)
    return out


# ---------------------------------------------------------------------- 6D representation


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Continuous 6D rotation representation ``(..., 6)`` → rotation matrices ``(..., 3, 3)`` (Zhou et al. 2019).

    Args:
        d6: ``(..., 6)`` two 3-vectors ``a1 = d6[..., :3]``, ``a2 = d6[..., 3:]`` (not
            necessarily orthonormal; ``a1`` and ``a2`` not parallel).

    Returns:
        ``(..., 3, 3)`` rotations whose columns are ``b1 = a1/‖a1‖``, ``b2`` = ``a2`` minus its
        ``b1`` component, normalised, and ``b3 = b1 × b2`` (Gram–Schmidt); differentiable.
    """
    import torch

    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / torch.linalg.vector_norm(a1, dim=-1, keepdim=True).clamp_min(1e-12)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / torch.linalg.vector_norm(a2, dim=-1, keepdim=True).clamp_min(1e-12)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """Rotations ``(..., 3, 3)`` → their 6D representation ``(..., 6)``: the first two columns,
    concatenated (the inverse of :func:`rotation_6d_to_matrix` on rotations)."""
    import torch

    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


# ---------------------------------------------------------------------- rigid transforms


def make_transform_np(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> FloatArray:
    """Rotations ``(..., 3, 3)`` and translations ``(..., 3)`` (broadcast) → homogeneous ``T`` ``(..., 4, 4)``."""
    R = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    out = np.zeros(np.broadcast_shapes(R.shape[:-2], t.shape[:-1]) + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def make_transform(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Rotations ``(..., 3, 3)`` and translations ``(..., 3)`` (same batch) → homogeneous ``T`` ``(..., 4, 4)``."""
    import torch

    top = torch.cat([rotation, translation.unsqueeze(-1)], dim=-1)
    bottom = torch.zeros(top.shape[:-2] + (1, 4), dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def inverse_transform_np(T_a_b: npt.ArrayLike) -> FloatArray:
    """The rigid inverse ``T_b_a`` ``(..., 4, 4)`` of rigid transforms ``T_a_b`` ``(..., 4, 4)``: ``(Rᵀ, −Rᵀ t)``.

    Exact transposition, not a general matrix inverse: ``T_a_b``'s rotation block must be a
    rotation.
    """
    T = np.asarray(T_a_b, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros(T.shape)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = (-Rt @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def transform_points_np(T_a_b: npt.ArrayLike, points_b: npt.ArrayLike) -> FloatArray:
    """Points ``(..., 3)`` in frame ``b`` → frame ``a`` by one transform ``T_a_b`` ``(4, 4)``: ``p @ Rᵀ + t``."""
    T = np.asarray(T_a_b, dtype=np.float64)
    return np.asarray(points_b) @ T[:3, :3].T + T[:3, 3]


def transform_points(T_a_b: torch.Tensor, points_b: torch.Tensor) -> torch.Tensor:
    """Transforms ``(..., 4, 4)`` applied to points ``(..., 3)`` (broadcast) → ``(..., 3)``."""
    return (T_a_b[..., :3, :3] @ points_b.unsqueeze(-1)).squeeze(-1) + T_a_b[..., :3, 3]
