"""Multi-view ICP refinement of the views' calibration (sparsedff.scene.align)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sparsedff.bench.cache import SceneCache
from sparsedff.bench.perturb import SensorPerturbation
from sparsedff.scene.align import AlignConfig, _mean_rigid, align_views
from sparsedff.scene.io import read_scene
from sparsedff.sim.tabletop import SceneRequest

CENTRE = np.array([0.0, 0.0, 0.06, 1.0])


def centre_error_m(truth: np.ndarray, estimate: np.ndarray) -> float:
    """How far a view's estimate moves the point it sees at the workspace centre, metres."""
    return float(np.linalg.norm((estimate @ np.linalg.inv(truth) @ CENTRE - CENTRE)[:3]))


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    cache = SceneCache(tmp_path_factory.mktemp("align"))
    request = SceneRequest(object="box1", yaw_deg=30.0, position=(0.03, -0.02, 0.0), width=320, height=240)
    clean = read_scene(cache.scene(request).scene_dir)
    bad = read_scene(cache.scene(request, perturbation=SensorPerturbation(extrinsic_m=0.005, extrinsic_deg=1.0)).scene_dir)
    return clean, bad


def test_alignment_undoes_most_of_a_calibration_error(scenes):
    clean, bad = scenes
    fixed, report = align_views(bad)
    truth = [v.cam_to_world for v in clean.views]
    before = np.mean([centre_error_m(T, v.cam_to_world) for T, v in zip(truth, bad.views, strict=True)])
    after = np.mean([centre_error_m(T, v.cam_to_world) for T, v in zip(truth, fixed.views, strict=True)])
    assert before > 0.006 and after < before / 2
    assert report.corrections.shape == (4, 4, 4) and np.all(report.fitness > 0.9)
    assert np.allclose(_mean_rigid(report.corrections), np.eye(4), atol=1e-9)  # re-centred
    for a, b in zip(fixed.views, bad.views, strict=True):  # only the extrinsics change
        np.testing.assert_array_equal(a.depth_m, b.depth_m)
        np.testing.assert_array_equal(a.K, b.K)
        R = a.cam_to_world[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)


def test_an_exact_calibration_stays_within_millimetres(scenes):
    clean, _ = scenes
    fixed, report = align_views(clean)
    errors = [centre_error_m(a.cam_to_world, b.cam_to_world) for a, b in zip(clean.views, fixed.views, strict=True)]
    assert max(errors) < 0.003
    assert np.all(report.rotation_deg < 0.5)


def test_a_single_view_is_returned_unchanged(scenes):
    clean, _ = scenes
    one = replace(clean, views=clean.views[:1])
    fixed, report = align_views(one, AlignConfig())
    assert fixed is one and np.array_equal(report.corrections, np.eye(4)[None])


def test_mean_rigid_of_equal_motions_is_that_motion(rng):
    A = np.eye(4)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    A[:3, :3] = q * np.sign(np.linalg.det(q))
    A[:3, 3] = rng.normal(size=3)
    np.testing.assert_allclose(_mean_rigid(np.stack([A, A, A])), A, atol=1e-12)
