"""Query points on the hand surface."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
import trimesh.proximity

from sparsedff.hand.model import HandModel
from sparsedff.hand.surface import (
    SurfaceSamplingConfig,
    farthest_point_sampling,
    geometric_height,
    link_weights,
    sample_query_points,
)


def test_count_and_determinism(shadow: HandModel) -> None:
    a = sample_query_points(shadow)
    b = sample_query_points(shadow)
    c = sample_query_points(shadow, SurfaceSamplingConfig(seed=1))
    assert len(a) == 500
    assert np.array_equal(a.links, b.links) and np.array_equal(a.local, b.local)
    assert not np.array_equal(a.local, c.local)
    assert len(sample_query_points(shadow, SurfaceSamplingConfig(num_points=123))) == 123


def test_points_lie_on_the_visual_meshes(shadow: HandModel) -> None:
    """Checked in millimetres: trimesh's closest-point search has absolute tolerances."""
    points = sample_query_points(shadow)
    for link in np.unique(points.links):
        meshes = [m for m in shadow.visual_meshes if m.link == link]
        mesh = trimesh.util.concatenate([trimesh.Trimesh(1000 * m.vertices, m.faces, process=False) for m in meshes])
        local = 1000 * points.local[points.links == link][:10]
        _, distance_mm, _ = trimesh.proximity.closest_point_naive(mesh, local)
        assert distance_mm.max() < 1e-6


def test_fingers_are_denser_than_the_palm(shadow: HandModel) -> None:
    points = sample_query_points(shadow, SurfaceSamplingConfig(num_points=2000))
    area = np.zeros(shadow.num_links)
    for m in shadow.visual_meshes:
        a, b, c = (m.vertices[m.faces[:, i]] for i in range(3))
        area[m.link] += 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    count = np.bincount(points.links, minlength=shadow.num_links)
    density = count / np.where(area > 0, area, np.inf)
    palm = density[shadow.link_index("palm")]
    for name in ("ffdistal", "mfmiddle", "thdistal", "lfmiddle"):
        assert density[shadow.link_index(name)] / palm == pytest.approx(4.0, rel=0.05)
    assert density[shadow.link_index("rfproximal")] / palm == pytest.approx(2.0, rel=0.05)
    assert density[shadow.link_index("lfmetacarpal")] / palm == pytest.approx(1.0, rel=0.1)


def test_link_weights_follow_geometric_height(shadow: HandModel) -> None:
    has = np.zeros(shadow.num_links, dtype=bool)
    for m in shadow.visual_meshes:
        has[m.link] = True
    height = geometric_height(shadow, has)
    assert height[shadow.link_index("ffdistal")] == 0
    assert height[shadow.link_index("thmiddle")] == 1
    assert height[shadow.link_index("thproximal")] == 2
    weights = link_weights(shadow, shadow.visual_meshes, SurfaceSamplingConfig())
    assert weights[shadow.link_index("palm")] == 1.0
    assert weights[shadow.link_index("ffknuckle")] == 1.0
    assert weights[shadow.link_index("ffmiddle")] == 4.0


def test_points_world_follows_fk(shadow: HandModel, rng: np.random.Generator) -> None:
    points = sample_query_points(shadow, SurfaceSamplingConfig(num_points=64))
    q = torch.tensor(rng.uniform(0, 0.5, (2, 22)), requires_grad=True)
    pos = torch.tensor(rng.normal(size=(2, 3)), requires_grad=True)
    rot = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1)
    T = shadow.forward(pos, rot, q)
    world = points.points_world(T)
    assert world.shape == (2, 64, 3)
    Tn = T.detach().numpy()
    Tq = Tn[:, points.links]
    manual = np.einsum("bqij,qj->bqi", Tq[..., :3, :3], points.local) + Tq[..., :3, 3]
    assert np.allclose(world.detach().numpy(), manual)
    world.sum().backward()
    assert q.grad is not None and q.grad.abs().sum() > 0
    assert torch.allclose(pos.grad, torch.full_like(pos, 64.0))


def test_collision_surface_and_hands_without_visual_geometry(shadow: HandModel, gripper: HandModel) -> None:
    coll = sample_query_points(shadow, SurfaceSamplingConfig(source="collision", num_points=100))
    assert len(coll) == 100
    assert set(np.unique(coll.links)) <= set(shadow.primitives.links.tolist())
    grip = sample_query_points(gripper, SurfaceSamplingConfig(num_points=50))
    assert len(grip) == 50


def test_farthest_point_sampling_spreads_points(rng: np.random.Generator) -> None:
    cluster = rng.normal(size=(500, 3)) * 0.001
    far = np.asarray([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    points = np.concatenate([cluster, far])
    chosen = farthest_point_sampling(points, 4)
    assert set(chosen[1:].tolist()) == {500, 501, 502}
    assert len(np.unique(farthest_point_sampling(points, 50))) == 50
