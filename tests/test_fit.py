"""End to end: render a source and a target scene, fit a model, save/load it, find correspondences."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sparsedff.cli import main
from sparsedff.hand import shadow_hand
from sparsedff.hand.pose import HandPose
from sparsedff.model import load_model
from sparsedff.methods import method_of
from sparsedff.sim.tabletop import SceneRequest, render_scene

ITERATIONS = "150"


def side_grasp_demo(path: Path) -> None:
    """A plausible demo: the palm 9 cm in front of box1's −y face, facing it, fingers up.

    Palm frame (docs/hand.md): +z along the fingers, −y the palm normal, +x the thumb side.
    """
    hand = shadow_hand()
    x, y, z = [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]
    R = np.array([x, y, z]).T  # columns: palm axes in the world
    HandPose.from_arrays(hand, [0.0, -0.09, 0.08], R, hand.default_q()).write(path)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fit")
    render_scene(SceneRequest(object="box1", yaw_deg=0.0, width=320, height=240), root / "src")
    render_scene(SceneRequest(object="box1", yaw_deg=90.0, position=(0.04, -0.03, 0.0), width=320, height=240, seed=1), root / "tgt")
    side_grasp_demo(root / "demo.json")
    return root


@pytest.fixture(scope="module")
def model_dir(scenes) -> Path:
    out = scenes / "model"
    code = main(["fit", "--scene", str(scenes / "src"), "--demo", str(scenes / "demo.json"), "--out", str(out), "--iterations", ITERATIONS, "--quiet"])
    assert code == 0
    return out


def test_fit_writes_the_model_directory(model_dir):
    assert (model_dir / "config.json").is_file()
    assert (model_dir / "refine.safetensors").is_file()
    assert (model_dir / "source" / "cloud.safetensors").is_file()
    assert (model_dir / "demo.json").is_file()
    meta = json.loads((model_dir / "config.json").read_text())
    assert meta["format"] == "sparsedff-model/1" and meta["config"]["backbone"]
    model = load_model(model_dir)
    n = len(model.source.points)
    assert n > 500 and model.source.features.shape == (n, meta["refined_dim"])
    assert model.delta is not None and model.delta > 0
    np.testing.assert_allclose(np.linalg.norm(model.source.features, axis=1), 1.0, atol=1e-4)


def test_corr_follows_the_rigid_motion_without_ground_truth(scenes, model_dir, tmp_path):
    """Correspondence on a target whose gt.json was removed (the method never reads it)."""
    from sparsedff.sim.groundtruth import load_ground_truth

    src_gt, tgt_gt = load_ground_truth(scenes / "src"), load_ground_truth(scenes / "tgt")
    blind = tmp_path / "tgt"
    shutil.copytree(scenes / "tgt", blind)
    (blind / "gt.json").unlink()
    shutil.rmtree(blind / "gt")

    model = load_model(model_dir)
    rng = np.random.default_rng(0)
    queries = model.source.points[rng.choice(len(model.source.points), 300, replace=False)]
    np.save(tmp_path / "q.npy", queries)
    code = main(["corr", "--model", str(model_dir), "--scene", str(blind), "--points", str(tmp_path / "q.npy"), "--out", str(tmp_path / "m.npy"), "--quiet"])
    assert code == 0
    matched = np.load(tmp_path / "m.npy", allow_pickle=False)
    motion = tgt_gt.world_from_object @ np.linalg.inv(src_gt.world_from_object)
    truth = queries @ motion[:3, :3].T + motion[:3, 3]
    err = np.linalg.norm(matched - truth, axis=1)
    assert np.median(err) < 0.03, f"median correspondence error {100 * np.median(err):.1f} cm"


@pytest.mark.parametrize("flags", [["--no-refine", "--no-prune"], ["--method", "dff"], ["--method", "no-refine", "--no-prune"]])
def test_no_refine_no_prune_is_the_naive_field(scenes, tmp_path, flags):
    out = tmp_path / "naive"
    code = main(["fit", "--scene", str(scenes / "src"), "--demo", str(scenes / "demo.json"), "--out", str(out), *flags, "--quiet"])
    assert code == 0
    model = load_model(out)
    assert model.refiner is None and model.delta is None and not (out / "refine.safetensors").exists()
    assert model.source.features.shape[1] == model.feature_dim
    assert not model.config.prune.enabled and method_of(model.config) == "dff"


def test_fit_refuses_an_unknown_or_benchmark_only_method(scenes, tmp_path, capsys):
    for name in ("unidexgrasp", "oracle-pose"):
        code = main(["fit", "--scene", str(scenes / "src"), "--demo", str(scenes / "demo.json"), "--out", str(tmp_path / name), "--method", name])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and err[0].startswith(f"sparsedff: error: --method: unknown method '{name}'")
        assert not (tmp_path / name).exists()


@pytest.mark.parametrize("damage", ["config", "weights", "cloud", "demo"])
def test_damaged_model_is_refused_with_one_line(model_dir, tmp_path, capsys, damage, scenes):
    broken = tmp_path / "m"
    shutil.copytree(model_dir, broken)
    target = {"config": "config.json", "weights": "refine.safetensors", "cloud": "source/cloud.safetensors", "demo": "demo.json"}[damage]
    data = (broken / target).read_bytes()
    (broken / target).write_bytes(data[: len(data) // 2])
    np.save(tmp_path / "q.npy", np.zeros((2, 3)))
    code = main(["corr", "--model", str(broken), "--scene", str(scenes / "tgt"), "--points", str(tmp_path / "q.npy"), "--out", str(tmp_path / "o.npy")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and target.split("/")[-1] in err[0]
    assert not (tmp_path / "o.npy").exists()


def test_align_views_is_part_of_the_model(scenes, tmp_path):
    out = tmp_path / "aligned"
    assert main(["fit", "--scene", str(scenes / "src"), "--demo", str(scenes / "demo.json"), "--out", str(out),
                 "--iterations", "20", "--align-views", "--quiet"]) == 0
    model = load_model(out)
    assert model.config.cloud.align_views and json.loads((out / "config.json").read_text())["config"]["cloud"]["align_views"]
    assert len(model.source.points) > 500


def _files(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupted_fit_keeps_the_previous_model(scenes, model_dir, tmp_path, sig):
    """A real signal while φ trains: exit 130/143 with one line, the previous model unchanged
    to the byte, nothing else left in the output's directory."""
    out = tmp_path / "model"
    shutil.copytree(model_dir, out)
    before = _files(out)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sparsedff.cli", "fit", "--scene", str(scenes / "src"), "--demo", str(scenes / "demo.json"),
         "--out", str(out), "--iterations", "1000000", "--seed", "3", "--quiet"],
        stderr=subprocess.PIPE, text=True, env={**os.environ, "MUJOCO_GL": "egl"})
    deadline = time.time() + 120
    while proc.poll() is None and _cpu_s(proc.pid) < 10 and time.time() < deadline:  # imports, features, then training
        time.sleep(0.2)
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
    proc.send_signal(sig)
    code = proc.wait(timeout=60)
    err = (proc.stderr.read() if proc.stderr else "").strip().splitlines()
    assert code == (130 if sig == signal.SIGINT else 143)
    assert len(err) == 1 and err[0] == f"sparsedff: error: {'interrupted' if sig == signal.SIGINT else 'terminated'}"
    assert _files(out) == before
    load_model(out)
    assert [p.name for p in tmp_path.iterdir()] == ["model"]


