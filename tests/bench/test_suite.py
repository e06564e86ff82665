"""Benchmark suites: the built-in paper tables, user YAML files, and the trials' placements."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sparsedff.bench import suite as S
from sparsedff.errors import InputError
from sparsedff.sim.objects import LIBRARY_NAMES

TABLE1 = ["box1_to_box1", "box1_to_box2", "drill_to_drill", "bowl1_to_bowl1", "bowl1_to_bowl2", "bowl1_to_catbowl",
          "bowl1_to_mug", "bowl1_to_floating_mug", "bowl1_to_beer_barrel"]
TABLE2 = ["monkey_to_monkey", "monkey_to_monkey_scene", "monkey_to_small_bear", "big_bear_to_big_bear",
          "small_bear_to_small_bear", "small_bear_to_monkey"]


def test_builtin_suites_mirror_the_paper_tables():
    rigid, deformable = S.load_suite("paper-rigid"), S.load_suite("paper-deformable")
    assert [t.name for t in rigid.tasks] == TABLE1
    assert [t.name for t in deformable.tasks] == TABLE2
    for task in rigid.tasks + deformable.tasks:
        demo, target = task.name.split("_to_")
        assert (task.demo.object, task.target.object) == (demo, target)
        assert task.trials == 10 and set(task.paper) == {"sparsedff", "dff"}
        assert task.demo.object in LIBRARY_NAMES and task.target.object in LIBRARY_NAMES
    both = S.load_suite("paper")
    assert [t.name for t in both.tasks] == TABLE1 + TABLE2
    assert len({t.seed for t in both.tasks}) == len(both.tasks), "every task draws its own placements"
    assert rigid.tasks[6].paper == {"sparsedff": 0.8, "dff": 0.0}  # Bowl1→Mug, Table 1


def test_target_placements_are_seeded_per_trial_and_inside_the_ranges():
    suite = S.load_suite("paper")
    mug = next(t for t in suite.tasks if t.name == "bowl1_to_mug")
    toy = next(t for t in suite.tasks if t.name == "monkey_to_monkey")
    reqs = [S.target_request(suite, mug, i) for i in range(20)]
    assert reqs[3] == S.target_request(suite, mug, 3), "the same trial gives the same scene (every method)"
    assert len({r.yaw_deg for r in reqs}) == 20
    xy = np.array([r.position[:2] for r in reqs])
    assert np.all(np.abs(xy) <= 0.08) and xy.std(0).min() > 0.02
    assert all(0 <= r.yaw_deg < 360 and r.articulation is None for r in reqs)
    toys = [S.target_request(suite, toy, i) for i in range(5)]
    assert len({r.articulation for r in toys}) == 5, "toys are re-articulated in every trial"
    assert S.source_request(suite, toy).articulation == 0
    assert S.target_request(suite, mug, 0, 160, 120, depth_noise_m=0.0).depth_noise_m == 0.0


def test_source_request_of_a_library_object_is_its_canonical_demo_scene():
    from sparsedff.sim.demo_store import canonical_source_request

    suite = S.load_suite("paper")
    for task in suite.tasks:
        assert S.source_request(suite, task) == canonical_source_request(task.demo.object)


def test_clutter_is_detected_from_the_request():
    suite = S.load_suite("paper-deformable")
    scene = next(t for t in suite.tasks if t.name == "monkey_to_monkey_scene")
    assert S.has_clutter(S.target_request(suite, scene, 0))
    assert not S.has_clutter(S.source_request(suite, scene))
    beyond = S.load_suite("paper-beyond")
    hug, alone, clutter = beyond.tasks
    assert S.has_clutter(S.target_request(beyond, hug, 0)), "the companion bear is a distractor too"
    assert not S.has_clutter(S.target_request(beyond, alone, 0)) and S.has_clutter(S.target_request(beyond, clutter, 0))


def test_beyond_suite_holds_the_papers_touches():
    suite = S.load_suite("paper-beyond")
    assert [(t.action, t.part, t.demo.object, t.target.object, t.target.clutter) for t in suite.tasks] == [
        ("touch", "head", "monkey", "monkey_hug", None),
        ("touch", "rear", "monkey", "small_bear", None),
        ("touch", "rear", "monkey", "small_bear", 4),
    ]
    assert all(t.trials == 10 and not t.paper for t in suite.tasks), "the paper reports no rates for these"
    assert all(t.action == "grasp" and t.part is None for t in S.load_suite("paper").tasks)


def _write(tmp_path, text: str):
    path = tmp_path / "suite.yaml"
    path.write_text(text)
    return path


def test_user_suite_with_relative_mesh_and_pose_paths(tmp_path):
    (tmp_path / "meshes").mkdir()
    trimesh.creation.box((0.05, 0.05, 0.1)).export(tmp_path / "meshes" / "brick.stl")
    (tmp_path / "demo.json").write_text("{}")
    path = _write(tmp_path, """
