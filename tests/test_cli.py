"""The command line: commands run end to end, and bad input gives one line and exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sparsedff.cli import main


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    code = main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_sim_scene_then_fuse(tmp_path, capsys):
    code, out, err = run_cli(
        ["sim", "scene", "--object", "box1", "--out", str(tmp_path / "s"), "--width", "160", "--height", "120", "--yaw", "30"],
        capsys,
    )
    assert code == 0, err
    assert "wrote" in out and (tmp_path / "s" / "scene.json").is_file() and (tmp_path / "s" / "gt.json").is_file()
    code, out, err = run_cli(["scene", "fuse", str(tmp_path / "s"), "--out", str(tmp_path / "c.ply")], capsys)
    assert code == 0, err
    cloud = trimesh.load(tmp_path / "c.ply")
    assert len(cloud.vertices) > 500
    assert np.median(cloud.vertices[:, 2]) > 0.01, "the table was removed"


#: ``transfer`` with its required options (none of the paths exists).
_TRANSFER = ["transfer", "--model", "{tmp}/m", "--scene", "{tmp}/x", "--out", "{tmp}/s"]


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["sim", "scene", "--object", "teapot", "--out", "{tmp}/s"], "teapot"),
        (["sim", "scene", "--object", "{tmp}/missing.obj", "--out", "{tmp}/s"], "missing.obj"),
        (["sim", "scene", "--object", "box1", "--scale", "-1", "--out", "{tmp}/s"], "--scale"),
        (["sim", "scene", "--object", "box1", "--quaternion", "0", "0", "0", "0", "--out", "{tmp}/s"], "--quaternion"),
        (["sim", "scene", "--object", "box1", "--out", "{tmp}/nodir/sub/s", "--clutter", "-2"], "--clutter"),
        (["sim", "scene", "--object", "box1", "--mass", "0.4", "--out", "{tmp}/s"], "--mass"),
        (["sim", "scene", "--object", "{tmp}/a.obj", "--mass", "0.4", "--density", "300", "--out", "{tmp}/s"], "--mass"),
        (["sim", "scene", "--object", "{tmp}/a.obj", "--mass", "-1", "--out", "{tmp}/s"], "--mass"),
        (["sim", "scene", "--object", "{tmp}/a.obj", "--density", "0", "--out", "{tmp}/s"], "--density"),
        (["sim", "demo", "--scene", "{tmp}/x", "--out", "{tmp}/d.json", "--workers", "0"], "--workers"),
        (["scene", "fuse", "{tmp}/nothing", "--out", "{tmp}/c.ply"], "nothing"),
        (["sim", "scene", "--out", "{tmp}/s"], "--object"),
        (["bogus-command"], "bogus-command"),
        (["bench", "run", "--suite", "{tmp}/none.yaml", "--out", "{tmp}/s"], "none.yaml"),
        (["bench", "run", "--methods", "sparsedff,oracle", "--out", "{tmp}/s"], "oracle"),
        (["bench", "run", "--trials", "0", "--out", "{tmp}/s"], "--trials"),
        (["bench", "corr", "--tasks", "box9", "--out", "{tmp}/s"], "box9"),
        (["bench", "corr", "--refine", "temperature", "--out", "{tmp}/s"], "--refine"),
        (["bench", "corr", "--noise", "loud", "--out", "{tmp}/s"], "--noise"),
        # ranges: checked by each command's settings model, named by the flag (issue 15)
        (["fit", "--scene", "{tmp}/x", "--demo", "{tmp}/d.json", "--out", "{tmp}/s", "--iterations", "0"], "--iterations"),
        ([*_TRANSFER, "--restarts", "0"], "--restarts"),
        ([*_TRANSFER, "--threads", "0"], "--threads"),
        ([*_TRANSFER, "--joint-prior-weight", "-1"], "--joint-prior-weight"),
        (["demo", "--trial", "-1", "--out", "{tmp}/s"], "--trial"),
        (["demo", "--method", "magic", "--out", "{tmp}/s"], "unknown method 'magic'; valid: sparsedff"),
        (["fit", "--scene", "{tmp}/x", "--demo", "{tmp}/d.json", "--out", "{tmp}/s", "--method", "Magic"],
         "--method: unknown method 'Magic'; valid: sparsedff"),
        (["bench", "corr", "--width", "8", "--out", "{tmp}/s"], "--width"),
        (["bench", "corr", "--poses", "0", "--out", "{tmp}/s"], "--poses"),
        (["bench", "run", "--drop-views", "-1", "--out", "{tmp}/s"], "--drop-views"),
        (["bench", "run", "--seed-offset", "-1", "--out", "{tmp}/s"], "--seed-offset"),
        (["bench", "run", "--touch", "press_m=-1", "--out", "{tmp}/s"], "--touch"),
        (["bench", "run", "--contact-weight", "0", "--out", "{tmp}/s"], "--contact-weight"),
        ([*_TRANSFER, "--contact-weight", "-2"], "--contact-weight"),
        (["bench", "run", "--inside-weight", "-1", "--out", "{tmp}/s"], "--inside-weight"),
        ([*_TRANSFER, "--inside-weight", "-0.5"], "--inside-weight"),
        (["bench", "run", "--touch", "reach=1", "--out", "{tmp}/s"], "--touch"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, args, names):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    code, out, err = run_cli(args, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sparsedff: error: "), err
    assert names in lines[0]
    assert not (tmp_path / "s").exists() and not (tmp_path / "c.ply").exists()


def test_console_script_exit_code(tmp_path):
    exe = Path(sys.executable).parent / "sparsedff"
    proc = subprocess.run([str(exe), "sim", "scene", "--object", "teapot", "--out", str(tmp_path / "s")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    proc = subprocess.run([str(exe), "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "sim" in proc.stdout


def test_gt_json_is_not_part_of_the_scene(tmp_path, capsys):
    code, _, err = run_cli(["sim", "scene", "--object", "mug", "--out", str(tmp_path / "s"), "--width", "64", "--height", "48", "--quiet"], capsys)
    assert code == 0, err
    scene_json = (tmp_path / "s" / "scene.json").read_text()
    assert "gt" not in json.loads(scene_json) and "part" not in scene_json


def test_import_reference_round_trip_from_a_rendered_scene(tmp_path, capsys):
    """Write a rendered scene in the paper's capture layout and import it back through the CLI."""
    from capture_synth import write_capture

    from sparsedff.scene.io import read_scene

    code, _, err = run_cli(
        ["sim", "scene", "--object", "drill", "--out", str(tmp_path / "s"), "--width", "160", "--height", "120", "--quiet"], capsys
    )
    assert code == 0, err
    scene = read_scene(tmp_path / "s")
    write_capture(scene, tmp_path)

    code, out, err = run_cli(
        ["scene", "import-reference", str(tmp_path / "capture"), "--calibration", str(tmp_path / "calib.json"),
         "--table-pose", str(tmp_path / "table.yaml"), "--out", str(tmp_path / "imported")],
        capsys,
    )
    assert code == 0, err
    imported = read_scene(tmp_path / "imported")
    assert len(imported.views) == 4
    for a, b in zip(scene.views, imported.views, strict=True):
        np.testing.assert_array_equal(a.color, b.color)
        np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-9)
        np.testing.assert_allclose(a.K, b.K, atol=1e-12)
        np.testing.assert_allclose(a.cam_to_world, b.cam_to_world, atol=1e-9)


