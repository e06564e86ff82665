"""The gradient of an energy of the link poses with respect to the root pose and the joints,
by virtual work (the backward pass of :meth:`HandModel.forward`, in a few batched operations).

Every term of the grasp energy depends on the hand pose ``(t, R, q)`` only through the world
poses of its links ``T`` (B, L, 4, 4) (:meth:`HandModel.forward`: query points, keypoints and
collision primitives are fixed in link frames) and, for the joint terms, through ``q``
directly. Given ``∂E/∂T`` — autograd from the terms down to the link poses — this module gives
``∂E/∂t`` (B, 3), ``∂E/∂R`` (B, 3, 3) and ``∂E/∂q`` (B, J) without differentiating the
kinematic chain link by link:

* per link ``l`` with pose ``(R_l, t_l)`` and gradient ``(G_l, g_l)`` (the rotation and
  translation blocks of ``∂E/∂T_l``), the *force* ``f_l = g_l`` (3,) and the *moment matrix*
  ``M_l = g_l t_lᵀ + G_l R_lᵀ`` (3, 3), in world coordinates (:func:`link_wrenches`);
* summed over each link's subtree, leaves first, level by level (:func:`subtree_sums`);
* a hinge ``j`` of link ``l``, world axis ``a_j`` through the world point ``o_j``, turns the
  subtree of ``l`` by ``δq`` about that axis, so ``∂E/∂q_j = a_j · (τ − o_j × f)`` with ``f``,
  ``τ = vex(M)`` (``τ_i = ε_ijk M_kj``, the torque about the world origin) summed over the
  subtree; a slide moves it along ``a_j``: ``∂E/∂q_j = a_j · f``. The axis and anchor are the
  joint's (link frame) mapped by ``T_l``, after undoing the motions of the joints that follow
  it on the same body (MJCF order; none on the built-in hands' bodies);
* the root pose moves every link: ``∂E/∂t = f``, ``∂E/∂R = (M − f tᵀ) R`` over the whole hand.

Exact (the same derivative as autograd through :meth:`HandModel.forward`, up to float rounding;
:func:`chain_gradient_naive` is that reference and the tests compare them). Each batch element
is computed on its own (no reduction across the batch), so a restart's gradient does not depend
on the others.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import torch

from sparsedff.hand.model import HandModel

#: Positions in a row-major (3, 3) ``M`` of ``M_21, M_02, M_10`` and of ``M_12, M_20, M_01``.
_VEX_PLUS, _VEX_MINUS = (7, 2, 3), (5, 6, 1)


@dataclass(frozen=True)
class _ChainConstants:
    """The joints' links, axes, anchors and kinds, the tree's levels, as tensors."""

    link: torch.Tensor  # (J,) long, the link each joint moves
    axis_anchor: torch.Tensor  # (J, 4, 2): each joint's axis (w = 0) and anchor (w = 1), link frame
    hinge: torch.Tensor  # (J,) bool
    reference: torch.Tensor  # (J,) each joint's value at the MJCF pose (qpos0)
    levels: tuple[tuple[torch.Tensor, torch.Tensor], ...]  # (links, their parents), deepest first
    later: tuple[tuple[torch.Tensor, torch.Tensor], ...]  # per step s ≥ 1: (joints, the joint s slots after each)
    vex_plus: torch.Tensor  # (3,) long, :data:`_VEX_PLUS`
    vex_minus: torch.Tensor  # (3,) long, :data:`_VEX_MINUS`


_CONSTANTS: weakref.WeakKeyDictionary[HandModel, dict[tuple[torch.dtype, torch.device], _ChainConstants]] = (
    weakref.WeakKeyDictionary()
)


def _later_joints(hand: HandModel) -> list[tuple[list[int], list[int]]]:
    """For each step s = 1, 2, …: the joints that have a joint s slots after them on their
    body, and those joints."""
    bodies: dict[int, list[int]] = {}
    for j, joint in enumerate(hand.joints):
        bodies.setdefault(joint.link, []).append(j)  # MJCF order within the body
    width = max((len(js) for js in bodies.values()), default=1)
    steps = []
    for s in range(1, width):
        pairs = [(js[i], js[i + s]) for js in bodies.values() for i in range(len(js) - s)]
        steps.append(([a for a, _ in pairs], [b for _, b in pairs]))
    return steps


def _constants(hand: HandModel, dtype: torch.dtype, device: torch.device) -> _ChainConstants:
    per_hand = _CONSTANTS.setdefault(hand, {})
    key = (dtype, torch.device(device))
    found = per_hand.get(key)
    if found is not None:
        return found
    joints = hand.joints
    depth = np.asarray(hand.link_depth)
    parents = np.asarray(hand.link_parents)

    def index(values: object) -> torch.Tensor:
        return torch.as_tensor(np.asarray(values, dtype=np.int64), device=device)

    n = len(joints)
    axis = np.reshape([j.axis for j in joints], (-1, 3))
    anchor = np.reshape([j.anchor for j in joints], (-1, 3))
    consts = _ChainConstants(
        link=index([j.link for j in joints]),
        axis_anchor=torch.as_tensor(np.stack([np.c_[axis, np.zeros(n)], np.c_[anchor, np.ones(n)]], axis=-1),
                                    dtype=dtype, device=device),
        hinge=torch.as_tensor([j.type == "hinge" for j in joints], dtype=torch.bool, device=device),
        reference=torch.as_tensor([j.reference for j in joints], dtype=dtype, device=device),
        levels=tuple((index(np.flatnonzero(depth == d)), index(parents[depth == d]))
                     for d in range(int(depth.max(initial=0)), 0, -1)),
        later=tuple((index(a), index(b)) for a, b in _later_joints(hand)),
        vex_plus=index(_VEX_PLUS),
        vex_minus=index(_VEX_MINUS),
    )
    per_hand[key] = consts
    return consts


def link_wrenches(T: torch.Tensor, grad_T: torch.Tensor) -> torch.Tensor:
    """Each link's force and moment matrix from the gradient of its pose.

    Args:
        T: (B, L, 4, 4) ``T_world_link``.
        grad_T: (B, L, 4, 4) ``∂E/∂T`` (only the top three rows are used).

    Returns:
        (B, L, 12): ``f = g`` (3,) then ``M = g tᵀ + G Rᵀ`` (3, 3) row-major, world frame.
    """
    top, grad_top = T[..., :3, :], grad_T[..., :3, :]
    M = grad_top @ top.transpose(-1, -2)  # G Rᵀ + g tᵀ: the product of the (3, 4) blocks
    return torch.cat([grad_top[..., 3], M.flatten(-2)], dim=-1)


def subtree_sums(hand: HandModel, W: torch.Tensor) -> torch.Tensor:
    """(B, L, C) per-link quantities → the sum over each link's subtree (itself included),
    added into the parents level by level from the deepest."""
    c = _constants(hand, W.dtype, W.device)
    W = W.clone()
    for links, parents in c.levels:
        W.index_add_(1, parents, W.index_select(1, links))
    return W


def _vex(M: torch.Tensor, c: _ChainConstants) -> torch.Tensor:
    """(…, 9) row-major ``M`` with ``M_kj = Σ g_k x_j`` → (…, 3) ``Σ x × g`` (``τ_i = ε_ijk M_kj``)."""
    return M.index_select(-1, c.vex_plus) - M.index_select(-1, c.vex_minus)


def _undo_later_joints(q: torch.Tensor, c: _ChainConstants) -> torch.Tensor:
    """(B, J, 4, 2) each joint's axis and anchor in its link frame *after* the later joints of
    its body: the inverse motions of those joints applied in turn (:func:`chain_gradient`)."""
    v = c.axis_anchor.expand(q.shape[0], -1, -1, -1).clone()
    theta = q - c.reference
    for joints, later in c.later:
        x = v.index_select(1, joints)[..., :3, :]  # (B, n, 3, 2)
        w = c.axis_anchor.index_select(0, later)  # (n, 4, 2)
        a, o = w[:, :3, 0].unsqueeze(-1), w[:, :3, 1].unsqueeze(-1)  # (n, 3, 1)
        th = theta.index_select(1, later)[..., None, None]  # (B, n, 1, 1)
        point = w[:, 3:, :]  # (n, 1, 2) the homogeneous w: 0 for the axis (a direction), 1 for the anchor
        rel = x - o * point
        cos, sin = torch.cos(-th), torch.sin(-th)
        turned = rel * cos + sin * torch.linalg.cross(a.expand_as(rel), rel, dim=-2) + (1 - cos) * (a * rel).sum(-2, True) * a
        slid = x - th * a * point
        hinge = c.hinge.index_select(0, later)[:, None, None]
        v[:, joints, :3, :] = torch.where(hinge, turned + o * point, slid)
    return v


def chain_gradient(
    hand: HandModel, t: torch.Tensor, R: torch.Tensor, q: torch.Tensor, T: torch.Tensor, grad_T: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``∂E/∂t`` (B, 3), ``∂E/∂R`` (B, 3, 3), ``∂E/∂q`` (B, J) from ``∂E/∂T`` (module docstring).

    Args:
        hand: the hand.
        t: (B, 3) root position, world metres.
        R: (B, 3, 3) ``R_world_root``.
        q: (B, J) joints (used only where a body carries several joints).
        T: (B, L, 4, 4) ``hand.forward(t, R, q)``.
        grad_T: (B, L, 4, 4) the energy's gradient with respect to ``T``.
    """
    c = _constants(hand, T.dtype, T.device)
    sub = subtree_sums(hand, link_wrenches(T, grad_T))  # (B, L, 12): f, then M row-major
    local = c.axis_anchor if not c.later else _undo_later_joints(q, c)
    axis_anchor = T.index_select(1, c.link)[..., :3, :] @ local  # (B, J, 3, 2): world axis, anchor
    axis, anchor = axis_anchor[..., 0], axis_anchor[..., 1]
    at_joint = sub.index_select(1, c.link)
    f_joint = at_joint[..., :3]
    torque = _vex(at_joint[..., 3:], c) - torch.linalg.cross(anchor, f_joint, dim=-1)
    grad_q = (axis * torch.where(c.hinge[:, None], torque, f_joint)).sum(-1)
    f0, M0 = sub[:, 0, :3], sub[:, 0, 3:].unflatten(-1, (3, 3))
    grad_R = (M0 - f0.unsqueeze(-1) * t.unsqueeze(-2)) @ R
    return f0, grad_R, grad_q


def chain_gradient_naive(
    hand: HandModel, t: torch.Tensor, R: torch.Tensor, q: torch.Tensor, grad_T: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`chain_gradient` by autograd through :meth:`HandModel.forward` (the reference)."""
    t, R, q = (x.detach().requires_grad_(True) for x in (t, R, q))
    with torch.enable_grad():
        T = hand.forward(t, R, q)
        gt, gR, gq = torch.autograd.grad(T, (t, R, q), grad_T)
    return gt, gR, gq
