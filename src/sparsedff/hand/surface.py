"""Query points on the hand's surface (paper §3.3: "a higher sampling density on the fingers").

The ``Q`` query points are fixed in link frames, so the same points follow the hand through
forward kinematics: ``points.points_world(T_world_link)`` → ``(B, Q, 3)``.

Sampling, deterministic for a seed:

1. Each link gets a weight from its place in the tree. The *geometric height* of a link is the
   number of surface-carrying links on the longest path from it down to a fingertip (distal
   phalanx 0, middle 1, proximal 2; links without surface are skipped). A link of height ``h``
   weighs ``level_weights[h]`` (default 4, 4, 2: distal and middle phalanges four times the
   palm's density, proximal phalanges twice); the root and every link further from the tips
   weigh ``base_weight`` (1).
2. Link ``l`` receives ``Q_l ∝ area_l · weight_l`` points (largest-remainder rounding).
3. On each link, ``oversample · Q_l`` candidates are drawn area-uniformly on its triangles and
   thinned to ``Q_l`` by farthest-point sampling, which spreads them evenly over the link.

Per-link allocation keeps the finger weighting (a farthest-point pass over the whole hand would
even it out again).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from sparsedff.hand.geometry import FloatArray, IntArray, LinkMesh, LinkPoints
from sparsedff.hand.model import HandModel
from sparsedff.hand.surface_config import SurfaceSamplingConfig


def geometric_height(hand: HandModel, has_surface: npt.NDArray[np.bool_]) -> IntArray:
    """(L,) geometric height of each link (see the module docstring)."""
    height = np.zeros(hand.num_links, dtype=np.int64)
    for link in range(hand.num_links - 1, 0, -1):
        parent = int(hand.link_parents[link])
        below = height[link] + 1 if has_surface[link] else height[link]
        height[parent] = max(height[parent], below)
    return height


def link_weights(hand: HandModel, meshes: tuple[LinkMesh, ...], config: SurfaceSamplingConfig) -> FloatArray:
    """(L,) density weight of each link for the given surface meshes."""
    has_surface = np.zeros(hand.num_links, dtype=bool)
    for mesh in meshes:
        has_surface[mesh.link] = True
    height = geometric_height(hand, has_surface)
    weights = np.full(hand.num_links, config.base_weight)
    for link in range(1, hand.num_links):
        if height[link] < len(config.level_weights):
            weights[link] = config.level_weights[height[link]]
    return weights


def farthest_point_sampling(points: FloatArray, k: int, start: int = 0) -> IntArray:
    """Greedy farthest-point thinning: (M, 3) points → (k,) indices, beginning at ``start``."""
    n = points.shape[0]
    k = min(k, n)
    chosen = np.empty(k, dtype=np.int64)
    if k == 0:
        return chosen
    chosen[0] = start
    dist = np.einsum("ij,ij->i", points - points[start], points - points[start])
    for i in range(1, k):
        chosen[i] = int(np.argmax(dist))
        diff = points - points[chosen[i]]
        np.minimum(dist, np.einsum("ij,ij->i", diff, diff), out=dist)
    return chosen


def _triangle_areas(vertices: FloatArray, faces: IntArray) -> FloatArray:
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def _sample_triangles(
    vertices: FloatArray, faces: IntArray, areas: FloatArray, n: int, rng: np.random.Generator
) -> FloatArray:
    """``n`` points drawn uniformly by area on a triangle soup."""
    tri = rng.choice(len(faces), size=n, p=areas / areas.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    a, b, c = (vertices[faces[tri, i]] for i in range(3))
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)


def _allocate(share: FloatArray, total: int) -> IntArray:
    """Largest-remainder rounding of ``total · share / share.sum()``."""
    exact = total * share / share.sum()
    counts = np.floor(exact).astype(np.int64)
    order = np.argsort(-(exact - counts), kind="stable")
    counts[order[: total - int(counts.sum())]] += 1
    return counts


def sample_query_points(hand: HandModel, config: SurfaceSamplingConfig | None = None) -> LinkPoints:
    """Place ``config.num_points`` query points on the hand (module docstring) → :class:`LinkPoints`."""
    config = config or SurfaceSamplingConfig()
    meshes = hand.surface_meshes(config.source)
    rng = np.random.default_rng(config.seed)
    per_link: dict[int, tuple[FloatArray, IntArray, FloatArray]] = {}
    for link in sorted({m.link for m in meshes}):
        parts = [m for m in meshes if m.link == link]
        offsets = np.cumsum([0] + [len(m.vertices) for m in parts[:-1]])
        vertices = np.concatenate([m.vertices for m in parts])
        faces = np.concatenate([m.faces + o for m, o in zip(parts, offsets, strict=True)])
        areas = _triangle_areas(vertices, faces)
        if areas.sum() > 0:
            per_link[link] = (vertices, faces, areas)
    if not per_link:
        raise ValueError(f"hand {hand.name!r} has no surface to sample")
    links = np.asarray(sorted(per_link), dtype=np.int64)
    weights = link_weights(hand, meshes, config)
    share = np.asarray([per_link[int(l)][2].sum() * weights[l] for l in links])
    counts = _allocate(share, config.num_points)
    out_links, out_local = [], []
    for link, count in zip(links, counts, strict=True):
        if count == 0:
            continue
        vertices, faces, areas = per_link[int(link)]
        candidates = _sample_triangles(vertices, faces, areas, int(count) * config.oversample, rng)
        keep = farthest_point_sampling(candidates, int(count))
        out_links.append(np.full(len(keep), link, dtype=np.int64))
        out_local.append(candidates[keep])
    return LinkPoints(np.concatenate(out_links), np.concatenate(out_local))
