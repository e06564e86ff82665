"""``bench run``: methods, the method/evaluation split, a tiny resumable end-to-end run, workers."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sparsedff.bench import grasp as G
from sparsedff.bench.cache import SceneCache
from sparsedff.bench.pose_error import pose_error
from sparsedff.bench.run_config import Layout, RunSettings, method_config
from sparsedff.bench.suite import load_suite
from sparsedff.errors import InputError
from sparsedff.scene.io import read_scene
from sparsedff.sim.tabletop import SceneRequest
from sparsedff.sim.touch import TouchConfig

TINY = RunSettings(width=160, height=120, fit_iterations=20, restarts=2, iterations=4)


def test_refine_overrides_and_seed_offset_reach_the_methods_with_phi(tmp_path):
    settings = RunSettings(refine={"input_norm": "center", "iterations": 7})
    assert settings.fit_config("sparsedff").refine.input_norm == "center"
    assert settings.fit_config("no-prune").refine.iterations == 7
    assert settings.fit_config("dff").refine is None and settings.fit_config("no-refine").refine is None
    assert RunSettings(fit_iterations=5, refine={"iterations": 7}).fit_config("sparsedff").refine.iterations == 5
    path = tmp_path / "suite.yaml"
    path.write_text(SUITE)
    out = tmp_path / "run"
    results = G.main_run(out, path, ["dff"], trials=1, settings=TINY.model_copy(update={"seed_offset": 100}), quiet=True)
    assert results["rows"][0]["seeds"] == [[103, 0]]


def test_methods_are_the_full_method_the_naive_baseline_and_the_ablations():
    full, dff = method_config("sparsedff"), method_config("dff")
    assert full.refine is not None and full.prune.enabled
    assert dff.refine is None and not dff.prune.enabled
    assert method_config("no-refine").refine is None and method_config("no-refine").prune.enabled
    assert method_config("no-prune").refine == full.refine and not method_config("no-prune").prune.enabled
    assert dff.backbone == full.backbone and dff.field == full.field, "the baseline keeps everything else"
    with pytest.raises(InputError, match="unknown method"):
        method_config("unidexgrasp")


def test_a_cluttered_scene_reaches_the_method_without_masks(tmp_path):
    cache = SceneCache(tmp_path)
    request = SceneRequest(object="monkey_scene", width=96, height=72)
    bare = cache.scene(request, masks=False)
    assert all(v.mask is None for v in read_scene(bare.scene_dir).views)
    assert (bare.eval_dir / "gt.json").is_file() and not (bare.scene_dir / "gt.json").exists()
    masked = cache.scene(request)
    assert masked.key != bare.key and all(v.mask is not None for v in read_scene(masked.scene_dir).views)


SUITE = """
suite: tiny
tasks:
  - {name: box, demo: {object: box1}, target: {object: box1}, trials: 2, seed: 3,
     placement: {x: [-0.02, 0.02], y: [-0.02, 0.02], yaw_deg: [0, 30]}, paper: {sparsedff: 1.0}}
