"""Closing onto the target (issue 14): the palm advance and the finger closing on a cloud."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from sparsedff.hand.closing import (
    ClosingConfig,
    _naive_link_clearance,
    close_onto,
    demo_contacts,
    link_clearance,
)
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose


def _T(hand: HandModel, p, R, q) -> torch.Tensor:
    return hand.forward(torch.as_tensor(np.asarray(p, np.float64))[None], torch.as_tensor(np.asarray(R, np.float64))[None],
                        torch.as_tensor(np.asarray(q, np.float64))[None])


def _clearance(hand: HandModel, pose: HandPose, points: np.ndarray) -> np.ndarray:
    p, R, q = pose.to_arrays(hand)
    return link_clearance(hand, _T(hand, p, R, q), torch.as_tensor(points), cutoff_m=1.0)[0].numpy()


@pytest.mark.parametrize("cutoff", [0.003, 0.01, 0.05])
def test_link_clearance_equals_the_dense_reference(shadow: HandModel, rng: np.random.Generator, cutoff: float) -> None:
    B = 5
    p = torch.as_tensor(rng.uniform(-0.02, 0.02, (B, 3)))
    R = torch.as_tensor(Rotation.random(B, random_state=3).as_matrix())
    lo, hi = shadow.joint_limits[:, 0], shadow.joint_limits[:, 1]
    q = torch.as_tensor(rng.uniform(lo, hi, (B, shadow.num_joints)))
    T = shadow.forward(p, R, q)
    points = torch.as_tensor(rng.uniform(-0.15, 0.15, (3000, 3)))
    fast = link_clearance(shadow, T, points, cutoff_m=cutoff)
    naive = _naive_link_clearance(shadow, T, points, cutoff_m=cutoff)
    assert torch.equal(torch.isinf(fast), torch.isinf(naive))
    finite = torch.isfinite(naive)
    assert finite.any() and torch.allclose(fast[finite], naive[finite], atol=1e-12)
    assert torch.isinf(link_clearance(shadow, T, points[:0])).all()


def _flat(shadow: HandModel) -> HandPose:
    return HandPose.from_arrays(shadow, [0.0, 0.0, 0.0], np.eye(3), shadow.default_q())


def _palm_plane(shadow: HandModel, gap: float) -> np.ndarray:
    """A patch of points facing the palm (−y), ``gap`` in front of its face, below the fingers."""
    T = _T(shadow, [0, 0, 0], np.eye(3), shadow.default_q())[0]
    posed = shadow.posed_primitives(T[None]).T_world_geom[0].numpy()
    palm = np.flatnonzero(shadow.primitives.links == 0)
    front = min(posed[i, 1, 3] - shadow.primitives.half_extents[i, 1] for i in palm)
    xs, zs = np.meshgrid(np.linspace(-0.015, 0.005, 15), np.linspace(0.0, 0.07, 30))
    return np.stack([xs.ravel(), np.full(xs.size, front - gap), zs.ravel()], axis=1)


def test_the_palm_advances_to_contact_and_no_farther(shadow: HandModel) -> None:
    config = ClosingConfig(close_rad=0.0)
    touching = np.zeros(shadow.num_links, bool)
    touching[0] = True
    for gap in (0.004, 0.012, 0.025):
        plane = _palm_plane(shadow, gap)
        start = _clearance(shadow, _flat(shadow), plane)[0]
        done = close_onto(shadow, _flat(shadow), plane, touching, config)
        end = _clearance(shadow, done.pose, plane)[0]
        assert end <= config.contact_m < end + config.step_m + 1e-9, (gap, start, end)
        assert done.advance_m == pytest.approx(round((start - end) / config.step_m) * config.step_m, abs=1e-9)
        np.testing.assert_allclose(done.pose.position, [0.0, -done.advance_m, 0.0], atol=1e-12)
    far = close_onto(shadow, _flat(shadow), _palm_plane(shadow, 0.05), touching, config)
    assert far.advance_m == 0.0, "no contact within reach: the hand stays"
    untouched = close_onto(shadow, _flat(shadow), _palm_plane(shadow, 0.01), np.zeros(shadow.num_links, bool), config)
    assert untouched.advance_m == 0.0, "a palm that did not touch in the demo does not advance"


def test_the_advance_never_pushes_another_link_into_the_cloud(shadow: HandModel) -> None:
    """A post in front of the index finger, nearer than the palm's wall: the advance stops
    before the finger goes deeper than max_depth_m, and without palm contact it is not taken."""
    config = ClosingConfig(close_rad=0.0)
    touching = np.zeros(shadow.num_links, bool)
    touching[0] = True
    pose = _flat(shadow)
    tip = _T(shadow, [0, 0, 0], np.eye(3), shadow.default_q())[0, shadow.link_index("ffdistal"), :3, 3].numpy()
    post = tip + np.array([0.0, -0.012, 0.0]) + np.random.default_rng(0).normal(0, 1e-3, (200, 3))
    cloud = np.concatenate([_palm_plane(shadow, 0.02), post])
    done = close_onto(shadow, pose, cloud, touching, config)
    assert done.advance_m == 0.0
    assert (_clearance(shadow, done.pose, cloud) >= -config.max_depth_m).all()


def _flexed(shadow: HandModel, extra: float) -> np.ndarray:
    q = shadow.default_q().copy()
    for name in ("FFJ2", "FFJ1", "MFJ2", "MFJ1"):
        q[shadow.joint_index(name)] = 0.4 + extra
    return shadow.expand(shadow.reduce(torch.as_tensor(q[None])))[0].numpy()


def test_a_finger_that_touched_in_the_demo_closes_until_it_touches(shadow: HandModel) -> None:
    """Points where the index fingertip would be 0.2 rad further closed: the index finger flexes
    about that far and touches; the middle finger (no contact in the demo) keeps its joints."""
    config = ClosingConfig()
    pose = HandPose.from_arrays(shadow, [0, 0, 0], np.eye(3), _flexed(shadow, 0.0))
    T_ahead = _T(shadow, [0, 0, 0], np.eye(3), _flexed(shadow, 0.2))[0]
    ff = shadow.link_index("ffdistal")
    tip = T_ahead[ff, :3, 3].numpy() + T_ahead[ff, :3, :3].numpy() @ np.array([0.0, -0.01, 0.02])
    cloud = tip + np.random.default_rng(1).normal(0, 2e-3, (300, 3))
    touching = np.zeros(shadow.num_links, bool)
    touching[ff] = True
    assert _clearance(shadow, pose, cloud)[ff] > config.contact_m
    done = close_onto(shadow, pose, cloud, touching, config)
    base = shadow.link_names[shadow.link_parents[shadow.link_parents[shadow.link_parents[ff]]]]
    assert set(done.flexed_rad) == {base} and 0.05 <= done.flexed_rad[base] <= 0.4
    assert _clearance(shadow, done.pose, cloud)[ff] <= config.contact_m
    for name in ("MFJ2", "MFJ1", "THJ4", "RFJ2"):
        assert done.pose.joints[name] == pose.joints[name]
    assert done.pose.joints["FFJ2"] > pose.joints["FFJ2"] and done.pose.joints["FFJ1"] > pose.joints["FFJ1"]
    assert np.isclose(done.pose.joints["FFJ0"], 1.1418438 * done.pose.joints["FFJ1"], rtol=1e-3), "couplings hold"
    nothing = close_onto(shadow, pose, cloud + np.array([0.0, 0.0, 0.3]), touching, config)
    assert nothing.flexed_rad == {} and nothing.pose.joints == pose.joints, "nothing within reach: the finger stays"


def test_closing_moves_with_the_scene_and_can_be_turned_off(shadow: HandModel, rng: np.random.Generator) -> None:
    pose = HandPose.from_arrays(shadow, [0, 0, 0], np.eye(3), _flexed(shadow, 0.0))
    cloud = np.concatenate([_palm_plane(shadow, 0.0105), rng.normal([0.0, -0.06, 0.12], 0.01, (300, 3))])
    touching = np.ones(shadow.num_links, bool)
    done = close_onto(shadow, pose, cloud, touching)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=5).as_matrix()
    T[:3, 3] = [0.3, -0.2, 0.1]
    moved_pose = HandPose.from_arrays(shadow, T[:3, 3], T[:3, :3], _flexed(shadow, 0.0))
    moved = close_onto(shadow, moved_pose, cloud @ T[:3, :3].T + T[:3, 3], touching)
    assert moved.advance_m == pytest.approx(done.advance_m) and moved.flexed_rad == pytest.approx(done.flexed_rad)
    off = close_onto(shadow, pose, cloud, touching, ClosingConfig(enabled=False))
    assert off.pose == pose and off.advance_m == 0.0 and off.flexed_rad == {}


def test_demo_contacts_are_the_links_at_the_source_surface(shadow: HandModel) -> None:
    pose = _flat(shadow)
    touching = demo_contacts(shadow, pose, _palm_plane(shadow, 0.004))
    assert touching[0] and touching.sum() <= 1 + len(shadow.finger_links())
    assert not demo_contacts(shadow, pose, _palm_plane(shadow, 0.02)).any()