suite: mine
tasks:
  - name: brick_to_brick
    demo: {object: meshes/brick.stl, pose: demo.json}
    target: {object: meshes/brick.stl, scale: 1.2}
    trials: 3
    placement: {x: [-0.02, 0.02], y: [0, 0], yaw_deg: [0, 90]}
""")
    suite = S.load_suite(path)
    task = suite.tasks[0]
    request = S.target_request(suite, task, 1)
    assert request.object == str((tmp_path / "meshes" / "brick.stl").resolve()) and request.scale == 1.2
    assert abs(request.position[0]) <= 0.02 and request.position[1] == 0 and request.yaw_deg <= 90
    assert suite.resolve(task.demo.pose) == str((tmp_path / "demo.json").resolve())
    assert request.mass_kg is None and request.density is None


def test_a_mesh_objects_mass_or_density_reaches_its_scene_requests(tmp_path):
    trimesh.creation.box((0.19, 0.07, 0.28)).export(tmp_path / "carton.stl")
    path = _write(tmp_path, """
suite: mine
tasks:
  - name: carton
    demo: {object: carton.stl, mass_kg: 0.45}
    target: {object: carton.stl, density: 120}
""")
    suite = S.load_suite(path)
    task = suite.tasks[0]
    assert S.source_request(suite, task).mass_kg == 0.45
    target = S.target_request(suite, task, 0)
    assert target.density == 120 and target.mass_kg is None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("suite: x\ntasks: []\n", "tasks"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: teapot}}\n", "teapot"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: box1}, trials: 0}\n", "trials"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: gone.obj}, target: {object: box1}}\n", "mesh file not found"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1, pose: nope.json}, target: {object: box1}}\n", "nope.json"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: box1, pose: p.json}}\n", "demo only"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: box1}}\n"
         "  - {name: a, demo: {object: box1}, target: {object: box1}}\n", "unique"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: box1}, placement: {x: [1, -1]}}\n", "low"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: box1}, colour: red}\n", "colour"),
        ("suite: [unclosed\n", "malformed YAML"),
        ("- just a list\n", "mapping"),
        ("!!python/object/apply:os.system ['true']\n", "malformed YAML"),
        ("suite: x\ntasks:\n  - {name: a, action: touch, demo: {object: monkey}, target: {object: monkey}}\n", "body part"),
        ("suite: x\ntasks:\n  - {name: a, part: head, demo: {object: monkey}, target: {object: monkey}}\n", "body part"),
        ("suite: x\ntasks:\n  - {name: a, action: touch, part: tail, demo: {object: monkey}, target: {object: monkey}}\n",
         "no body part 'tail'"),
        ("suite: x\ntasks:\n  - {name: a, action: touch, part: head, demo: {object: box1}, target: {object: monkey}}\n",
         "no body part 'head'"),
        ("suite: x\ntasks:\n  - {name: a, action: poke, demo: {object: box1}, target: {object: box1}}\n", "action"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1, mass_kg: 0.4}, target: {object: box1}}\n",
         "tasks.0.demo.mass_kg: for a mesh file; 'box1' has its own mass"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: box1, density: -1}}\n", "density"),
        ("suite: x\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: box1, mass_kg: 1, density: 2}}\n",
         "not both"),
    ],
)
def test_bad_suites_are_refused_naming_the_file(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as info:
        S.load_suite(path)
    assert info.value.source == str(path) and message in info.value.problem


def test_missing_suite_file_and_unknown_name():
    with pytest.raises(InputError, match="file not found"):
        S.load_suite("paper-nonexistent")


def test_rigid_reposing_suite_moves_each_object_with_itself():
    suite = S.load_suite("rigid-reposing")
    assert [(t.demo.object, t.target.object) for t in suite.tasks] == [(o, o) for o in ("box1", "mug", "bowl1", "drill")]
    assert all(t.trials == 10 and t.placement.yaw_deg == (0.0, 360.0) for t in suite.tasks)
    assert "rigid-reposing" not in {t.name for t in S.load_suite("paper").tasks}