"""


def test_tiny_run_writes_results_and_resumes_without_recomputing(tmp_path):
    path = tmp_path / "suite.yaml"
    path.write_text(SUITE)
    out = tmp_path / "run"
    results = G.main_run(out, path, ["sparsedff", "dff"], trials=1, settings=TINY, quiet=True)
    rows = {r["method"]: r for r in results["rows"]}
    assert set(rows) == {"sparsedff", "dff"}
    for r in rows.values():
        assert r["trials"] == 1 and r["planned_trials"] == 1 and r["seeds"] == [[3, 0]]
        assert r["success_rate"] in (0.0, 1.0) and r["median_transfer_s"] > 0
    assert rows["sparsedff"]["paper_success_rate"] == 1.0 and rows["dff"]["paper_success_rate"] is None
    assert results["config"]["prepared"][0]["demo"] == "stored"
    report = (out / "report.md").read_text()
    assert "| method | box | mean |" in report and "[100]" in report
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["rows"] == results["rows"] and on_disk["versions"]["sparsedff"]

    layout = Layout(out / "work")
    record = layout.record("box", 0, "sparsedff")
    trial = json.loads(record.read_text())
    assert trial["target"]["position"] == json.loads(layout.record("box", 0, "dff").read_text())["target"]["position"]
    assert (layout.trial_dir("box", 0) / "sparsedff.pose.json").is_file()
    assert (layout.trial_dir("box", 0) / "sparsedff.outcome.json").is_file()
    stamp = record.stat().st_mtime_ns

    # a second run with more trials computes only the new one; the finished trial is kept
    again = G.main_run(out, path, ["sparsedff", "dff"], trials=2, settings=TINY, quiet=True)
    assert record.stat().st_mtime_ns == stamp
    assert {r["trials"] for r in again["rows"]} == {2}
    assert again["config"]["prepared"][0]["fit_s"] == {"sparsedff": None, "dff": None}, "models are reused"
    suite = load_suite(path)
    assert G.run_bench_trial(suite, suite.tasks[0], 0, ["sparsedff", "dff"], TINY, layout) == []

    with pytest.raises(InputError, match="other settings"):
        G.main_run(out, path, ["sparsedff"], trials=1, settings=TINY.model_copy(update={"restarts": 3}), quiet=True)


TOUCH_SUITE = """
suite: tiny-touch
tasks:
  - {name: caress, action: touch, part: head, demo: {object: monkey}, target: {object: monkey_hug}, trials: 1, seed: 4}