def test_sigterm_while_the_model_is_written_keeps_the_previous_model(scenes, model_dir, tmp_path):
    """SIGTERM delivered for real in the middle of writing the new model (right after its
    weights are written): the partial directory is removed, the previous model stays."""
    out = tmp_path / "model"
    shutil.copytree(model_dir, out)
    before = _files(out)
    script = (
        "import os, signal, sys\n"
        "import sparsedff.model as model\n"
        "write = model.save_refiner\n"
        "def write_then_terminate(*args, **kwargs):\n"
        "    write(*args, **kwargs)\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "model.save_refiner = write_then_terminate\n"
        "from sparsedff.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script, "fit", "--scene", str(scenes / "src"), "--demo", str(scenes / "demo.json"),
         "--out", str(out), "--iterations", ITERATIONS, "--seed", "3", "--quiet"],
        capture_output=True, text=True, timeout=300, env={**os.environ, "MUJOCO_GL": "egl"})
    assert proc.returncode == 143 and proc.stderr.strip() == "sparsedff: error: terminated"
    assert _files(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["model"]


def test_fit_refuses_a_bad_demo(scenes, tmp_path, capsys):
    pose = json.loads((scenes / "demo.json").read_text())
    pose["joints"]["FFJ9"] = 0.0
    (tmp_path / "bad.json").write_text(json.dumps(pose))
    code = main(["fit", "--scene", str(scenes / "src"), "--demo", str(tmp_path / "bad.json"), "--out", str(tmp_path / "m"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "bad.json" in err and "FFJ9" in err
    assert not (tmp_path / "m").exists()


def test_transfer_follows_the_rigid_motion(scenes, model_dir, tmp_path, capsys):
    """The demo grasp, transferred to the box moved and turned by 90°, lands where the motion puts
    it; the target scene has no gt.json (the method never reads it)."""
    from scipy.spatial.transform import Rotation

    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.groundtruth import load_ground_truth

    blind = tmp_path / "tgt"
    shutil.copytree(scenes / "tgt", blind, ignore=shutil.ignore_patterns("gt.json", "gt"))
    out = tmp_path / "result.json"
    code = main(["transfer", "--model", str(model_dir), "--scene", str(blind), "--out", str(out),
                 "--restarts", "8", "--iterations", "120", "--quiet"])
    assert code == 0, capsys.readouterr().err
    result, _ = read_pose(out, shadow_hand())
    demo, _ = read_pose(scenes / "demo.json")
    motion = load_ground_truth(scenes / "tgt").world_from_object @ np.linalg.inv(load_ground_truth(scenes / "src").world_from_object)
    expected_pos = motion[:3, :3] @ demo.position + motion[:3, 3]
    expected_rot = Rotation.from_matrix(motion[:3, :3]) * Rotation.from_quat(demo.quaternion_wxyz, scalar_first=True)
    got_rot = Rotation.from_quat(result.quaternion_wxyz, scalar_first=True)
    assert np.linalg.norm(result.position - expected_pos) < 0.02
    assert np.rad2deg((got_rot.inv() * expected_rot).magnitude()) < 15.0
    raw = json.loads(out.read_text())
    assert set(raw["energy"]) >= {"total", "feature", "penetration", "self_penetration", "joint_limits"}
    assert len(raw["restarts"]) == 8 and raw["iterations"] == 120
    assert raw["inputs"]["model"] == str(model_dir) and "optimize" in raw["timing_s"]


def test_device_cpu_is_the_default_path_bit_for_bit(scenes, model_dir, tmp_path):
    """Where torch sees no GPU, ``--device auto`` (the default) is ``--device cpu``, and both are
    the library's ``device="cpu"``: the same pose, energies and restart totals to the last bit,
    on one optimiser thread, on two, or on the count chosen by timing (the exact float64
    evaluations run on one thread: on two their sums rounded otherwise, by about 1e-16)."""
    import torch

    if torch.cuda.is_available():
        pytest.skip("auto is CUDA here")
    results = []
    for name, extra in (("default", []), ("cpu", ["--device", "cpu"]), ("one", ["--threads", "1"]), ("two", ["--threads", "2"])):
        out = tmp_path / f"{name}.json"
        assert main(["transfer", "--model", str(model_dir), "--scene", str(scenes / "tgt"), "--out", str(out),
                     "--restarts", "4", "--iterations", "60", "--quiet", *extra]) == 0
        raw = json.loads(out.read_text())
        assert raw["config"]["device"] == "cpu"
        results.append((raw["wrist"], raw["joints"], raw["energy"], raw["restarts"]))
    assert all(r == results[0] for r in results[1:])


def test_the_inside_term_reads_the_model_clouds_normals(scenes, model_dir, tmp_path, capsys):
    """``--inside-weight`` adds ``inside`` to the energy; a model whose cloud has no normals (one
    fitted before the term) is one error naming the option, and nothing is written."""
    assert json.loads((model_dir / "config.json").read_text())["config"]["cloud"]["normals_radius_m"] == 0.015
    out = tmp_path / "inside.json"
    args = ["--scene", str(scenes / "tgt"), "--restarts", "2", "--iterations", "10", "--quiet", "--inside-weight", "0.1"]
    assert main(["transfer", "--model", str(model_dir), "--out", str(out), *args]) == 0, capsys.readouterr().err
    assert "inside" in json.loads(out.read_text())["energy"]
    old = tmp_path / "old-model"
    shutil.copytree(model_dir, old)
    raw = json.loads((old / "config.json").read_text())
    raw["config"]["cloud"]["normals_radius_m"] = None
    (old / "config.json").write_text(json.dumps(raw))
    capsys.readouterr()
    assert main(["transfer", "--model", str(old), "--out", str(tmp_path / "no.json"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sparsedff: error: --inside-weight: the target cloud has no normals"), err
    assert not (tmp_path / "no.json").exists()
