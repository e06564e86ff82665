"""Every file that enters through the command line: one line on stderr naming the file, exit
code 2, and no output created or changed (issue 8). A table of cases over the commands, each
built by damaging a copy of a valid input."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from sparsedff.cli import main
from sparsedff.sim.demo_store import demo_path

W, H = 96, 72


@dataclass(frozen=True)
class Inputs:
    """Valid inputs, shared read-only by the cases (each case copies what it damages)."""

    scene: Path
    model: Path
    demo: Path


@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> Inputs:
    root = tmp_path_factory.mktemp("valid")
    assert main(["sim", "scene", "--object", "box1", "--out", str(root / "scene"), "--width", str(W), "--height", str(H),
                 "--quiet"]) == 0
    demo = root / "demo.json"
    shutil.copy(demo_path("box1"), demo)
    assert main(["fit", "--scene", str(root / "scene"), "--demo", str(demo), "--out", str(root / "model"),
                 "--iterations", "5", "--quiet"]) == 0
    return Inputs(root / "scene", root / "model", demo)


def _copy_scene(valid: Inputs, tmp: Path) -> Path:
    dst = tmp / "scene"
    shutil.copytree(valid.scene, dst)
    return dst


def _edit_json(path: Path, edit: Callable[[dict], object]) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _view(key: str, value: object) -> Callable[[dict], None]:
    def edit(d: dict) -> None:
        d["views"][0][key] = value
    return edit


def _png(path: Path, array: np.ndarray) -> None:
    import imageio.v3 as iio

    iio.imwrite(path, array)


def _fit(scene: Path, demo: Path, tmp: Path) -> list[str]:
    return ["fit", "--scene", str(scene), "--demo", str(demo), "--out", str(tmp / "out"), "--iterations", "5"]


def _transfer(model: Path, scene: Path, tmp: Path) -> list[str]:
    return ["transfer", "--model", str(model), "--scene", str(scene), "--out", str(tmp / "out"), "--restarts", "1",
            "--iterations", "1"]


# Each case: (valid inputs, tmp dir) -> (argv, text the message must contain, path that must not exist)
Case = Callable[[Inputs, Path], tuple[list[str], str, Path]]
CASES: dict[str, Case] = {}


def case(name: str) -> Callable[[Case], Case]:
    def register(fn: Case) -> Case:
        CASES[name] = fn
        return fn
    return register


# --------------------------------------------------------------------------------- scenes


def _scene_case(edit: Callable[[Path], None], needle: str) -> Case:
    def build(v: Inputs, tmp: Path) -> tuple[list[str], str, Path]:
        scene = _copy_scene(v, tmp)
        edit(scene)
        return _fit(scene, v.demo, tmp), needle, tmp / "out"
    return build


CASES["scene: no scene.json"] = _scene_case(lambda s: (s / "scene.json").unlink(), "scene.json")
CASES["scene: malformed JSON"] = _scene_case(lambda s: (s / "scene.json").write_text("{views: ["), "scene.json")
CASES["scene: unknown format"] = _scene_case(
    lambda s: _edit_json(s / "scene.json", lambda d: d.update(format="sparsedff-scene/9")), "scene.json")
CASES["scene: missing colour image"] = _scene_case(lambda s: (s / "cam0" / "color.png").unlink(), "color.png")
CASES["scene: colour/depth size mismatch"] = _scene_case(
    lambda s: _png(s / "cam0" / "color.png", np.zeros((H // 2, W // 2, 3), np.uint8)), "cam0")
CASES["scene: 8-bit depth"] = _scene_case(lambda s: _png(s / "cam0" / "depth.png", np.full((H, W), 9, np.uint8)), "depth.png")
CASES["scene: K not 3x3"] = _scene_case(lambda s: _edit_json(s / "scene.json", _view("K", [[1, 0], [0, 1]])), "scene.json")
CASES["scene: non-positive focal length"] = _scene_case(
    lambda s: _edit_json(s / "scene.json", _view("K", [[-100, 0, 40], [0, 100, 30], [0, 0, 1]])), "scene.json")
CASES["scene: non-rigid cam_to_world"] = _scene_case(
    lambda s: _edit_json(s / "scene.json", _view("cam_to_world", [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])),
    "scene.json")
CASES["scene: NaN in K"] = _scene_case(
    lambda s: (s / "scene.json").write_text((s / "scene.json").read_text().replace("1.0\n", "NaN\n", 1)), "scene.json")
CASES["scene: path escaping the directory"] = _scene_case(
    lambda s: _edit_json(s / "scene.json", _view("color", "../../etc/passwd")), "scene.json")
CASES["scene: absolute image path"] = _scene_case(
    lambda s: _edit_json(s / "scene.json", _view("depth", "/etc/hostname")), "scene.json")


def _zero_depth(scene: Path) -> None:
    for view in json.loads((scene / "scene.json").read_text())["views"]:
        _png(scene / view["depth"], np.zeros((H, W), np.uint16))


CASES["scene: all-zero depth"] = _scene_case(_zero_depth, "scene")


@case("scene: views with no overlap")
def _no_overlap(v: Inputs, tmp: Path):
    scene = _copy_scene(v, tmp)

    def one_view(d: dict) -> None:
        d["views"] = d["views"][:1]
    _edit_json(scene / "scene.json", one_view)
    return _fit(scene, v.demo, tmp), "overlap", tmp / "out"


# ---------------------------------------------------------------------------------- poses


def _pose_case(edit: Callable[[dict], None], needle: str) -> Case:
    def build(v: Inputs, tmp: Path) -> tuple[list[str], str, Path]:
        demo = tmp / "demo.json"
        shutil.copy(v.demo, demo)
        _edit_json(demo, edit)
        return _fit(v.scene, demo, tmp), needle, tmp / "out"
    return build


CASES["pose: unknown joint"] = _pose_case(lambda d: d["joints"].update(XXJ9=0.1), "XXJ9")
CASES["pose: missing joint"] = _pose_case(lambda d: d["joints"].pop("FFJ3"), "FFJ3")
CASES["pose: non-finite joint"] = _pose_case(lambda d: d["joints"].update(FFJ3="nan"), "FFJ3")
CASES["pose: zero quaternion"] = _pose_case(lambda d: d["wrist"].update(quaternion_wxyz=[0, 0, 0, 0]), "quaternion")
CASES["pose: joint out of limits"] = _pose_case(lambda d: d["joints"].update(FFJ3=2.5), "FFJ3")
CASES["pose: not JSON"] = _pose_case(lambda d: d.clear(), "demo.json")


@case("pose: truncated file")
def _truncated_pose(v: Inputs, tmp: Path):
    demo = tmp / "demo.json"
    demo.write_text(v.demo.read_text()[:40])
    return _fit(v.scene, demo, tmp), "demo.json", tmp / "out"


# --------------------------------------------------------------------------------- models


def _model_case(edit: Callable[[Path], None], needle: str) -> Case:
    def build(v: Inputs, tmp: Path) -> tuple[list[str], str, Path]:
        model = tmp / "model"
        shutil.copytree(v.model, model)
        edit(model)
        return _transfer(model, v.scene, tmp), needle, tmp / "out"
    return build


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _flip_bytes(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[:8] = b"\xff" * 8  # the safetensors header length
    path.write_bytes(bytes(data))


CASES["model: missing directory"] = _model_case(lambda m: shutil.rmtree(m), "model")
CASES["model: truncated refine.safetensors"] = _model_case(lambda m: _truncate(m / "refine.safetensors"), "refine.safetensors")
CASES["model: corrupted refine.safetensors"] = _model_case(lambda m: _flip_bytes(m / "refine.safetensors"), "refine.safetensors")
CASES["model: malformed config.json"] = _model_case(lambda m: (m / "config.json").write_text("{"), "config.json")
CASES["model: unknown format"] = _model_case(
    lambda m: _edit_json(m / "config.json", lambda d: d.update(format="sparsedff-model/7")), "config.json")
CASES["model: unknown backbone"] = _model_case(
    lambda m: _edit_json(m / "config.json", lambda d: d["config"].update(backbone="resnet-9000")), "config.json")
CASES["model: feature dimension mismatch"] = _model_case(
    lambda m: _edit_json(m / "config.json", lambda d: d.update(feature_dim=d["feature_dim"] + 1)), "model")


# ---------------------------------------------------------------------- meshes and points


@case("mesh: unreadable file")
def _bad_mesh(v: Inputs, tmp: Path):
    mesh = tmp / "junk.stl"
    mesh.write_bytes(b"\x00\x01garbage" * 3)
    return ["sim", "scene", "--object", str(mesh), "--out", str(tmp / "out"), "--width", "64", "--height", "48"], "junk.stl", tmp / "out"


@case("mesh: empty file")
def _empty_mesh(v: Inputs, tmp: Path):
    mesh = tmp / "empty.obj"
    mesh.write_text("# nothing\n")
    return ["sim", "scene", "--object", str(mesh), "--out", str(tmp / "out"), "--width", "64", "--height", "48"], "empty.obj", tmp / "out"


@case("points: pickled object array")
def _pickled_points(v: Inputs, tmp: Path):
    pts = tmp / "pts.npy"
    np.save(pts, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
    return ["corr", "--model", str(v.model), "--scene", str(v.scene), "--points", str(pts), "--out", str(tmp / "out.npy")], \
        "pts.npy", tmp / "out.npy"


@case("points: wrong shape")
def _bad_points(v: Inputs, tmp: Path):
    pts = tmp / "pts.npy"
    np.save(pts, np.zeros((5, 2)))
    return ["corr", "--model", str(v.model), "--scene", str(v.scene), "--points", str(pts), "--out", str(tmp / "out.npy")], \
        "pts.npy", tmp / "out.npy"


# ----------------------------------------------------------------------------------- suites


def _suite_case(text: str, needle: str) -> Case:
    def build(v: Inputs, tmp: Path) -> tuple[list[str], str, Path]:
        suite = tmp / "suite.yaml"
        suite.write_text(text)
        return ["bench", "run", "--suite", str(suite), "--out", str(tmp / "out")], needle, tmp / "out"
    return build


CASES["suite: unknown object"] = _suite_case(
    "suite: s\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: unicorn}}\n", "unicorn")
CASES["suite: non-positive trials"] = _suite_case(
    "suite: s\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: box1}, trials: -1}\n", "trials")
CASES["suite: malformed YAML"] = _suite_case("suite: [s\n", "suite.yaml")


@case("suite: unreadable target mesh")
def _suite_bad_mesh(v: Inputs, tmp: Path):
    (tmp / "junk.obj").write_text("v 0 0\nf 1 2 9\n")
    suite = tmp / "suite.yaml"
    suite.write_text("suite: s\ntasks:\n  - {name: a, demo: {object: box1}, target: {object: junk.obj}, trials: 1}\n")
    return ["bench", "run", "--suite", str(suite), "--out", str(tmp / "out"), "--width", "64", "--height", "48"], \
        "junk.obj", tmp / "out"


@case("bench: missing-depth fraction of 1")
def _all_depth_missing(v: Inputs, tmp: Path):
    return ["bench", "run", "--suite", "paper-rigid", "--missing-depth-fraction", "1", "--out", str(tmp / "out")], \
        "--missing-depth-fraction", tmp / "out"


# ---------------------------------------------------------------------------------- outputs


@case("output: path under a regular file")
def _unwritable(v: Inputs, tmp: Path):
    blocker = tmp / "file"
    blocker.write_text("x")
    return ["sim", "scene", "--object", "box1", "--out", str(blocker / "scene"), "--width", "32", "--height", "24"], \
        "file", blocker / "scene"


@case("reference import: capture without cameras")
def _empty_capture(v: Inputs, tmp: Path):
    (tmp / "capture").mkdir()
    (tmp / "calib.json").write_text("{}")
    (tmp / "table.yaml").write_text("world_to_cam0: []\n")
    return ["scene", "import-reference", str(tmp / "capture"), "--calibration", str(tmp / "calib.json"), "--table-pose",
            str(tmp / "table.yaml"), "--out", str(tmp / "out")], "capture", tmp / "out"


# ----------------------------------------------------------------------------------- devices


def _device_argv(command: str, v: Inputs, tmp: Path) -> list[str]:
    """``command``'s smallest valid arguments, writing ``tmp/out``."""
    np.save(tmp / "points.npy", np.zeros((2, 3)))
    return {
        "fit": _fit(v.scene, v.demo, tmp),
        "transfer": _transfer(v.model, v.scene, tmp),
        "corr": ["corr", "--model", str(v.model), "--scene", str(v.scene), "--points", str(tmp / "points.npy"),
                 "--out", str(tmp / "out")],
        "bench run": ["bench", "run", "--suite", "paper-rigid", "--trials", "1", "--out", str(tmp / "out")],
        "bench corr": ["bench", "corr", "--quick", "--out", str(tmp / "out")],
        "bench perf": ["bench", "perf", "--out", str(tmp / "out")],
        "demo": ["demo", "--quick", "--out", str(tmp / "out")],
    }[command]


