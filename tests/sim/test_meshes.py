"""Tests of the user mesh loader (sparsedff.sim.meshes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from sparsedff.errors import InputError
from sparsedff.sim import meshes
from sparsedff.sim.meshes import cache_dir, load_mesh_object


@pytest.fixture(autouse=True)
def private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("SPARSEDFF_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _textured_box(tmp_path: Path) -> Path:
    box = trimesh.creation.box((2.0, 1.0, 1.0))
    box.apply_translation((3.0, 0.0, 0.5))
    uv = np.random.default_rng(0).uniform(0.0, 1.0, (len(box.vertices), 2))
    image = np.zeros((16, 16, 3), np.uint8)
    image[:8] = (250, 20, 20)
    image[8:] = (20, 20, 250)
    visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(image))
    mesh = trimesh.Trimesh(box.vertices, box.faces, visual=visual, process=False)
    path = tmp_path / "crate.obj"
    mesh.export(path)
    return path


def test_textured_obj_keeps_texture_and_frame(tmp_path: Path) -> None:
    path = _textured_box(tmp_path)
    assert (tmp_path / "material.mtl").exists()
    asset = load_mesh_object(path, scale=0.05)
    assert asset.name == "crate" and asset.category == "mesh" and not asset.articulated
    body = asset.bodies[0]
    (part,) = body.visuals
    assert part.label == "object"
    assert part.texture is not None and part.texture.shape == (16, 16, 3)
    assert part.uv is not None and 0.0 <= part.uv.min() and part.uv.max() <= 1.0
    colours = {tuple(c) for c in part.texture.reshape(-1, 3)}
    assert colours == {(250, 20, 20), (20, 20, 250)}
    np.testing.assert_allclose(part.vertices.min(axis=0), [0.1, -0.025, 0.0], atol=1e-9)
    np.testing.assert_allclose(part.vertices.max(axis=0), [0.2, 0.025, 0.05], atol=1e-9)
    assert len(body.collisions) == 1 and body.collisions[0].kind == "mesh"
    np.testing.assert_allclose(body.mass, 0.1 * 0.05 * 0.05 * 500.0)


def test_wrapping_uv_is_folded_by_tiling(tmp_path: Path) -> None:
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    uv = np.random.default_rng(1).uniform(-1.0, 2.0, (len(box.vertices), 2))
    image = Image.fromarray(np.full((8, 8, 3), 120, np.uint8))
    mesh = trimesh.Trimesh(box.vertices, box.faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, image=image))
    mesh.export(tmp_path / "tiled.obj")
    (part,) = load_mesh_object(tmp_path / "tiled.obj", 0.1).bodies[0].visuals
    assert part.texture is not None and part.texture.shape == (24, 24, 3)
    assert part.uv is not None and 0.0 <= part.uv.min() and part.uv.max() <= 1.0


def test_stl_is_flat_grey_and_scaled(tmp_path: Path) -> None:
    path = tmp_path / "block.stl"
    trimesh.creation.box((1.0, 2.0, 3.0)).export(path)
    asset = load_mesh_object(path, scale=0.02)
    (part,) = asset.bodies[0].visuals
    assert part.texture is None and part.uv is None
    assert part.rgba[0] == part.rgba[1] == part.rgba[2]
    extent = part.vertices.max(axis=0) - part.vertices.min(axis=0)
    np.testing.assert_allclose(extent, [0.02, 0.04, 0.06], atol=1e-9)
    np.testing.assert_allclose(part.vertices.mean(axis=0), 0.0, atol=1e-9)
    assert asset.bodies[0].mass == pytest.approx(0.05)


def test_ply_vertex_colours_are_baked_into_parts(tmp_path: Path) -> None:
    sphere = trimesh.creation.icosphere(3)
    colours = np.where((sphere.vertices[:, 2] > 0)[:, None], [230, 30, 30, 255],
                       [30, 30, 230, 255]).astype(np.uint8)
    sphere.visual = trimesh.visual.ColorVisuals(sphere, vertex_colors=colours)
    path = tmp_path / "ball.ply"
    sphere.export(path)
    body = load_mesh_object(path, scale=0.05).bodies[0]
    assert 2 <= len(body.visuals) <= meshes.MAX_COLOUR_CLUSTERS
    assert all(p.label == "object" and p.texture is None for p in body.visuals)
    tops = [p for p in body.visuals if p.vertices[:, 2].mean() > 0.01]
    bottoms = [p for p in body.visuals if p.vertices[:, 2].mean() < -0.01]
    assert tops and bottoms
    assert all(p.rgba[0] > 0.8 and p.rgba[2] < 0.2 for p in tops)
    assert all(p.rgba[2] > 0.8 and p.rgba[0] < 0.2 for p in bottoms)
    assert sum(len(p.faces) for p in body.visuals) == len(sphere.faces)
    assert len(body.collisions) == 1


def test_many_colours_make_at_most_16_parts(tmp_path: Path) -> None:
    sphere = trimesh.creation.icosphere(2)
    rng = np.random.default_rng(2)
    colours = np.concatenate([rng.integers(0, 256, (len(sphere.vertices), 3)),
                              np.full((len(sphere.vertices), 1), 255)], axis=1).astype(np.uint8)
    sphere.visual = trimesh.visual.ColorVisuals(sphere, vertex_colors=colours)
    sphere.export(tmp_path / "confetti.ply")
    body = load_mesh_object(tmp_path / "confetti.ply", 0.05).bodies[0]
    assert 2 <= len(body.visuals) <= 16


def test_concave_mesh_is_decomposed_and_cached(tmp_path: Path, private_cache: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "ring.stl"
    trimesh.creation.annulus(0.02, 0.05, 0.03, sections=32).export(path)
    first = load_mesh_object(path).bodies[0]
    assert len(first.collisions) > 1
    assert all(c.kind == "mesh" for c in first.collisions)
    files = list((private_cache / "coacd").glob("*.npz"))
    assert len(files) == 1 and cache_dir() == private_cache / "coacd"
    with np.load(files[0], allow_pickle=False) as archive:
        assert len(archive.files) == len(first.collisions)

    def no_coacd(_solid: trimesh.Trimesh) -> list[np.ndarray]:
        raise AssertionError("the second load should hit the cache")

    monkeypatch.setattr(meshes, "_run_coacd", no_coacd)
    second = load_mesh_object(path).bodies[0]
    for a, b in zip(first.collisions, second.collisions, strict=True):
        np.testing.assert_array_equal(a.vertices, b.vertices)
    assert second.mass == first.mass
    ring_volume = np.pi * (0.05**2 - 0.02**2) * 0.03
    assert second.mass == pytest.approx(ring_volume * 500.0, rel=0.05)


def test_other_scale_is_another_cache_entry(tmp_path: Path, private_cache: Path) -> None:
    path = tmp_path / "ring.stl"
    trimesh.creation.annulus(0.02, 0.05, 0.03, sections=16).export(path)
    load_mesh_object(path, 1.0)
    load_mesh_object(path, 2.0)
    assert len(list((private_cache / "coacd").glob("*.npz"))) == 2


def test_corrupt_cache_is_recomputed(tmp_path: Path, private_cache: Path) -> None:
    path = tmp_path / "ring.stl"
    trimesh.creation.annulus(0.02, 0.05, 0.03, sections=16).export(path)
    parts = len(load_mesh_object(path).bodies[0].collisions)
    (cached,) = (private_cache / "coacd").glob("*.npz")
    cached.write_bytes(b"not a zip file")
    assert len(load_mesh_object(path).bodies[0].collisions) == parts


@pytest.mark.parametrize(
    ("name", "content", "problem"),
    [
        ("empty.obj", b"", "no triangles"),
        ("empty.stl", b"", "no triangles"),
        ("broken.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 10\n"
                       b"property float x\nend_header\n\x00\x01", "cannot read mesh"),
        ("flat.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", "no volume"),
        ("model.fbx", b"whatever", "unsupported mesh format"),
    ],
)
def test_bad_files_raise_input_error(tmp_path: Path, name: str, content: bytes,
                                     problem: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputError) as caught:
        load_mesh_object(path)
    assert name in str(caught.value) and problem in str(caught.value)
    assert caught.value.source == str(path)


def test_missing_file_and_bad_scale(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        load_mesh_object(tmp_path / "nothing.obj")
    path = tmp_path / "block.stl"
    trimesh.creation.box((1.0, 1.0, 1.0)).export(path)
    with pytest.raises(InputError, match="scale"):
        load_mesh_object(path, scale=0.0)


def test_a_given_mass_or_density_replaces_the_default_rule(tmp_path: Path) -> None:
    """19 × 7 × 28 cm (the box that took a benchmark run down): 1.5 kg by the clamped default,
    what the user says otherwise."""
    path = tmp_path / "carton.stl"
    trimesh.creation.box((0.19, 0.07, 0.28)).export(path)
    volume = 0.19 * 0.07 * 0.28
    assert load_mesh_object(path).bodies[0].mass == pytest.approx(1.5)
    assert load_mesh_object(path, mass_kg=0.45).bodies[0].mass == pytest.approx(0.45)
    assert load_mesh_object(path, density_kg_m3=100.0).bodies[0].mass == pytest.approx(volume * 100.0)
    assert load_mesh_object(path, density_kg_m3=2000.0).bodies[0].mass == pytest.approx(volume * 2000.0), "not clamped"
    assert meshes.mesh_mass(volume) == pytest.approx(1.5) and meshes.mesh_mass(1e-6) == pytest.approx(0.05)
    with pytest.raises(InputError, match="not both"):
        load_mesh_object(path, mass_kg=0.4, density_kg_m3=100.0)
    for kwargs in ({"mass_kg": 0.0}, {"mass_kg": float("nan")}, {"density_kg_m3": -3.0}):
        with pytest.raises(InputError, match="must be a positive number"):
            load_mesh_object(path, **kwargs)
