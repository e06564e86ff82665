"""Feature pictures: joint PCA colours, similarity colours, offscreen cloud images, ``viz field``."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from PIL import Image

from sparsedff.cli import main
from sparsedff.sim.demo_store import demo_path
from sparsedff.viz import cloud_image, grid, pca_colors, similarity_colors


def _fitted(tmp_path, source: str, target: list[str], iterations: int) -> None:
    """A tiny source scene (``src``), a target (``tgt``, from ``sim scene`` options) and a model
    (``model``) fitted with the source's stored demo, under ``tmp_path``."""
    demo = tmp_path / "demo.json"
    shutil.copy(demo_path(source), demo)
    small = ["--width", "128", "--height", "96", "--quiet"]
    assert main(["sim", "scene", "--object", source, "--out", str(tmp_path / "src"), *small]) == 0
    assert main(["sim", "scene", *target, "--out", str(tmp_path / "tgt"), *small]) == 0
    assert main(["fit", "--scene", str(tmp_path / "src"), "--demo", str(demo), "--out", str(tmp_path / "model"),
                 "--iterations", str(iterations), "--quiet"]) == 0


def test_pca_colours_are_joint_bounded_and_deterministic(rng):
    a = rng.normal(size=(300, 12))
    b = np.concatenate([a[:50], rng.normal(size=(100, 12))])
    ca, cb = pca_colors([a, b])
    assert ca.shape == (300, 3) and cb.shape == (150, 3)
    assert ca.min() >= 0 and ca.max() <= 1
    np.testing.assert_allclose(cb[:50], ca[:50])  # the same feature gets the same colour in both clouds
    again = pca_colors([a, b])
    np.testing.assert_array_equal(again[0], ca)
    order = rng.permutation(300)  # colours belong to features, not to row order or SVD signs
    np.testing.assert_allclose(pca_colors([a[order], b])[0], ca[order], atol=1e-9)
    assert pca_colors([rng.normal(size=(20, 2))])[0].shape == (20, 3)
    with pytest.raises(ValueError):
        pca_colors([a, rng.normal(size=(5, 3))])


def test_similarity_is_yellow_at_the_reference(rng):
    f = rng.normal(size=(200, 8))
    colours, diff = similarity_colors(f, f[17])
    assert diff[17] == 0 and diff.argmin() == 17
    assert colours[17, 0] > 0.9 and colours[17, 1] > 0.8  # viridis' yellow end
    assert colours.shape == (200, 3)


def test_cloud_image_draws_the_points_and_grid_tiles(rng):
    points = rng.uniform(-0.05, 0.05, (500, 3))
    blank = cloud_image(np.zeros((0, 3)), np.zeros((0, 3)), size=(200, 160))
    image = cloud_image(points, np.tile([1.0, 0.0, 0.0], (500, 1)), "red", size=(200, 160))
    assert image.shape == (160, 200, 3) and image.dtype == np.uint8
    reddish = (image[..., 0] > 150) & (image[..., 1] < 100)
    assert reddish.sum() > 200 and not ((blank[..., 0] > 150) & (blank[..., 1] < 100)).any()
    tiled = grid([image, blank, image], 2)
    assert tiled.shape == (320, 400, 3) and (tiled[160:, 200:] == 255).all()


def test_viz_field_writes_every_picture(tmp_path, capsys):
    _fitted(tmp_path, "bowl1", ["--object", "bowl2", "--yaw", "50"], 20)
    out = tmp_path / "viz"
    assert main(["viz", "field", "--model", str(tmp_path / "model"), "--scene", str(tmp_path / "tgt"), "--out", str(out),
                 "--ply"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"source_raw.png", "source_refined.png", "source_pruning.png", "target_raw.png", "target_refined.png",
            "similarity.png", "field.png", "source_raw.ply", "target_refined.ply"} <= names
    picture = np.asarray(Image.open(out / "field.png").convert("RGB"))
    assert picture.std() > 10, "the picture is not blank"
    # the model remembers its source scene; a missing one is a clean error
    shutil.rmtree(tmp_path / "src")
    assert main(["viz", "field", "--model", str(tmp_path / "model"), "--out", str(tmp_path / "viz2")]) == 2
    assert "source scene not found" in capsys.readouterr().err


def test_viz_transfer_draws_hands_restarts_and_energy_curves(tmp_path):
    import json

    _fitted(tmp_path, "box1", ["--object", "box1", "--yaw", "30"], 10)
    result = tmp_path / "result.json"
    assert main(["transfer", "--model", str(tmp_path / "model"), "--scene", str(tmp_path / "tgt"), "--out", str(result),
                 "--restarts", "3", "--iterations", "12", "--record", "--quiet"]) == 0
    record = json.loads(result.read_text())["optimization"]
    assert len(record["restart_positions"]) == 3 and len(record["labels"]) == 3
    assert set(record["history"]) == {"feature", "penetration", "self_penetration", "joint_limits", "surface_distance"}
    assert all(len(v) == 12 for v in record["history"].values())
    out = tmp_path / "viz"
    assert main(["viz", "transfer", "--result", str(result), "--out", str(out), "--quiet"]) == 0
    assert {p.name for p in out.iterdir()} == {"source_demo.png", "target_result.png", "energy.png", "transfer.png"}
    picture = np.asarray(Image.open(out / "target_result.png").convert("RGB")).astype(int)
    blue = (picture[..., 2] > 180) & (picture[..., 0] < 90)
    assert blue.sum() > 100, "the optimised hand is drawn"