def test_sim_grasp_reports_a_far_hand_as_a_failure(tmp_path, capsys):
    from sparsedff.hand import shadow_hand
    from sparsedff.hand.pose import HandPose

    code, _, err = run_cli(["sim", "scene", "--object", "box1", "--out", str(tmp_path / "s"), "--width", "64", "--height", "48", "--quiet"], capsys)
    assert code == 0, err
    hand = shadow_hand()
    HandPose.from_arrays(hand, [0.0, -0.4, 0.3], np.eye(3), hand.default_q()).write(tmp_path / "far.json")
    code, out, err = run_cli(["sim", "grasp", "--scene", str(tmp_path / "s"), "--pose", str(tmp_path / "far.json"), "--out", str(tmp_path / "o.json")], capsys)
    assert code == 0, err
    outcome = json.loads((tmp_path / "o.json").read_text())
    assert outcome["success"] is False and outcome["lift_m"] < 0.01 and "failure" in out


def test_sim_touch_judges_the_stored_touch_and_refuses_an_unknown_part(tmp_path, capsys):
    from sparsedff.sim.demo_store import demo_path

    code, _, err = run_cli(["sim", "scene", "--object", "monkey", "--articulation", "0", "--out", str(tmp_path / "s"),
                            "--width", "64", "--height", "48", "--quiet"], capsys)
    assert code == 0, err
    pose = demo_path("monkey", "rear")
    code, out, err = run_cli(["sim", "touch", "--scene", str(tmp_path / "s"), "--pose", str(pose), "--part", "rear",
                              "--out", str(tmp_path / "o.json")], capsys)
    assert code == 0, err
    assert out.startswith("success: touched; palm and ") and json.loads((tmp_path / "o.json").read_text())["success"]
    code, out, err = run_cli(["sim", "touch", "--scene", str(tmp_path / "s"), "--pose", str(pose), "--part", "tail"], capsys)
    assert code == 2 and err.count("\n") == 1 and "no body part 'tail'" in err