"""


def test_a_touch_task_runs_end_to_end_and_is_judged_by_the_part_it_touches(tmp_path):
    path = tmp_path / "suite.yaml"
    path.write_text(TOUCH_SUITE)
    out = tmp_path / "run"
    settings = TINY.model_copy(update={"touch": TouchConfig(press_m=0.02), "videos": True})  # --touch press_m=0.02 --videos
    results = G.main_run(out, path, ["dff"], trials=1, settings=settings, quiet=True, html=True)
    (row,) = results["rows"]
    video = out / "videos" / "caress" / "000-dff.mp4"
    assert video.stat().st_size > 10_000 and video.read_bytes() == Layout(out / "work").video("caress", 0, "dff").read_bytes()
    picture = np.asarray(Image.open(video.with_suffix(".png")).convert("RGB"))
    assert picture.shape == (480, 1280, 3) and picture.std() > 10, "the video's final frame beside it"
    page = (out / "report.html").read_text()
    assert '<a href="videos/caress/000-dff.mp4">video</a>' in page and 'href="videos/caress/000-dff.png"' in page
    assert results["config"]["settings"]["touch"]["press_m"] == 0.02
    assert row["trials"] == 1 and row["median_lift_m"] is None and results["config"]["prepared"][0]["demo"] == "stored"
    layout = Layout(out / "work")
    record = json.loads(layout.record("caress", 0, "dff").read_text())
    assert record["lift_m"] is None and record["touch"]["part"] == "head"
    assert record["success"] == (record["reason"] == "touched")
    outcome = json.loads((layout.trial_dir("caress", 0) / "dff.outcome.json").read_text())
    assert outcome["format"] == "sparsedff-touch-outcome/1" and outcome["part"] == "head"
    assert outcome["config"]["touch"] == settings.touch.model_dump(mode="json")
    # scripts/rejudge_touch.py re-executes the stored pose: the run's protocol gives the recorded reason
    spec = importlib.util.spec_from_file_location("rejudge", Path(__file__).parents[2] / "scripts" / "rejudge_touch.py")
    rejudge = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rejudge)
    tally = rejudge.main([str(out), "--config", "press_m=0.02"])
    assert tally == {("caress", "dff", "press_m=0.02"): {record["reason"]: 1}}
    assert "| caress | dff | " in (out / "report.md").read_text()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"methods": ["sparsedff", "magic"]}, "magic"),
        ({"settings": RunSettings(refine={"temperature": -1})}, "temperature"),
        ({"settings": RunSettings(refine={"colour": "red"})}, "colour"),
        ({"trials": 0}, "--trials"),
        ({"workers": 0}, "--workers"),
        ({"tasks": ["box1_to_teapot"]}, "box1_to_teapot"),
        ({"suite": "nowhere.yaml"}, "nowhere.yaml"),
    ],
)
def test_bad_arguments_are_input_errors_and_write_nothing(tmp_path, kwargs, message):
    args = {"suite": "paper-rigid", "settings": TINY, **kwargs}
    with pytest.raises(InputError) as info:
        G.main_run(tmp_path / "run", quiet=True, **args)
    assert message in str(info.value)
    assert not (tmp_path / "run").exists()


def _square(x: int) -> int:
    if x < 0:
        raise InputError("job", "negative")
    return x * x


def test_worker_processes_return_every_result_and_raise_the_first_error():
    from sparsedff.bench.executor import LocalExecutor

    seen: list[tuple] = []
    LocalExecutor(2).map(_square, [(i,) for i in range(4)], lambda job, r: seen.append((job, r)))
    assert sorted(seen) == [((i,), i * i) for i in range(4)]
    with pytest.raises(InputError, match="negative"):
        LocalExecutor(2).map(_square, [(1,), (-1,)], lambda _job, _r: None)


def test_pose_error_measures_offsets_and_forgives_only_the_symmetry(rng):
    from sparsedff.hand import shadow_hand
    from sparsedff.hand.pose import HandPose
    from sparsedff.sim.demo_store import stored_demo
    from sparsedff.transforms import matrix_to_quat_np

    hand = shadow_hand()
    demo = stored_demo("bowl1", hand)
    same = pose_error(hand, demo, demo)
    assert same == pytest.approx({"wrist_m": 0.0, "wrist_deg": 0.0, "fingertip_m": 0.0}, abs=1e-6)

    shift = rng.normal(size=3)
    shift *= 0.03 / np.linalg.norm(shift)
    moved = HandPose(position=demo.position + shift, quaternion_wxyz=demo.quaternion_wxyz, joints=demo.joints, hand=demo.hand)
    err = pose_error(hand, moved, demo)
    assert err["wrist_m"] == pytest.approx(0.03) and err["fingertip_m"] == pytest.approx(0.03) and err["wrist_deg"] < 1e-6

    theta = np.radians(rng.uniform(40, 320))
    c, s = np.cos(theta), np.sin(theta)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    centre = np.array([0.01, -0.02, 0.0])
    spun = HandPose(position=centre + Rz @ (demo.position - centre), quaternion_wxyz=matrix_to_quat_np(Rz @ demo.rotation),
                    joints=demo.joints, hand=demo.hand)
    err = pose_error(hand, spun, demo, axis=(centre, np.array([0, 0, 1.0])))
    assert err["wrist_m"] > 0.02 and err["wrist_deg"] > 30
    assert err["wrist_m_sym"] < 0.002 and err["wrist_deg_sym"] < 1.0 and err["fingertip_m_sym"] < 0.003


def test_two_workers_share_a_source_without_racing(tmp_path):
    path = tmp_path / "suite.yaml"
    path.write_text("""
suite: shared
tasks:
  - {name: a, demo: {object: box1}, target: {object: box1}, trials: 1, seed: 1}
  - {name: b, demo: {object: box1}, target: {object: box2}, trials: 1, seed: 2}
