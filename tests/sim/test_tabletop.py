"""Integration: simulated tabletop scenes rendered from the four corner cameras."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from sparsedff.scene.geometry import fuse
from sparsedff.scene.io import read_scene
from sparsedff.sim.assets import PART_VOCABULARY
from sparsedff.sim.objects import COMPOSITIONS, LIBRARY_NAMES, make_object
from sparsedff.sim.groundtruth import distance_to_surface, load_ground_truth, object_surface
from sparsedff.sim.tabletop import SceneRequest, rebuild, render_scene

SMALL = dict(width=320, height=240, depth_noise_m=0.0)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    """Every library object rendered once, small and noise-free."""
    out = {}
    root = tmp_path_factory.mktemp("library")
    for i, name in enumerate(LIBRARY_NAMES):
        request = SceneRequest(object=name, yaw_deg=37.0 * i, articulation=i if make_object(name).articulated else None, **SMALL)
        gt = render_scene(request, root / name)
        out[name] = (root / name, gt)
    return out


@pytest.mark.parametrize("name", LIBRARY_NAMES)
def test_library_object_settles_is_seen_and_labelled(rendered, name):
    path, gt = rendered[name]
    scene = read_scene(path)
    assert [v.name for v in scene.views] == ["cam0", "cam1", "cam2", "cam3"]
    if name not in COMPOSITIONS:  # two soft toys on each other may still creep (< 0.03 rad/s) at 4 s
        assert gt["settle_s"] < 4.0, "the object came to rest"
    seen = [int(v.mask.sum()) for v in scene.views]
    assert sum(s > 150 for s in seen) >= 3, f"object visible in ≥ 3 views: {seen}"
    labels = set()
    for view in gt["views"]:
        part = np.asarray(Image.open(path / view["part_labels"]))
        body = np.asarray(Image.open(path / view["body_labels"]))
        assert part.shape == (240, 320) and body.shape == (240, 320)
        mask = scene.view(view["name"]).mask
        assert np.all((part > 0) <= mask), "labels only on the object"
        assert np.all((body > 0) == mask), "every object pixel belongs to a body"
        labels |= set(np.unique(part[mask]).tolist())
    assert len(labels - {0}) >= 2, f"several semantic parts visible: {[PART_VOCABULARY[i] for i in labels]}"
    assert gt["part_vocabulary"] == list(PART_VOCABULARY)
    T = np.asarray(gt["object"]["world_from_object"])
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6)
    assert abs(T[0, 3]) < 0.1 and abs(T[1, 3]) < 0.1, "stays near where it was placed"


@pytest.mark.parametrize("name", ["box1", "mug", "drill", "bowl1", "monkey"])
def test_depth_backprojects_onto_the_true_surface(rendered, name):
    path, gt = rendered[name]
    cloud = fuse(read_scene(path), use_mask=True, crop=False)
    dist = distance_to_surface(object_surface(load_ground_truth(path)), cloud.points)
    assert np.median(dist) <= 0.002, f"median {1000 * np.median(dist):.2f} mm"
    assert np.quantile(dist, 0.9) <= 0.004


def test_cameras_aim_at_the_object(rendered):
    _, gt = rendered["box1"]
    scene = read_scene(rendered["box1"][0])
    for view in scene.views:
        v, u = np.nonzero(view.mask)
        centre = np.array([u.mean(), v.mean()])
        assert np.linalg.norm(centre - [view.K[0, 2], view.K[1, 2]]) < 0.25 * view.width


def test_monkey_scene_has_clutter_outside_the_mask(rendered):
    path, gt = rendered["monkey_scene"]
    assert len(gt["clutter"]) == 4
    scene = read_scene(path)
    cloud = fuse(scene, crop=True)
    obj = fuse(scene, use_mask=True, crop=True)
    above = cloud.points[:, 2] > 0.01
    assert above.sum() > 1.3 * (obj.points[:, 2] > 0.01).sum(), "clutter is seen besides the monkey"


def test_monkey_hug_drops_the_monkey_onto_its_companion_bear(rendered):
    path, gt = rendered["monkey_hug"]
    assert [c["name"] for c in gt["clutter"]] == ["big_bear"]
    request = SceneRequest.model_validate(gt["request"])
    table = rebuild(gt)
    model, data = table.model, table.data
    monkey = {g for g in range(model.ngeom) if model.body(model.geom_bodyid[g]).name.startswith("object/")}
    bear = {g for g in range(model.ngeom) if model.body(model.geom_bodyid[g]).name.startswith("clutter0/")}
    touching = {(c.geom1 in monkey and c.geom2 in bear) or (c.geom2 in monkey and c.geom1 in bear)
                for c in data.contact[: data.ncon]}
    assert True in touching, "the monkey rests on the bear"
    T_monkey = np.asarray(gt["object"]["world_from_object"])
    T_bear = np.asarray(gt["clutter"][0]["world_from_object"])
    yaw = np.deg2rad(request.yaw_deg)
    offset = T_bear[:2, 3] - T_monkey[:2, 3]
    expected = 0.16 * np.array([np.cos(yaw), np.sin(yaw)])
    assert np.linalg.norm(offset - expected) < 0.04, "the bear sits where the composition puts it, turned with the yaw"
    bodies = {b["name"]: np.asarray(b["world_from_body"]) for b in gt["object"]["bodies"]}
    to_bear = {n: np.linalg.norm(bodies[n][:2, 3] - T_bear[:2, 3]) for n in ("head", "tail3")}
    assert to_bear["head"] < to_bear["tail3"] - 0.1, "the head lies towards the bear, the tail away from it"


def test_same_request_gives_identical_images_and_rebuild_restores_the_state(tmp_path):
    request = SceneRequest(object="mug", yaw_deg=120.0, seed=3, width=160, height=120, depth_noise_m=0.002)
    gt_a = render_scene(request, tmp_path / "a")
    gt_b = render_scene(request, tmp_path / "b")
    for view in gt_a["views"]:
        for f in ("color.png", "depth.png", "mask.png"):
            assert (tmp_path / "a" / view["name"] / f).read_bytes() == (tmp_path / "b" / view["name"] / f).read_bytes()
    assert gt_a["qpos"] == gt_b["qpos"]
    table = rebuild(json.loads((tmp_path / "a" / "gt.json").read_text()))
    np.testing.assert_array_equal(table.data.qpos, gt_a["qpos"])


def test_other_seed_changes_the_noise_only(tmp_path):
    base = dict(object="box1", width=160, height=120, depth_noise_m=0.002)
    render_scene(SceneRequest(seed=0, **base), tmp_path / "a")
    render_scene(SceneRequest(seed=1, **base), tmp_path / "b")
    a, b = read_scene(tmp_path / "a"), read_scene(tmp_path / "b")
    np.testing.assert_array_equal(a.views[0].color, b.views[0].color)
    assert not np.array_equal(a.views[0].depth_m, b.views[0].depth_m)


def test_noisy_depth_stays_near_the_surface(tmp_path):
    gt = render_scene(SceneRequest(object="box1", width=320, height=240), tmp_path / "s")
    assert gt["request"]["depth_noise_m"] > 0, "the default has noise"
    dist = distance_to_surface(object_surface(load_ground_truth(tmp_path / "s")), fuse(read_scene(tmp_path / "s"), use_mask=True).points)
    assert 0.0003 < np.median(dist) < 0.004


def test_pose_flags_move_the_object(tmp_path):
    gt = render_scene(SceneRequest(object="box1", position=(0.05, -0.04, 0.0), yaw_deg=90.0, scale=0.8, **SMALL), tmp_path / "s")
    T = np.asarray(gt["object"]["world_from_object"])
    np.testing.assert_allclose(T[:2, 3], [0.05, -0.04], atol=0.01)
    assert abs(T[0, 0]) < 0.1 and abs(T[1, 0]) > 0.99, "yawed by 90°"
    height = object_surface(load_ground_truth(tmp_path / "s")).bounds[1, 2]
    assert height == pytest.approx(0.8 * 0.21, rel=0.1)


def test_mesh_path_object(tmp_path):
    mesh = trimesh.creation.box(extents=(0.06, 0.05, 0.12))
    mesh.apply_translation([0.0, 0.0, 0.06])
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile([200, 40, 40, 255], (len(mesh.vertices), 1)))
    mesh.export(tmp_path / "block.ply")
    gt = render_scene(SceneRequest(object=str(tmp_path / "block.ply"), **SMALL), tmp_path / "s")
    scene = read_scene(tmp_path / "s")
    assert sum(int(v.mask.sum()) > 100 for v in scene.views) >= 3
    assert gt["object"]["source"] == "mesh"
    top = fuse(scene, use_mask=True).points[:, 2].max()
    assert top == pytest.approx(0.12, abs=0.005)


def test_a_mesh_mass_reaches_the_simulation_and_gt_json(tmp_path):
    mesh = trimesh.creation.box(extents=(0.06, 0.05, 0.12))
    mesh.export(tmp_path / "block.stl")
    request = SceneRequest(object=str(tmp_path / "block.stl"), mass_kg=0.3, **SMALL)
    gt = render_scene(request, tmp_path / "s")
    assert gt["object"]["mass_kg"] == pytest.approx(0.3)
    assert gt["request"]["mass_kg"] == 0.3 and "density" not in gt["request"]
    assert SceneRequest.model_validate(gt["request"]) == request
    library = render_scene(SceneRequest(object="box1", **SMALL), tmp_path / "b")
    assert library["object"]["mass_kg"] == pytest.approx(sum(b.mass for b in make_object("box1").bodies))


def test_scene_requests_without_a_mass_keep_their_old_form():
    """The cache keys of scenes rendered before mass_kg and density existed do not change."""
    request = SceneRequest(object="box1")
    assert "mass_kg" not in request.model_dump(mode="json") and "density" not in request.model_dump_json()
    assert SceneRequest(object="a.obj", density=300.0).model_dump()["density"] == 300.0
    with pytest.raises(ValueError, match="has its own"):
        SceneRequest(object="box1", mass_kg=1.0)
    with pytest.raises(ValueError, match="not both"):
        SceneRequest(object="a.obj", mass_kg=1.0, density=2.0)
