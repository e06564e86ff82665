"""Rotation and rigid-transform helpers (quaternions are ``(w, x, y, z)``, MuJoCo's order).

Functions on torch tensors accept any leading batch dimensions ``...``; numpy helpers work on
single rotations. A homogeneous transform ``T_a_b`` (``..., 4, 4``) maps coordinates in frame
``b`` to frame ``a``: ``p_a = T_a_b · p_b``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch

FloatArray = npt.NDArray[np.float64]


def quat_to_matrix(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(..., 4)`` (w, x, y, z) → rotation matrices ``(..., 3, 3)``.

    The input is normalised first, so any non-zero quaternion is accepted; differentiable.
    """
    q = quat_wxyz / torch.linalg.vector_norm(quat_wxyz, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def quat_to_matrix_np(quat_wxyz: npt.ArrayLike) -> FloatArray:
    """A quaternion ``(4,)`` (w, x, y, z), normalised here → rotation matrix ``(3, 3)``."""
    q = torch.as_tensor(np.asarray(quat_wxyz, dtype=np.float64))
    return quat_to_matrix(q).numpy()


def matrix_to_quat_np(rotation: npt.ArrayLike) -> FloatArray:
    """A rotation matrix ``(3, 3)`` → unit quaternion ``(4,)`` (w, x, y, z) with ``w >= 0``.

    Shepperd's method: the largest of the four diagonal combinations is used as the pivot, so
    the result is accurate for every rotation, including half-turns.
    """
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    pivots = np.array([trace, m[0, 0], m[1, 1], m[2, 2]])
    k = int(np.argmax(pivots))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + trace, 0.0))
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif k == 1:
        s = 2.0 * np.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 0.0))
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif k == 2:
        s = 2.0 * np.sqrt(max(1.0 - m[0, 0] + m[1, 1] - m[2, 2], 0.0))
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(max(1.0 - m[0, 0] - m[1, 1] + m[2, 2], 0.0))
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def make_transform(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Rotation ``(..., 3, 3)`` and translation ``(..., 3)`` → homogeneous ``(..., 4, 4)``."""
    top = torch.cat([rotation, translation.unsqueeze(-1)], dim=-1)
    bottom = torch.zeros(top.shape[:-2] + (1, 4), dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def transform_np(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> FloatArray:
    """Rotation ``(3, 3)`` and translation ``(3,)`` → homogeneous ``(4, 4)`` (float64)."""
    out = np.eye(4)
    out[:3, :3] = np.asarray(rotation, dtype=np.float64)
    out[:3, 3] = np.asarray(translation, dtype=np.float64)
    return out


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply transforms ``(..., 4, 4)`` to points ``(..., 3)`` (broadcast) → ``(..., 3)``."""
    return (T[..., :3, :3] @ points.unsqueeze(-1)).squeeze(-1) + T[..., :3, 3]
