"""Property tests (hypothesis): random valid inputs never crash the readers and the field; random
damage always gives an :class:`InputError` (the CLI's exit 2), never another exception."""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sparsedff.errors import InputError
from sparsedff.field.field import FeatureField
from sparsedff.hand import shadow_hand
from sparsedff.hand.pose import read_pose
from sparsedff.scene import RGBDView, Scene
from sparsedff.scene.io import read_scene, write_scene
from sparsedff.sim.demo_store import demo_path

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
HAND = shadow_hand()


# ------------------------------------------------------------------------------- scene files

def _rigid(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = q, rng.uniform(-1, 1, 3)
    return T


@st.composite
def scenes(draw) -> Scene:
    n = draw(st.integers(1, 3))
    h, w = draw(st.integers(2, 12)), draw(st.integers(2, 12))
    views = []
    for i in range(n):
        seed = draw(st.integers(0, 2**31 - 1))
        rng = np.random.default_rng(seed)
        f = draw(st.floats(1.0, 2000.0))
        K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
        depth = np.round(rng.uniform(0, 3, (h, w)) * 1000) / 1000 * (rng.random((h, w)) > 0.3)
        mask = (rng.random((h, w)) > 0.5) if draw(st.booleans()) else None
        views.append(RGBDView(f"cam{i}", rng.integers(0, 256, (h, w, 3), dtype=np.uint8), depth, K, _rigid(seed), mask))
    return Scene(views=tuple(views))


@FAST
@given(scenes())
def test_valid_scenes_round_trip(scene):
    with tempfile.TemporaryDirectory() as tmp:
        write_scene(scene, Path(tmp) / "s")
        back = read_scene(Path(tmp) / "s")
    assert len(back.views) == len(scene.views)
    for a, b in zip(scene.views, back.views, strict=True):
        np.testing.assert_array_equal(a.color, b.color)
        np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-9)
        np.testing.assert_allclose(a.cam_to_world, b.cam_to_world, atol=1e-12)
        assert (a.mask is None) == (b.mask is None)


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory) -> Path:
    rng = np.random.default_rng(0)
    views = tuple(RGBDView(f"cam{i}", rng.integers(0, 256, (6, 8, 3), dtype=np.uint8), rng.uniform(0.5, 1.5, (6, 8)),
                           np.array([[10.0, 0, 4], [0, 10, 3], [0, 0, 1]]), _rigid(i)) for i in range(2))
    path = tmp_path_factory.mktemp("fuzz") / "scene"
    write_scene(Scene(views=views), path)
    return path


def _paths(value, prefix=()):
    """Every (path, value) inside a JSON value."""
    yield prefix, value
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _paths(v, (*prefix, i))


@FAST
@given(data=st.data())
def test_damaged_scene_json_is_always_an_input_error(scene_dir, data):
    original = json.loads((scene_dir / "scene.json").read_text())
    targets = [p for p, _ in _paths(original) if p]
    where = data.draw(st.sampled_from(targets))
    value = data.draw(JSON_VALUES)
    damaged = json.loads(json.dumps(original))
    node = damaged
    for key in where[:-1]:
        node = node[key]
    node[where[-1]] = value
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "scene"
        shutil.copytree(scene_dir, copy)
        (copy / "scene.json").write_text(json.dumps(damaged))
        try:
            read_scene(copy)
        except InputError as exc:
            assert exc.source and exc.problem
        # an edit that keeps the file valid (e.g. a number changed to another valid one) may read


@FAST
@given(st.binary(max_size=300))
def test_random_bytes_as_scene_json_are_an_input_error(scene_dir, raw):
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "scene"
        shutil.copytree(scene_dir, copy)
        (copy / "scene.json").write_bytes(raw)
        with pytest.raises(InputError):
            read_scene(copy)


# --------------------------------------------------------------------------------- pose files

DEMO = json.loads(demo_path("box1").read_text())


@FAST
@given(joint=st.sampled_from(sorted(DEMO["joints"])), value=JSON_VALUES, drop=st.booleans(), extra=st.text(max_size=5))
def test_pose_files_either_read_or_give_an_input_error(tmp_path, joint, value, drop, extra):
    pose = json.loads(json.dumps(DEMO))
    if drop:
        pose["joints"].pop(joint)
    else:
        pose["joints"][joint] = value
    if extra:
        pose["joints"][extra] = 0.0
    path = tmp_path / "pose.json"
    path.write_text(json.dumps(pose))
    try:
        read, _ = read_pose(path, HAND, clamp=True)
    except InputError as exc:
        assert str(path) in str(exc)
    else:
        lo, hi = HAND.joint_limits[:, 0], HAND.joint_limits[:, 1]
        q = np.array([read.joints[n] for n in HAND.joint_names])
        assert np.all(np.isfinite(q)) and np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)


@FAST
@given(q=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=4, max_size=4))
def test_any_quaternion_reads_as_a_unit_rotation_or_an_input_error(tmp_path, q):
    pose = json.loads(json.dumps(DEMO))
    pose["wrist"]["quaternion_wxyz"] = q
    path = tmp_path / "pose.json"
    path.write_text(json.dumps(pose, allow_nan=True))
    try:
        read, _ = read_pose(path, HAND)
    except InputError:
        return
    assert math.isclose(float(np.linalg.norm(read.quaternion_wxyz)), 1.0, abs_tol=1e-9)


# ---------------------------------------------------------------------------------- the field

@FAST
@given(n=st.integers(1, 60), c=st.integers(1, 6), k=st.integers(1, 10), seed=st.integers(0, 2**31 - 1),
       spread=st.floats(1e-3, 10.0))
def test_field_is_finite_and_a_convex_blend_near_the_cloud(n, c, k, seed, spread):
    rng = np.random.default_rng(seed)
    points = rng.normal(scale=spread, size=(n, 3))
    features = rng.normal(size=(n, c))
    field = FeatureField(points, features, k=k, cutoff_m=None)
    queries = torch.as_tensor(rng.normal(scale=2 * spread, size=(5, 3)))
    f = field(queries).numpy()
    assert f.shape == (5, c) and np.isfinite(f).all()
    assert np.all(f <= features.max(0) + 1e-9) and np.all(f >= features.min(0) - 1e-9)
