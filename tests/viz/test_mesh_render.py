"""Rendered pictures (``sparsedff.viz.mesh_render``): the posed hand mesh, the viewpoint shared
with the matplotlib pictures and the HTML reports, framing, dot sizes, captions."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sparsedff.hand.hands import load_hand
from sparsedff.sim.demo_store import stored_demo
from sparsedff.transforms import quat_multiply_np, quat_to_matrix_np
from sparsedff.viz.mesh_render import Dots, Surface, dot_radius, hand_surface, posed_hand_mesh, render_view, view_direction
from sparsedff.raster import caption
from sparsedff.viz.render import cloud_image

RED, GREEN, BLUE = (1.0, 0.0, 0.0), (0.0, 0.8, 0.0), (0.0, 0.0, 1.0)


def _centroid(image: np.ndarray, rgb: tuple[float, float, float]) -> np.ndarray:
    """(2,) mean (column, row) of the pixels whose strongest channel is the one of the pure colour
    ``rgb`` by a clear margin (shading changes the shade, not the hue)."""
    channel = int(np.argmax(rgb))
    px = image.astype(int)
    others = np.delete(px, channel, axis=-1).max(axis=-1)
    near = px[..., channel] > others + 60
    assert near.sum() > 20, f"colour {rgb} is not in the picture"
    rows, cols = np.nonzero(near)
    return np.array([cols.mean(), rows.mean()])


def _cube(centre, half: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    box = trimesh.creation.box(extents=(2 * half,) * 3)
    return np.asarray(box.vertices) + centre, np.asarray(box.faces)


def test_the_posed_mesh_moves_with_the_root_pose(rng):
    hand = load_hand()
    demo = stored_demo("box1", hand)
    v0, f0 = posed_hand_mesh(hand, demo)
    assert v0.shape[1] == 3 and f0.shape[1] == 3 and f0.max() == len(v0) - 1
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    shift = rng.normal(scale=0.2, size=3)
    moved = replace(demo, position=quat_to_matrix_np(q) @ demo.position + shift,
                    quaternion_wxyz=quat_multiply_np(q, demo.quaternion_wxyz))
    v1, f1 = posed_hand_mesh(hand, moved)
    np.testing.assert_array_equal(f0, f1)
    np.testing.assert_allclose(v1, v0 @ quat_to_matrix_np(q).T + shift, atol=1e-9)
    bent = replace(demo, joints={k: v + 0.3 for k, v in demo.joints.items()})
    assert np.abs(posed_hand_mesh(hand, bent)[0] - v0).max() > 0.01, "the joints move the fingers"


@pytest.mark.parametrize(("elevation", "azimuth"), [(35.0, -60.0), (20.0, 30.0), (60.0, 150.0)])
def test_the_rendered_view_is_the_matplotlib_view(elevation, azimuth):
    """Three balls on the world axes land in the same order left/right and up/down in MuJoCo's
    picture and matplotlib's, for any viewpoint: one camera convention."""
    corners = np.stack(np.meshgrid(*[[-0.2, 0.2]] * 3), -1).reshape(-1, 3)  # black: matplotlib crops the extremes
    points = np.vstack([[[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], corners])
    colours = np.vstack([[RED, GREEN, BLUE], np.zeros((8, 3))])
    mine = render_view([], [Dots(points, colours, 0.01)], size=(320, 240), elevation_deg=elevation, azimuth_deg=azimuth)
    theirs = cloud_image(points, colours, size=(320, 240), point_size=60, elevation_deg=elevation, azimuth_deg=azimuth)
    a = np.array([_centroid(mine, c) for c in (RED, GREEN, BLUE)])
    b = np.array([_centroid(theirs, c) for c in (RED, GREEN, BLUE)])
    for i, j in ((0, 1), (0, 2), (1, 2)):
        for axis in (0, 1):
            if abs(b[i, axis] - b[j, axis]) > 10:
                assert np.sign(a[i, axis] - a[j, axis]) == np.sign(b[i, axis] - b[j, axis]), (i, j, axis)
    assert np.isclose(np.linalg.norm(view_direction(elevation, azimuth)), 1.0)


def test_the_view_frames_everything_on_white():
    v, f = _cube(np.array([0.3, -0.2, 0.05]), 0.05)
    picture = render_view([Surface(v, f, (1.0, 0.55, 0.1))], [Dots.uniform([[0.3, -0.32, 0.0]], BLUE, 0.02)],
                          size=(200, 160))
    assert picture.shape == (160, 200, 3) and (picture[0, 0] == 255).all(), "a white background"
    drawn = np.abs(picture.astype(int) - 255).max(axis=-1) > 40
    rows, cols = np.nonzero(drawn)
    assert drawn.mean() > 0.05, "the objects fill a good part of the picture"
    assert rows.min() > 0 and cols.min() > 0 and rows.max() < 159 and cols.max() < 199, "nothing is cut off"
    _centroid(picture, BLUE)
    orange = (picture[..., 0] > 150) & (picture[..., 2] < 90)
    assert orange.sum() > 200, "the mesh is drawn in its colour, shaded"


def test_a_hand_surface_is_drawn():
    hand = load_hand()
    surface = hand_surface(hand, stored_demo("box1", hand), (0.15, 0.35, 0.95))
    picture = render_view([surface], title="a hand", size=(240, 200))
    blue = (picture[..., 2] > 150) & (picture[..., 0] < 120)
    assert blue.mean() > 0.03
    assert (picture[:30] < 100).any(), "the title is written at the top"


def test_dots_close_the_gaps_of_a_grid():
    grid = np.stack(np.meshgrid(np.arange(10), np.arange(10), [0.0]), -1).reshape(-1, 3) * 0.01
    assert dot_radius(grid) == pytest.approx(0.009)
    assert dot_radius(grid[:1]) == 0.0015 and dot_radius(grid * 0.01) == 0.0015


def test_a_caption_changes_only_the_top_left():
    frame = np.full((120, 160, 3), 200, dtype=np.uint8)
    out = caption(frame, "hold")
    changed = (out != frame).any(axis=-1)
    rows, cols = np.nonzero(changed)
    assert changed.any() and rows.max() < 40 and cols.max() < 100 and (frame == 200).all()
