"""The checks of a camera's calibration shared by the scene readers and writers
(:mod:`sparsedff.scene.io`, :mod:`sparsedff.scene.reference`): intrinsics, rotations, rigid
transforms. Each returns the array as float64, unchanged, or raises
:class:`~sparsedff.errors.InputError` naming the file and the field.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.errors import InputError
from sparsedff.scene.types import FloatArray

ROTATION_TOLERANCE = 1e-4
"""Largest allowed ``max |RᵀR − I|`` and ``|det R − 1|`` of a camera pose."""

EXACT_TOLERANCE = 1e-9
"""Tolerance for entries that must be exactly 0 or 1 (last rows of K and of a pose)."""


def _fmt(values: npt.ArrayLike) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in np.asarray(values, dtype=np.float64).ravel()) + "]"


def _finite_matrix(value: Any, n: int, source: str | os.PathLike[str], field: str) -> FloatArray:
    """``value`` as an (n, n) float64 array of finite numbers, else the :class:`InputError`."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (ValueError, TypeError):
        raise InputError(
            source, f"{field}: must be a {n}×{n} matrix of numbers (ragged rows)"
        ) from None
    if arr.shape != (n, n):
        raise InputError(source, f"{field}: must be {n}×{n}, got shape {_shape(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(source, f"{field}: contains NaN or infinity")
    return arr


def check_intrinsics(K: Any, source: str | os.PathLike[str], field: str = "K") -> FloatArray:
    """Validate a pinhole intrinsic matrix and return it as (3, 3) float64.

    Accepts ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (OpenCV; a skew ``s`` is allowed) with
    finite entries and positive focal lengths.

    Raises:
        InputError: naming ``source``, with the problem prefixed by ``field``.
    """
    arr = _finite_matrix(K, 3, source, field)
    if not np.allclose(arr[2], [0.0, 0.0, 1.0], rtol=0.0, atol=EXACT_TOLERANCE):
        raise InputError(source, f"{field}: last row must be [0, 0, 1], got {_fmt(arr[2])}")
    if abs(arr[1, 0]) > EXACT_TOLERANCE:
        raise InputError(source, f"{field}: K[1][0] must be 0, got {arr[1, 0]:g}")
    if arr[0, 0] <= 0.0 or arr[1, 1] <= 0.0:
        raise InputError(
            source,
            f"{field}: focal lengths must be positive, got fx={arr[0, 0]:g}, fy={arr[1, 1]:g}",
        )
    return arr


def check_rotation(R: Any, source: str | os.PathLike[str], field: str) -> FloatArray:
    """Validate a rotation matrix (orthonormal and det +1 within :data:`ROTATION_TOLERANCE`).

    Returns it as (3, 3) float64, unchanged (not re-orthonormalised).

    Raises:
        InputError: naming ``source``, with the problem prefixed by ``field``.
    """
    arr = _finite_matrix(R, 3, source, field)
    _check_orthonormal(arr, source, field)
    return arr


def _check_orthonormal(R: FloatArray, source: str | os.PathLike[str], field: str) -> None:
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > ROTATION_TOLERANCE:
        raise InputError(
            source,
            f"{field}: not rigid: rotation part is not orthonormal (max |RᵀR − I| = {err:.3g}, "
            f"tolerance {ROTATION_TOLERANCE:g})",
        )
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > ROTATION_TOLERANCE:
        raise InputError(
            source,
            f"{field}: not rigid: det(R) = {det:.6g}, expected +1"
            + (" (a reflection)" if det < 0 else ""),
        )


def check_rigid(T: Any, source: str | os.PathLike[str], field: str = "cam_to_world") -> FloatArray:
    """Validate a rigid transform and return it as (4, 4) float64, unchanged.

    Requires finite entries, last row ``[0, 0, 0, 1]`` (within 1e-9) and a rotation block with
    ``max |RᵀR − I| ≤ 1e-4`` and ``|det R − 1| ≤ 1e-4``.

    Raises:
        InputError: naming ``source``, with the problem prefixed by ``field``.
    """
    arr = _finite_matrix(T, 4, source, field)
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=EXACT_TOLERANCE):
        raise InputError(source, f"{field}: last row must be [0, 0, 0, 1], got {_fmt(arr[3])}")
    _check_orthonormal(arr[:3, :3], source, field)
    return arr


def _shape(shape: tuple[int, ...]) -> str:
    return "×".join(str(n) for n in shape) if shape else "scalar"
