"""The diagnostic oracles of ``bench run`` (issue 14): right by construction, benchmark-only."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sparsedff.bench import grasp as G
from sparsedff.bench.oracles import ORACLES, POSITION_WEIGHT, applies, counterpart_features, oracle_pose, part_features
from sparsedff.bench.run_config import Layout, RunSettings, method_config
from sparsedff.bench.suite import TaskSpec
from sparsedff.hand import shadow_hand
from sparsedff.hand.pose import HandPose
from sparsedff.methods import METHODS

ROOT = Path(__file__).resolve().parents[2] / "src" / "sparsedff"


def _rigid(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
    T[:3, 3] = rng.uniform(-0.2, 0.2, 3)
    return T


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


def test_counterpart_features_follow_each_body_and_keep_the_background_apart(rng):
    """Two bodies moving differently: every target point gets the feature of the source point it
    came from, through its own body; points off the object share a feature of their own."""
    n, d = 300, 7
    source = rng.uniform(-0.05, 0.05, (n, 3))
    body = rng.integers(-1, 2, n)  # −1 = table or clutter, 0 and 1 the toy's bodies
    features = rng.normal(size=(n, d)).astype(np.float32)
    src_poses, tgt_poses = np.stack([_rigid(rng), _rigid(rng)]), np.stack([_rigid(rng), _rigid(rng)])
    pick = rng.permutation(n)[:200]
    target = np.empty((200, 3))
    for b in (-1, 0, 1):
        rows = np.flatnonzero(body[pick] == b)
        if b < 0:
            target[rows] = source[pick[rows]]
        else:
            local = _apply(np.linalg.inv(src_poses[b]), source[pick[rows]])
            target[rows] = _apply(tgt_poses[b], local) + rng.normal(0, 1e-7, (len(rows), 3))
    src_f, tgt_f = counterpart_features(target, body[pick], tgt_poses, source, body, src_poses, features)
    assert src_f.shape == (n, d + 1) and tgt_f.shape == (200, d + 1)
    on = body[pick] >= 0
    np.testing.assert_array_equal(tgt_f[on, :d], features[pick[on]])
    np.testing.assert_array_equal(tgt_f[on, d], 0.0)
    np.testing.assert_array_equal(tgt_f[~on], np.eye(d + 1)[d][None].repeat((~on).sum(), 0))
    np.testing.assert_array_equal(src_f[body < 0], tgt_f[~on][:1].repeat((body < 0).sum(), 0))
    np.testing.assert_array_equal(src_f[body >= 0, :d], features[body >= 0])


def test_part_features_are_a_one_hot_and_a_position_that_move_with_the_object(rng):
    points = rng.uniform(-0.1, 0.1, (400, 3))
    part = rng.integers(0, 4, 400)
    T = _rigid(rng)
    f = part_features(points, part, np.eye(4), 6)
    moved = part_features(_apply(T, points), part, T, 6)
    np.testing.assert_allclose(moved, f, atol=1e-5)
    assert f.shape == (400, 10)
    on = part > 0
    np.testing.assert_array_equal(f[on, :6], np.eye(6)[part[on]])
    np.testing.assert_array_equal(f[~on, -1], 1.0) and np.testing.assert_array_equal(f[~on, :-1], 0.0)
    pos = f[on, 6:9]
    assert pos.min() == 0.0 and pos.max() == pytest.approx(POSITION_WEIGHT)
    same = np.linalg.norm(f[on][:, None] - f[on][None], axis=-1)[part[on][:, None] == part[on][None]]
    other = np.linalg.norm(f[on][:, None] - f[on][None], axis=-1)[part[on][:, None] != part[on][None]]
    assert same.max() < other.min(), "a point is nearer every point of its own part than any other part"


def test_the_oracle_pose_is_the_demo_moved_with_the_object(rng):
    hand = shadow_hand()
    demo = HandPose.from_arrays(hand, [0.0, -0.09, 0.08], Rotation.random(random_state=1).as_matrix(), hand.default_q())
    T_src, T_tgt = _rigid(rng), _rigid(rng)
    moved = oracle_pose(demo, {"object": {"world_from_object": T_src.tolist()}}, {"object": {"world_from_object": T_tgt.tolist()}})
    T = T_tgt @ np.linalg.inv(T_src)
    np.testing.assert_allclose(moved.position, _apply(T, demo.position[None])[0], atol=1e-12)
    np.testing.assert_allclose(moved.rotation, T[:3, :3] @ demo.rotation, atol=1e-9)
    assert moved.joints == demo.joints


def test_oracles_are_benchmark_methods_only():
    """Named apart from the methods; no module outside ``bench/`` imports them or the ground truth
    reader they use, except the simulation that executes."""
    assert not set(ORACLES) & set(METHODS)
    assert method_config("oracle-features") == method_config("sparsedff")
    cross = TaskSpec.model_validate({"name": "x", "demo": {"object": "box1"}, "target": {"object": "box2"}})
    same = TaskSpec.model_validate({"name": "y", "demo": {"object": "box1"}, "target": {"object": "box1"}})
    hug = TaskSpec.model_validate({"name": "z", "demo": {"object": "monkey"}, "target": {"object": "monkey_hug"}})
    assert not applies("oracle-pose", cross) and applies("oracle-pose", same) and applies("oracle-features", cross)
    assert applies("oracle-pose", hug), "the monkey hugging the bear is the monkey"
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(("bench/", "sim/")):
            continue
        imported = {n.module for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.ImportFrom) and n.module}
        assert not imported & {"sparsedff.bench.oracles", "sparsedff.sim.groundtruth"}, rel


SUITE = """
suite: tiny-oracles
tasks:
  - {name: box, demo: {object: box1}, target: {object: box1}, trials: 1, seed: 3}
  - {name: cross, demo: {object: box1}, target: {object: box2}, trials: 1, seed: 3}
"""


def test_the_oracles_run_in_a_benchmark_and_skip_where_they_do_not_apply(tmp_path):
    path = tmp_path / "suite.yaml"
    path.write_text(SUITE)
    out = tmp_path / "run"
    settings = RunSettings(width=160, height=120, fit_iterations=20, restarts=2, iterations=4)
    results = G.main_run(out, path, ["oracle-pose", "oracle-features"], settings=settings, quiet=True)
    rows = {(r["task"], r["method"]): r for r in results["rows"]}
    assert rows[("box", "oracle-pose")]["successes"] == 1, "the stored demo, moved with the box, lifts it"
    assert rows[("box", "oracle-pose")]["pose_wrist_m"] == pytest.approx(0.0, abs=1e-9)
    assert rows[("cross", "oracle-pose")]["trials"] == 0 and rows[("cross", "oracle-pose")]["planned_trials"] == 0
    assert rows[("cross", "oracle-features")]["trials"] == 1 and rows[("box", "oracle-features")]["trials"] == 1
    layout = Layout(out / "work")
    assert not layout.record("cross", 0, "oracle-pose").exists() and not layout.model_dir("box", "oracle-pose").exists()
    assert "| oracle-pose | 100 | — |" in (out / "report.md").read_text()
    again = G.main_run(out, path, ["oracle-pose", "oracle-features"], settings=settings, quiet=True)
    assert again["rows"] == results["rows"], "a resumed run computes nothing"
