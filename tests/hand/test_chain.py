"""The kinematic chain's gradient by virtual work against autograd through the forward kinematics."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sparsedff.hand.chain import chain_gradient, chain_gradient_naive, link_wrenches, subtree_sums
from sparsedff.hand.hands import load_hand
from sparsedff.hand.model import HandModel
from sparsedff.transforms import rotation_6d_to_matrix

#: A body with three joints (hinge, slide, hinge with ``ref``, off-centre anchors) below a
#: body with one, and a branch: the joints that follow a joint on its body move its axis.
THREE_JOINTS_XML = """
<mujoco model="three">
  <worldbody>
    <body name="root">
      <geom type="box" size="0.02 0.02 0.01"/>
      <body name="a" pos="0.01 0 0.03" euler="0.2 0.1 0">
        <joint name="a_hinge" type="hinge" axis="0 1 0" pos="0 0 -0.01" range="-1 1"/>
        <geom type="capsule" size="0.005 0.01"/>
        <body name="b" pos="0 0.01 0.03" euler="0.3 -0.4 0.2">
          <joint name="b_first" type="hinge" axis="1 0.5 0" pos="0.002 0 0.004" range="-1 1"/>
          <joint name="b_slide" type="slide" axis="0 0 1" range="-0.02 0.02"/>
          <joint name="b_third" type="hinge" axis="0 1 1" pos="-0.003 0.001 0" range="-1 1" ref="0.3"/>
          <geom type="sphere" size="0.006" pos="0 0 0.01"/>
        </body>
      </body>
      <body name="c" pos="-0.02 0 0.03">
        <joint name="c_slide" type="slide" axis="1 0 0" range="-0.01 0.01"/>
        <geom type="box" size="0.005 0.005 0.01"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def three(tmp_path_factory: pytest.TempPathFactory) -> HandModel:
    path = Path(tmp_path_factory.mktemp("three")) / "three.xml"
    path.write_text(THREE_JOINTS_XML)
    return HandModel.from_mjcf(path, root_body="root")


def _random_state(hand: HandModel, B: int, seed: int, dtype: torch.dtype = torch.float64):
    g = torch.Generator().manual_seed(seed)
    t = torch.randn(B, 3, generator=g, dtype=dtype)
    R = rotation_6d_to_matrix(torch.randn(B, 6, generator=g, dtype=dtype))
    lo, hi = (x.clamp(-2.0, 2.0) for x in hand.limits(dtype))
    q = lo + (hi - lo) * torch.rand(B, hand.num_joints, generator=g, dtype=dtype)
    grad_T = torch.randn(B, hand.num_links, 4, 4, generator=g, dtype=dtype)
    return t, R, q, grad_T


@pytest.mark.parametrize("name", ["shadow", "inspire", "panda-gripper"])
def test_chain_gradient_is_autograds_for_the_built_in_hands(name: str) -> None:
    hand = load_hand(name)
    t, R, q, grad_T = _random_state(hand, 6, 0)
    got = chain_gradient(hand, t, R, q, hand.forward(t, R, q), grad_T)
    for a, b in zip(got, chain_gradient_naive(hand, t, R, q, grad_T), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_chain_gradient_with_several_joints_on_a_body(three: HandModel) -> None:
    assert three.joint_names == ("a_hinge", "b_first", "b_slide", "b_third", "c_slide")
    for seed in range(3):
        t, R, q, grad_T = _random_state(three, 4, seed)
        got = chain_gradient(three, t, R, q, three.forward(t, R, q), grad_T)
        for a, b in zip(got, chain_gradient_naive(three, t, R, q, grad_T), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_chain_gradient_of_a_point_energy_by_finite_differences(three: HandModel) -> None:
    """An energy of points fixed in the links (the way query points enter the grasp energy):
    the chain gradient of each joint against a central difference."""
    local = torch.tensor([[0.01, -0.02, 0.03], [0.0, 0.01, 0.02], [-0.01, 0.0, 0.005]], dtype=torch.float64)
    links = torch.tensor([2, 2, 3])
    target = torch.tensor([0.05, -0.01, 0.08], dtype=torch.float64)

    def energy(T: torch.Tensor) -> torch.Tensor:
        x = (T[:, links, :3, :3] @ local.unsqueeze(-1)).squeeze(-1) + T[:, links, :3, 3]
        return ((x - target) ** 2).sum()

    t, R, q, _ = _random_state(three, 1, 7)
    T = three.forward(t, R, q).requires_grad_(True)
    (grad_T,) = torch.autograd.grad(energy(T), T)
    _, _, grad_q = chain_gradient(three, t, R, q, T.detach(), grad_T)
    h = 1e-6
    for j in range(three.num_joints):
        dq = torch.zeros_like(q)
        dq[0, j] = h
        fd = (energy(three.forward(t, R, q + dq)) - energy(three.forward(t, R, q - dq))) / (2 * h)
        assert float(grad_q[0, j]) == pytest.approx(float(fd), rel=1e-6, abs=1e-9)


def test_a_restart_gets_the_same_gradient_alone_or_in_a_batch(shadow: HandModel) -> None:
    """No reduction runs across the batch: the optimiser's restarts stay independent bit for bit."""
    t, R, q, grad_T = _random_state(shadow, 8, 3, torch.float32)
    batch = chain_gradient(shadow, t, R, q, shadow.forward(t, R, q), grad_T)
    for i in (0, 5):
        s = slice(i, i + 1)
        alone = chain_gradient(shadow, t[s], R[s], q[s], shadow.forward(t[s], R[s], q[s]), grad_T[s])
        for a, b in zip(alone, batch, strict=True):
            assert torch.equal(a, b[s])


def test_subtree_sums_and_wrenches(shadow: HandModel) -> None:
    """A subtree's sum against the definition (every link whose ancestors include it), and the
    moment matrix of one link against ``g tᵀ + G Rᵀ``."""
    t, R, q, grad_T = _random_state(shadow, 2, 4)
    T = shadow.forward(t, R, q)
    W = link_wrenches(T, grad_T)
    M = grad_T[0, 5, :3, 3, None] * T[0, 5, None, :3, 3] + grad_T[0, 5, :3, :3] @ T[0, 5, :3, :3].T
    torch.testing.assert_close(W[0, 5, 3:].view(3, 3), M)
    sub = subtree_sums(shadow, W)
    for link in range(shadow.num_links):
        members = [m for m in range(shadow.num_links) if link in _ancestors(shadow, m)]
        torch.testing.assert_close(sub[:, link], W[:, members].sum(1))


def _ancestors(hand: HandModel, link: int) -> set[int]:
    out = {link}
    while hand.link_parents[link] >= 0:
        link = int(hand.link_parents[link])
        out.add(link)
    return out
