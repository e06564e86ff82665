"""The hand inside the target surface: a penetration test that sees the cloud's normals.

:func:`~sparsedff.hand.penetration.e_penetration` counts the cloud points inside the hand's
collision primitives. A link that has gone *through* the observed surface, its whole primitive
below it, holds no cloud point and costs nothing there: a thin finger or a gripper's jaw pad
passed into a toy's head or a box is invisible to it (docs/hand.md). This term asks the other
question: is the core of a link (its keypoints, :func:`~sparsedff.hand.geometry.primitive_keypoints`)
below the surface? The cloud's normals face the camera that saw each point, that is out of the
object, so for a keypoint ``x`` with its ``m`` nearest cloud points ``p_j`` and their normals
``n_j``::

    s(x) = 1/m Σ_j (x − p_j)·n_j        (the signed distance to the local tangent planes)
    E_in = Σ_k relu(r_k − s(x_k))    over keypoints whose nearest point is within ``reach``

``r_k`` the radius of the primitive around keypoint ``k`` (:attr:`HandModel.keypoint_radii`):
a link costs nothing while its surface stays outside the object, and the cost grows with how
deep its core is inside. Keypoints farther than ``reach`` from every cloud point (in the air, or
deeper than that inside) cost nothing. Frames: world metres.

The neighbours are searched without gradient (a kd-tree over the cloud, on the CPU); the energy
is differentiable in the keypoints, with gradient ``−mean n_j`` where the term is active.

A wall thinner than the ``m`` neighbours' spread (a bowl's 7 mm rim) has neighbours on both of
its sides, whose planes average to the middle of the wall: a finger hooked over it costs about
its radius. With the nearest plane alone (``m`` = 1) the bowl's grasps are lost too, so the term
is off by default (``EnergyWeights.inside`` = 0; measured in docs/hand.md, "The hand inside the
target surface").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import torch
from pykdtree.kdtree import KDTree


@dataclass(frozen=True)
class TargetSurface:
    """The target cloud with its outward normals and a kd-tree over it.

    Attributes:
        points: (N, 3) float64 world points, metres.
        normals: (N, 3) float64 unit normals facing out of the object (toward the cameras).
        tree: pykdtree over ``points``.
    """

    points: npt.NDArray[np.float64]
    normals: npt.NDArray[np.float64]
    tree: KDTree
    _tensors: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = field(
        default_factory=dict, repr=False, compare=False)

    @classmethod
    def build(cls, points: npt.ArrayLike, normals: npt.ArrayLike) -> TargetSurface:
        """From (N, 3) points and (N, 3) normals (N ≥ 1)."""
        p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        n = np.ascontiguousarray(np.asarray(normals, dtype=np.float64).reshape(-1, 3))
        if p.shape != n.shape or len(p) == 0:
            raise ValueError(f"points {p.shape} and normals {n.shape} must be the same (N ≥ 1, 3)")
        return cls(p, n, KDTree(p))

    def tensors(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3) points and normals as tensors of ``dtype`` on ``device`` (converted once)."""
        key = (dtype, device)
        if key not in self._tensors:
            self._tensors[key] = (torch.as_tensor(self.points, dtype=dtype, device=device),
                                  torch.as_tensor(self.normals, dtype=dtype, device=device))
        return self._tensors[key]

    def neighbours(self, x: npt.NDArray[np.float64], m: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
        """(M, m) distances and indices of the ``m`` nearest points of (M, 3) float64 queries."""
        m = min(m, len(self.points))
        d, i = self.tree.query(np.ascontiguousarray(x, dtype=np.float64), k=m)
        return d.reshape(len(x), m), i.reshape(len(x), m).astype(np.int64)


def e_inside(
    keypoints: torch.Tensor, radii: torch.Tensor, surface: TargetSurface, *, neighbours: int = 4, reach_m: float = 0.03
) -> torch.Tensor:
    """``E_in`` of the module docstring.

    Args:
        keypoints: (B, K, 3) world keypoints of B hand poses.
        radii: (K,) the primitive radius around each keypoint, metres.
        surface: the target cloud with normals.
        neighbours: m, cloud points whose tangent planes are averaged.
        reach_m: keypoints farther than this from the cloud cost nothing.

    Returns:
        (B,) metres, summed over keypoints; in the dtype of ``keypoints``.
    """
    B, K = keypoints.shape[:2]
    flat = keypoints.reshape(B * K, 3)
    d, idx = surface.neighbours(flat.detach().double().cpu().numpy(), neighbours)
    index = torch.as_tensor(idx, device=keypoints.device)
    points, normals = surface.tensors(keypoints.dtype, keypoints.device)
    p, n = points[index], normals[index]  # (BK, m, 3)
    s = ((flat[:, None, :] - p) * n).sum(-1).mean(-1)  # (BK,)
    near = torch.as_tensor(d[:, 0] < reach_m, device=keypoints.device)
    r = radii.to(keypoints.dtype).repeat(B)
    depth = torch.where(near, torch.relu(r - s), torch.zeros_like(s))
    return depth.view(B, K).sum(1)


def _e_inside_naive(keypoints: torch.Tensor, radii: torch.Tensor, points: npt.ArrayLike, normals: npt.ArrayLike,
                    neighbours: int = 4, reach_m: float = 0.03) -> torch.Tensor:
    """:func:`e_inside` by brute force, keypoint by keypoint (tests)."""
    P = torch.as_tensor(np.asarray(points), dtype=keypoints.dtype)
    N = torch.as_tensor(np.asarray(normals), dtype=keypoints.dtype)
    out = []
    for b in range(keypoints.shape[0]):
        total = keypoints.new_zeros(())
        for k in range(keypoints.shape[1]):
            x = keypoints[b, k]
            dist = (P - x).norm(dim=1)
            order = torch.argsort(dist)[:neighbours]
            if dist[order[0]] >= reach_m:
                continue
            s = ((x - P[order]) * N[order]).sum(1).mean()
            total = total + torch.relu(radii[k].to(x.dtype) - s)
        out.append(total)
    return torch.stack(out)