""")
    results = G.main_run(tmp_path / "run", path, ["dff"], workers=2, settings=TINY, quiet=True)
    assert [r["trials"] for r in results["rows"]] == [1, 1]
    assert len(list((tmp_path / "run" / "work" / "cache" / "scenes").iterdir())) == 3  # one source, two targets


def _children(pid: int) -> list[int]:
    import subprocess

    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def test_a_killed_run_leaves_no_orphans_and_resumes(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    path = tmp_path / "suite.yaml"
    path.write_text(SUITE)
    out = tmp_path / "run"
    args = [sys.executable, "-m", "sparsedff.cli", "bench", "run", "--suite", str(path), "--methods", "dff", "--trials", "2",
            "--workers", "2", "--width", "160", "--height", "120", "--restarts", "2", "--iterations", "4", "--out", str(out),
            "--quiet"]
    proc = subprocess.Popen(args, env={**os.environ, "MUJOCO_GL": "egl"})
    workers: list[int] = []
    deadline = time.time() + 120
    while time.time() < deadline and len(workers) < 2:  # wait until the pool is at work
        time.sleep(0.5)
        workers = [p for p in _children(proc.pid) if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text(errors="ignore")]
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)

    def alive() -> list[int]:
        return [p for p in workers if Path(f"/proc/{p}").exists()
                and "spawn_main" in Path(f"/proc/{p}/cmdline").read_text(errors="ignore")]

    deadline = time.time() + 60  # a worker still starting up notices once its start-up is done
    while alive() and time.time() < deadline:
        time.sleep(0.5)
    assert not alive(), f"orphaned workers {alive()}"
    assert not (out / "results.json").exists()

    assert subprocess.run(args, env={**os.environ, "MUJOCO_GL": "egl"}, timeout=600).returncode == 0
    results = json.loads((out / "results.json").read_text())
    assert results["rows"][0]["trials"] == 2


def test_sensor_faults_reach_the_method_only(tmp_path):
    from sparsedff.bench.perturb import SensorPerturbation

    cache = SceneCache(tmp_path)
    request = SceneRequest(object="box1", width=96, height=72)
    clean = cache.scene(request)
    fault = SensorPerturbation(drop_views=1, extrinsic_m=0.005, extrinsic_deg=1.0)
    damaged = cache.scene(request, perturbation=fault)
    assert damaged.key != clean.key
    a, b = read_scene(clean.scene_dir), read_scene(damaged.scene_dir)
    assert len(b.views) == 3 and len(a.views) == 4
    for v in b.views:
        ref = next(w for w in a.views if w.name == v.name)
        T0, T1 = ref.cam_to_world, v.cam_to_world
        assert np.linalg.norm(T1[:3, 3] - T0[:3, 3]) == pytest.approx(0.005)
        cos = (np.trace(T0[:3, :3].T @ T1[:3, :3]) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) == pytest.approx(1.0, abs=1e-6)
        np.testing.assert_array_equal(v.depth_m, ref.depth_m)
    truth = [json.loads((e.eval_dir / "gt.json").read_text()) for e in (damaged, clean)]
    assert truth[0]["qpos"] == truth[1]["qpos"] and truth[0]["object"] == truth[1]["object"]
    assert cache.scene(request, perturbation=SensorPerturbation()).key == clean.key

    holes = cache.scene(request, perturbation=SensorPerturbation(missing_depth=0.3))
    c = read_scene(holes.scene_dir)
    for v in c.views:
        ref = next(w for w in a.views if w.name == v.name)
        valid, left = ref.depth_m > 0, v.depth_m > 0
        assert not np.any(left & ~valid)
        assert (valid & ~left).sum() == round(0.3 * valid.sum())
        np.testing.assert_array_equal(v.depth_m[left], ref.depth_m[left])
        np.testing.assert_array_equal(v.cam_to_world, ref.cam_to_world)


def test_missing_depth_comes_in_blobs(rng):
    from sparsedff.bench.perturb import MISSING_BLOB_PX, missing_depth_mask

    valid = rng.random((120, 160)) < 0.9
    mask = missing_depth_mask(valid, 0.25, rng)
    assert mask.sum() == round(0.25 * valid.sum()) and not np.any(mask & ~valid)
    # blobs: a missing pixel's valid neighbours are mostly missing too (independent dropout: 25 %)
    right = mask[:, :-1] & valid[:, 1:]
    assert (mask[:, 1:] & right).sum() / right.sum() > 0.8
    assert missing_depth_mask(valid, 0.0, rng).sum() == 0
    again = missing_depth_mask(valid, 0.25, np.random.default_rng(5)), missing_depth_mask(valid, 0.25, np.random.default_rng(5))
    assert np.array_equal(*again) and MISSING_BLOB_PX > 1


def test_a_task_that_cannot_be_prepared_is_recorded_and_the_run_goes_on(tmp_path, capsys):
    from sparsedff.cli import main
    from sparsedff.hand.hands import load_hand
    from sparsedff.sim.demo_store import stored_demo

    stored_demo("box1", load_hand("panda-gripper")).write(tmp_path / "gripper_demo.json")  # a demo of another hand
    path = tmp_path / "suite.yaml"
    path.write_text("""