def _device_case(command: str, device: str, needle: str) -> Case:
    def build(v: Inputs, tmp: Path) -> tuple[list[str], str, Path]:
        return [*_device_argv(command, v, tmp), "--device", device], needle, tmp / "out"
    return build


for _command in ("fit", "transfer", "corr", "bench run", "bench corr", "bench perf", "demo"):
    CASES[f"device: {_command} --device gpu"] = _device_case(_command, "gpu", "--device: must be auto, cpu, cuda or cuda:N")
    if not torch.cuda.is_available():
        CASES[f"device: {_command} --device cuda without a GPU"] = _device_case(_command, "cuda", "torch sees no CUDA device")
CASES["device: bench perf --scaling on a GPU"] = lambda v, tmp: (
    ["bench", "perf", "--scaling", "--device", "cuda:0", "--out", str(tmp / "out")], "--device: not with --scaling", tmp / "out")


def test_the_corpus_is_large_enough():
    assert len(CASES) >= 30


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_gives_one_line_exit_2_and_no_output(name, valid, tmp_path, capsys):
    args, needle, output = CASES[name](valid, tmp_path)
    code = main(args)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("sparsedff: error: "), err
    assert needle in lines[0], lines[0]
    assert "Traceback" not in err
    assert not output.exists(), f"{output} was left behind"
    parent = output.parent
    siblings = [p.name for p in parent.iterdir() if p.name.startswith(output.name) and p != output] if parent.is_dir() else []
    assert not siblings, f"temporary outputs left behind: {siblings}"


def test_clamp_turns_an_out_of_limit_demo_into_a_warning(valid, tmp_path, capsys):
    demo = tmp_path / "demo.json"
    shutil.copy(valid.demo, demo)
    _edit_json(demo, lambda d: d["joints"].update(FFJ3=2.5))
    assert main(_fit(valid.scene, demo, tmp_path) + ["--clamp", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "sparsedff: warning: " in err and "FFJ3" in err
    stored = json.loads((tmp_path / "out" / "demo.json").read_text())
    assert stored["joints"]["FFJ3"] < 2.5
