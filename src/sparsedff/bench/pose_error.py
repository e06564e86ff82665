"""Pose accuracy of a transfer against the demo moved with the object (the benchmark's rigid
re-posing figures): wrist and fingertip errors, up to an object's axis symmetry."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sparsedff.bench.suite import TaskSpec

#: Library objects whose collision geometry is a solid of revolution about the object's z axis
#: (the lathed bowls; the cat bowl's ears break the symmetry). Their pose error is also reported
#: after the best rotation about that axis, which no method can see.
AXISYMMETRIC = frozenset({"bowl1", "bowl2"})


#: Objects that are axisymmetric except for a handle: symmetric for a demo that does not touch
#: the handle (the stored demo records the parts its fingers touch).
AXISYMMETRIC_BUT_HANDLE = frozenset({"mug", "floating_mug", "beer_barrel"})


def _fingertips(hand: Any) -> list[int]:
    """Link indices of the fingertips: the links without children."""
    parents = {int(p) for p in hand.link_parents if p >= 0}
    return [i for i in range(hand.num_links) if i not in parents]


def pose_error(hand: Any, pose: Any, truth: Any, axis: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, float]:
    """How far a transferred pose is from the true one (evaluation side).

    Args:
        hand: the hand model.
        pose, truth: hand poses; ``truth`` is the demo moved rigidly with the object.
        axis: ``(point, direction)`` of a symmetry axis in world coordinates: the errors are
            then also taken after the best rotation of ``truth`` about it (``*_sym`` keys,
            over 1° steps).

    Returns:
        ``wrist_m`` (palm position), ``wrist_deg`` (palm rotation angle), ``fingertip_m`` (mean
        fingertip position error, over the links without children), and with ``axis`` the same
        with a ``_sym`` suffix.
    """
    import torch

    from sparsedff.hand.pose import HandPose
    from sparsedff.transforms import axis_angle_to_matrix_np, matrix_to_quat_np

    tips = _fingertips(hand)

    def tip_positions(poses: Sequence[Any]) -> np.ndarray:
        arrays = [p.to_arrays(hand) for p in poses]
        t = torch.as_tensor(np.stack([a[0] for a in arrays]))
        R = torch.as_tensor(np.stack([a[1] for a in arrays]))
        q = torch.as_tensor(np.stack([a[2] for a in arrays]))
        with torch.no_grad():
            return hand.forward(t, R, q)[:, tips, :3, 3].numpy()

    def errors(candidates: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        mine = tip_positions([pose])[0]
        theirs = tip_positions(candidates)
        wrist = np.array([np.linalg.norm(pose.position - c.position) for c in candidates])
        cos = [(np.trace(pose.rotation.T @ c.rotation) - 1) / 2 for c in candidates]
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        tip = np.linalg.norm(theirs - mine[None], axis=-1).mean(-1)
        return wrist, angle, tip

    w, a, f = errors([truth])
    out = {"wrist_m": float(w[0]), "wrist_deg": float(a[0]), "fingertip_m": float(f[0])}
    if axis is not None:
        point, direction = (np.asarray(v, dtype=np.float64) for v in axis)
        k = direction / np.linalg.norm(direction)
        rotated = []
        for theta in np.radians(np.arange(360.0)):
            Rz = axis_angle_to_matrix_np(k, theta, normalize=False, scale_first=True)
            rotated.append(HandPose(position=point + Rz @ (truth.position - point),
                                    quaternion_wxyz=matrix_to_quat_np(Rz @ truth.rotation), joints=dict(truth.joints),
                                    hand=truth.hand))
        w, a, f = errors(rotated)
        best = int(np.argmin(w + 0.1 * f))
        out.update({"wrist_m_sym": float(w[best]), "wrist_deg_sym": float(a[best]), "fingertip_m_sym": float(f[best])})
    return out


def truth_pose(task: TaskSpec, demo: Any, source_gt: Mapping[str, Any], target_gt: Mapping[str, Any]) -> tuple[Any, Any] | None:
    """The demo moved rigidly with the object, for same-object rigid tasks (else ``None``), and
    the target's symmetry axis for axisymmetric objects."""
    from sparsedff.sim.demo_store import replace_demo

    src_obj, tgt_obj = source_gt["object"], target_gt["object"]
    if task.demo.object != task.target.object or len(tgt_obj.get("bodies", [])) > 1 or task.demo.scale != task.target.scale:
        return None
    T_src, T_tgt = np.asarray(src_obj["world_from_object"]), np.asarray(tgt_obj["world_from_object"])
    truth = replace_demo(demo, T_src, T_tgt)
    parts = set((demo.extra or {}).get("demo", {}).get("contact_parts", {}) or ())
    symmetric = task.target.object in AXISYMMETRIC or (
        task.target.object in AXISYMMETRIC_BUT_HANDLE and bool(parts) and "handle" not in parts
    )
    axis = (T_tgt[:3, 3], T_tgt[:3, 2]) if symmetric else None
    return truth, axis