suite: one-bad
tasks:
  - {name: good, demo: {object: box1}, target: {object: box1}, trials: 1, seed: 1}
  - {name: bad, demo: {object: box1, pose: gripper_demo.json}, target: {object: box1}, trials: 2, seed: 2}
""")
    results = G.main_run(tmp_path / "run", path, ["dff"], settings=TINY, quiet=True)
    assert list(results["failed_tasks"]) == ["bad"] and "pose is for hand 'panda-gripper'" in results["failed_tasks"]["bad"]
    rows = {r["task"]: r for r in results["rows"]}
    assert rows["good"]["trials"] == 1 and "error" not in rows["good"]
    assert rows["bad"]["trials"] == 0 and rows["bad"]["error"] == results["failed_tasks"]["bad"]
    report = (tmp_path / "run" / "report.md").read_text()
    assert "## Tasks that could not be prepared" in report and "- `bad`: " in report
    code = main(["bench", "run", "--suite", str(path), "--methods", "dff", "--width", "160", "--height", "120",
                 "--fit-iterations", "20", "--restarts", "2", "--iterations", "4", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 1 and "sparsedff: 1 task(s) could not be prepared: bad (reasons in" in err


def test_a_source_scene_is_searched_for_a_demo_once(tmp_path, monkeypatch):
    """Two tasks with the same source scene (box1 turned away from its stored demo's scene),
    part and seed: one search, the same demo for both; a task with another seed searches anew.
    A resumed run searches nothing."""
    import sparsedff.sim.demo_search as search
    from sparsedff.hand.hands import load_hand
    from sparsedff.sim.demo_store import stored_demo

    calls: list[int] = []

    def fake_search(gt, seed=0, hand=None, **_):
        calls.append(seed)
        return stored_demo("box1", hand or load_hand())

    monkeypatch.setattr(search, "synthesize_demo", fake_search)
    path = tmp_path / "suite.yaml"
    path.write_text("""
suite: shared-source
tasks:
  - {name: a, demo: {object: box1, yaw_deg: 30}, target: {object: box1}, trials: 1}
  - {name: b, demo: {object: box1, yaw_deg: 30}, target: {object: box2}, trials: 1}
  - {name: c, demo: {object: box1, yaw_deg: 30}, target: {object: box2}, trials: 1, seed: 4}
""")
    results = G.main_run(tmp_path / "run", path, ["dff"], settings=TINY, quiet=True)
    assert sorted(calls) == [0, 4]
    assert {r["task"]: r["demo"] for r in results["config"]["prepared"]} == {"a": "searched", "b": "searched", "c": "searched"}
    layout = Layout(tmp_path / "run" / "work")
    assert layout.demo("a").read_bytes() == layout.demo("b").read_bytes()
    G.main_run(tmp_path / "run", path, ["dff"], settings=TINY, quiet=True)
    assert sorted(calls) == [0, 4]
