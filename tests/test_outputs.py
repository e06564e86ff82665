"""Nothing lost (issue 20): an output never removes or changes what sparsedff did not write.

Directory outputs replace only an empty directory or an earlier output of the same kind and
nothing else; file outputs replace the file they name, atomically; ``viz`` adds its files beside
the user's. A walk over every CLI command with ``--out`` runs each against a user's directory,
a user's file, a symlink, ``--out .`` and an earlier output holding a user's file, and checks
that every byte of the user's files is where it was. Environment faults (a full disk, a
read-only file system) are one line, exit 2, nothing half-written, the previous output intact:
on a real tmpfs where this machine lets a test mount one, and with a patched write always.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import typer

from sparsedff.atomic import atomic_directory
from sparsedff.bench.corr import CORR_FORMAT, CORR_OUTPUT
from sparsedff.bench.run_config import RUN_FORMAT
from sparsedff.cli import app, main
from sparsedff.end_to_end import DEMO_FORMAT, DEMO_OUTPUT, DemoSettings, run_demo
from sparsedff.errors import InputError, environment_fault
from sparsedff.model import MODEL_OUTPUT, load_model
from sparsedff.outputs import MANIFEST, claim_directory, foreign_entry
from sparsedff.scene.io import SCENE_OUTPUT, read_scene
from sparsedff.sim.demo_store import demo_path

W, H = 96, 72
REFUSAL = "written by sparsedff (its content is left as it is; choose another --out, or empty it)"


@dataclass(frozen=True)
class Inputs:
    """Valid inputs of every command (read-only; cases copy what they need)."""

    root: Path
    scene: Path
    demo: Path
    model: Path
    result: Path
    points: Path
    capture: tuple[Path, Path, Path]
    suite: Path


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Inputs:
    from capture_synth import write_capture

    root = tmp_path_factory.mktemp("inputs")
    assert main(["sim", "scene", "--object", "box1", "--out", str(root / "scene"), "--width", str(W), "--height", str(H),
                 "--quiet"]) == 0
    shutil.copy(demo_path("box1"), root / "demo.json")
    assert main(["fit", "--scene", str(root / "scene"), "--demo", str(root / "demo.json"), "--out", str(root / "model"),
                 "--iterations", "5", "--quiet"]) == 0
    assert main(["transfer", "--model", str(root / "model"), "--scene", str(root / "scene"), "--out",
                 str(root / "result.json"), "--restarts", "1", "--iterations", "1", "--quiet"]) == 0
    np.save(root / "points.npy", load_model(root / "model").source.points[:5])
    capture = write_capture(read_scene(root / "scene"), root)
    (root / "suite.yaml").write_text("suite: tiny\ntasks:\n  - {name: box, demo: {object: box1}, target: {object: box1}, "
                                     "trials: 1, seed: 3}\n")
    return Inputs(root, root / "scene", root / "demo.json", root / "model", root / "result.json", root / "points.npy",
                  capture, root / "suite.yaml")


# ------------------------------------------------------------------------------ the recipes


def _own_copy(source: Callable[[Inputs], Path]) -> Callable[[Inputs, Path], None]:
    return lambda i, path: shutil.copytree(source(i), path, symlinks=True)


def _own_written(kind, files: dict[str, str]) -> Callable[[Inputs, Path], None]:
    """An earlier output written through the same writer as the command's."""
    def build(_i: Inputs, path: Path) -> None:
        with atomic_directory(path, kind) as tmp:
            for rel, text in files.items():
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                (tmp / rel).write_text(text)
    return build


def _own_run(_i: Inputs, path: Path) -> None:
    (path / "work").mkdir(parents=True)
    (path / "work" / "run.json").write_text(json.dumps({"format": RUN_FORMAT, "settings": {}}))
    (path / "results.json").write_text("{}")


@dataclass(frozen=True)
class Recipe:
    """How to run one command with ``--out OUT``.

    ``output``: ``directory`` (written whole, replaced only when it is an earlier output of its
    kind), ``file`` (replaces the named file) or ``folder`` (adds its files to a directory).
    ``own``: builds an earlier output of the command at a path (directory outputs).
    ``cheap``: a successful run takes a few seconds (so the success cases run it).
    """

    args: Callable[[Inputs, str], list[str]]
    output: str
    own: Callable[[Inputs, Path], None] | None = None
    cheap: bool = False


RECIPES: dict[str, Recipe] = {
    "demo": Recipe(lambda i, o: ["demo", "--quick", "--out", o], "directory",
                   _own_written(DEMO_OUTPUT, {"summary.json": json.dumps({"format": DEMO_FORMAT}), "demo.json": "{}"})),
    "sim scene": Recipe(lambda i, o: ["sim", "scene", "--object", "box1", "--width", "32", "--height", "24", "--out", o],
                        "directory", _own_copy(lambda i: i.scene), cheap=True),
    "sim grasp": Recipe(lambda i, o: ["sim", "grasp", "--scene", str(i.scene), "--pose", str(i.result), "--out", o], "file"),
    "sim touch": Recipe(lambda i, o: ["sim", "touch", "--scene", str(i.scene), "--pose", str(i.result), "--part", "head",
                                      "--out", o], "file"),
    "sim demo": Recipe(lambda i, o: ["sim", "demo", "--scene", str(i.scene), "--out", o], "file"),
    "scene fuse": Recipe(lambda i, o: ["scene", "fuse", str(i.scene), "--out", o], "file", cheap=True),
    "scene import-reference": Recipe(
        lambda i, o: ["scene", "import-reference", str(i.capture[0]), "--calibration", str(i.capture[1]), "--table-pose",
                      str(i.capture[2]), "--out", o], "directory", _own_copy(lambda i: i.scene), cheap=True),
    "fit": Recipe(lambda i, o: ["fit", "--scene", str(i.scene), "--demo", str(i.demo), "--iterations", "5", "--out", o],
                  "directory", _own_copy(lambda i: i.model), cheap=True),
    "corr": Recipe(lambda i, o: ["corr", "--model", str(i.model), "--scene", str(i.scene), "--points", str(i.points),
                                 "--out", o], "file", cheap=True),
    "transfer": Recipe(lambda i, o: ["transfer", "--model", str(i.model), "--scene", str(i.scene), "--restarts", "1",
                                     "--iterations", "1", "--out", o], "file", cheap=True),
    "bench corr": Recipe(lambda i, o: ["bench", "corr", "--quick", "--out", o], "directory",
                         _own_written(CORR_OUTPUT, {"results.json": json.dumps({"format": CORR_FORMAT}), "report.md": "#"})),
    "bench run": Recipe(lambda i, o: ["bench", "run", "--suite", str(i.suite), "--methods", "dff", "--width", "64",
                                      "--height", "48", "--out", o], "directory", _own_run),
    "bench perf": Recipe(lambda i, o: ["bench", "perf", "--out", o], "file"),
    "viz field": Recipe(lambda i, o: ["viz", "field", "--model", str(i.model), "--out", o], "folder", cheap=True),
    "viz transfer": Recipe(lambda i, o: ["viz", "transfer", "--result", str(i.result), "--out", o], "folder", cheap=True),
}


def _commands_with_out() -> set[str]:
    """Every command of the CLI (walked through click) that takes ``--out``."""
    found = set()

    def walk(command, prefix: tuple[str, ...]) -> None:
        for name, sub in getattr(command, "commands", {}).items():
            walk(sub, (*prefix, name))
        if any("--out" in getattr(p, "opts", ()) for p in command.params):
            found.add(" ".join(prefix))

    walk(typer.main.get_command(app), ())
    return found


def test_every_command_with_out_has_a_recipe():
    assert _commands_with_out() == set(RECIPES)


# ------------------------------------------------------------------------ what must survive


def _user_files(root: Path) -> None:
    """A user's files: a thesis and a folder of notes."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "thesis.tex").write_text("precious\n")
    (root / "notes").mkdir()
    (root / "notes" / "day1.md").write_text("results are in\n")


def _snapshot(root: Path) -> dict[str, tuple]:
    """Every entry under ``root``: kind, content (or link target), mode and mtime."""
    out = {}
    for path in sorted(root.rglob("*")):
        info = path.lstat()
        if path.is_symlink():
            body: object = ("link", os.readlink(path))
        elif path.is_dir():
            body = ("dir",)
        else:
            body = ("file", path.read_bytes())
        out[path.relative_to(root).as_posix()] = (*body, info.st_mode, info.st_mtime_ns)
    return out


def _run(args: list[str], capsys) -> tuple[int, str]:
    code = main(args)
    return code, capsys.readouterr().err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sparsedff: error: ") and "Traceback" not in err, err
    return lines[0]


#: What ``--out`` points at, per kind of output.
SITUATIONS = {
    "directory": ("user-dir", "user-file", "symlink", "cwd", "own-plus-user-file"),
    "file": ("user-dir", "cwd"),
    "folder": ("user-dir", "user-file", "cwd"),
}
CASES = [(c, s) for c, r in sorted(RECIPES.items()) for s in SITUATIONS[r.output]]


def _arrange(situation: str, recipe: Recipe, inputs: Inputs, work: Path, monkeypatch) -> str:
    """Put the user's things in ``work`` and return the ``--out`` to give."""
    if situation == "user-dir":
        _user_files(work / "results")
        return str(work / "results")
    if situation == "user-file":
        work.mkdir()
        (work / "results").write_text("mine\n")
        return str(work / "results")
    if situation == "symlink":
        _user_files(work / "elsewhere")
        (work / "results").symlink_to(work / "elsewhere")
        return str(work / "results")
    if situation == "cwd":
        _user_files(work / "here")
        monkeypatch.chdir(work / "here")
        return "."
    if situation == "own-plus-user-file":
        assert recipe.own is not None
        work.mkdir()
        recipe.own(inputs, work / "results")
        (work / "results" / "thesis.tex").write_text("precious\n")
        return str(work / "results")
    raise AssertionError(situation)


@pytest.mark.parametrize(("command", "situation"), CASES)
def test_no_command_touches_what_it_did_not_write(command, situation, inputs, tmp_path, capsys, monkeypatch):
    """Refusals are one line, exit 2, and leave every entry as it was; ``viz`` adds its files."""
    recipe = RECIPES[command]
    work = tmp_path / "work"
    out = _arrange(situation, recipe, inputs, work, monkeypatch)
    before = _snapshot(work)
    code, err = _run(recipe.args(inputs, out), capsys)
    after = _snapshot(work)
    if recipe.output == "folder" and situation in ("user-dir", "cwd"):
        assert code == 0, err
        files = {k: v for k, v in before.items() if v[0] != "dir"}
        assert {k: after.get(k) for k in files} == files, "a user's file was changed"
        assert len(after) > len(before)
        return
    line = _one_line(err)
    assert code == 2, err
    assert after == before, f"{command} touched {sorted(set(before) ^ set(after))}"
    if recipe.output == "directory":
        assert REFUSAL in line and f"{Path(out)}:" in line, line
    elif recipe.output == "file":
        assert "is a directory" in line, line
    else:
        assert "exists and is not a directory" in line, line


@pytest.mark.parametrize("command", sorted(c for c, r in RECIPES.items() if r.cheap))
def test_a_successful_run_leaves_the_users_files_beside_it(command, inputs, tmp_path, capsys):
    """Every cheap command, run for real next to a user's files (and, for the directory outputs,
    over an earlier output of its own, which it replaces)."""
    recipe = RECIPES[command]
    _user_files(tmp_path)
    out = tmp_path / ("cloud.ply" if command == "scene fuse" else "out.npy" if command == "corr" else "results")
    if recipe.own is not None:
        recipe.own(inputs, out)
        previous = _snapshot(out)
    before = _snapshot(tmp_path)
    code, err = _run(recipe.args(inputs, str(out)), capsys)
    assert code == 0, err
    after = _snapshot(tmp_path)
    user = [k for k in before if k.split("/")[0] in ("thesis.tex", "notes")]
    assert user and all(after[k] == before[k] for k in user)
    assert {k.split("/")[0] for k in after} == {"thesis.tex", "notes", out.name}, "temporary files left behind"
    if recipe.own is not None:
        assert _snapshot(out) != previous, "the earlier output was replaced"


def test_fit_out_dot_writes_into_the_current_directory_in_place(inputs, tmp_path, capsys, monkeypatch):
    """``--out .`` in an empty current directory fills it (the shell's directory stays valid);
    run again, it replaces its own model in place; with a user's file in it, it refuses."""
    here = tmp_path / "run1"
    here.mkdir()
    monkeypatch.chdir(here)
    inode = here.stat().st_ino
    args = RECIPES["fit"].args(inputs, ".")
    assert _run(args, capsys)[0] == 0
    assert here.stat().st_ino == inode and (here / "config.json").is_file() and (here / MANIFEST).is_file()
    load_model(here)
    assert _run(args, capsys)[0] == 0
    assert here.stat().st_ino == inode and sorted(p.name for p in here.iterdir()) == sorted(
        [".sparsedff-output.json", "config.json", "demo.json", "refine.safetensors", "source"])
    (here / "thesis.tex").write_text("precious")
    code, err = _run(args, capsys)
    assert code == 2 and REFUSAL in err and (here / "thesis.tex").read_text() == "precious"


def test_the_demo_replaces_only_its_own_outputs(tmp_path):
    """``run_demo`` twice into one directory replaces it; a user's file inside stops the third."""
    tiny = DemoSettings(width=48, height=36, fit_iterations=3, restarts=1, iterations=1)
    out = tmp_path / "demo"
    first = run_demo(out, tiny)
    assert first["format"] == DEMO_FORMAT and claim_directory(out, DEMO_OUTPUT) == "own"
    for name in ("result.json", "outcome.json", "summary.json"):
        assert ".partial" not in (out / name).read_text(), f"{name} names a temporary path"
    assert load_model(out / "model").info["scene"] == str(out / "source")
    stamp = (out / "summary.json").stat().st_mtime_ns
    run_demo(out, tiny)
    assert (out / "summary.json").stat().st_mtime_ns != stamp
    (out / "model" / "thesis.tex").write_text("precious")
    before = _snapshot(out)
    with pytest.raises(InputError, match="not a demo directory written by sparsedff"):
        run_demo(out, tiny)
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


# ------------------------------------------------------------------------------ recognition


def test_recognition_needs_the_marker_and_owns_exactly_the_manifest(inputs, tmp_path):
    scene = tmp_path / "s"
    shutil.copytree(inputs.scene, scene)
    assert foreign_entry(scene, SCENE_OUTPUT) is None and claim_directory(scene, SCENE_OUTPUT) == "own"
    assert foreign_entry(scene, MODEL_OUTPUT) == "config.json", "a scene is not a model"
    (scene / "cam0" / "extra").mkdir()
    assert foreign_entry(scene, SCENE_OUTPUT) == "cam0/extra/"
    (scene / "cam0" / "extra").rmdir()
    (scene / "cam1" / "link.png").symlink_to(scene / "cam1" / "color.png")
    assert foreign_entry(scene, SCENE_OUTPUT) == "cam1/link.png"
    (scene / "cam1" / "link.png").unlink()
    manifest = json.loads((scene / MANIFEST).read_text())
    (scene / MANIFEST).write_text(json.dumps({**manifest, "files": [*manifest["files"], "../outside.txt"]}))
    assert foreign_entry(scene, SCENE_OUTPUT) is not None, "a manifest naming a path outside is ignored"
    (scene / MANIFEST).write_text(json.dumps({**manifest, "kind": "model"}))
    assert foreign_entry(scene, SCENE_OUTPUT) is not None, "another kind's manifest does not count"
    (scene / MANIFEST).write_text(json.dumps(manifest))
    (scene / "scene.json").write_text(json.dumps({"format": "sparsedff-scene/9"}))
    assert foreign_entry(scene, SCENE_OUTPUT) == "scene.json"


def test_a_model_written_before_the_manifest_is_still_recognised(inputs, tmp_path):
    model = tmp_path / "m"
    shutil.copytree(inputs.model, model)
    (model / MANIFEST).unlink()
    assert claim_directory(model, MODEL_OUTPUT) == "own"
    (model / "thesis.tex").write_text("x")
    with pytest.raises(InputError, match=REFUSAL.replace("(", r"\(").replace(")", r"\)")):
        claim_directory(model, MODEL_OUTPUT)


def test_a_file_that_appears_during_the_write_stops_the_replacement(inputs, tmp_path):
    target = tmp_path / "m"
    shutil.copytree(inputs.model, target)
    before = _snapshot(target)
    with pytest.raises(InputError, match="not a model directory"):
        with atomic_directory(target, MODEL_OUTPUT) as tmp:
            (tmp / "config.json").write_text("{}")
            (target / "late.txt").write_text("written by the user meanwhile")
    assert (target / "late.txt").read_text() == "written by the user meanwhile"
    assert {k: v for k, v in _snapshot(target).items() if k != "late.txt"} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]


def test_errors_inside_a_directory_write_name_the_final_path(tmp_path):
    from sparsedff.atomic import atomic_file

    target = tmp_path / "m"
    with pytest.raises(InputError) as info:
        with atomic_directory(target, MODEL_OUTPUT) as tmp:
            with atomic_file(tmp / "config.json"):
                raise OSError(errno.ENOSPC, "No space left on device")
    assert info.value.source == str(target / "config.json") and info.value.problem == "cannot write: no space left on device"
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------ environment faults


def test_os_errors_about_the_machine_are_one_line_and_exit_2(inputs, tmp_path, capsys, monkeypatch):
    import sparsedff.scene.export as export

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "c.ply"))

    monkeypatch.setattr(export, "write_cloud_ply", full)
    code, err = _run(["scene", "fuse", str(inputs.scene), "--out", str(tmp_path / "c.ply")], capsys)
    assert code == 2 and _one_line(err) == f"sparsedff: error: {tmp_path / 'c.ply'}: no space left on device"

    def bug(*_a, **_k):
        raise OSError(errno.ENOENT, "No such file or directory", "/our/own/bug")

    monkeypatch.setattr(export, "write_cloud_ply", bug)
    code, err = _run(["scene", "fuse", str(inputs.scene), "--out", str(tmp_path / "c.ply")], capsys)
    assert code == 1 and "internal error" in err, "not every OSError is the machine's"
    assert environment_fault(ValueError("x")) is None
    assert environment_fault(OSError(errno.EROFS, "Read-only file system", "/x")).problem == "read-only file system"


def test_a_full_disk_keeps_the_previous_model_and_result(inputs, tmp_path, capsys, monkeypatch):
    """A patched write that fails with ENOSPC, as on a full disk: one line, exit 2, the
    previous outputs intact, no temporary files."""
    model, result = tmp_path / "model", tmp_path / "result.json"
    shutil.copytree(inputs.model, model)
    shutil.copy(inputs.result, result)
    before = _snapshot(tmp_path)
    real_bytes, real_text = Path.write_bytes, Path.write_text

    def guard(real):
        def write(self, *args, **kwargs):
            if str(self).startswith(str(tmp_path)):
                raise OSError(errno.ENOSPC, "No space left on device", str(self))
            return real(self, *args, **kwargs)
        return write

    monkeypatch.setattr(Path, "write_bytes", guard(real_bytes))
    monkeypatch.setattr(Path, "write_text", guard(real_text))
    code, err = _run(RECIPES["fit"].args(inputs, str(model)), capsys)
    assert code == 2 and _one_line(err).endswith("cannot write: no space left on device"), err
    code, err = _run(RECIPES["transfer"].args(inputs, str(result)), capsys)
    assert code == 2 and _one_line(err) == f"sparsedff: error: {result}: cannot write: no space left on device"
    assert _snapshot(tmp_path) == before


def _namespace() -> list[str] | None:
    """A command prefix that runs a process in its own mount namespace, or None."""
    if shutil.which("unshare") is None or shutil.which("mount") is None:
        return None
    for prefix in (["unshare", "--mount", "--propagation", "private"], ["unshare", "--user", "--map-root-user", "--mount"]):
        probe = subprocess.run([*prefix, "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt && umount /mnt"],
                               capture_output=True)
        if probe.returncode == 0:
            return prefix
    return None


DRIVER = r"""
import json, os, subprocess, sys
spec = json.loads(sys.argv[1])
mnt = spec["mount"]
run = lambda *a: subprocess.run(list(a), check=True)
run("mount", "-t", "tmpfs", "-o", f"size={spec['size']}", "tmpfs", mnt)
for src, dst in spec["copy"]:
    run("cp", "-a", src, os.path.join(mnt, dst))
if spec.get("fill"):
    fd = os.open(os.path.join(mnt, "filler"), os.O_WRONLY | os.O_CREAT)
    for chunk in (1 << 16, 4096, 1):
        try:
            while True:
                os.write(fd, b"\0" * chunk)
        except OSError:
            pass
    os.close(fd)
if spec.get("readonly"):
    run("mount", "-o", "remount,ro", mnt)
def snap():
    out = {}
    for d, _, files in os.walk(mnt):
        for n in files:
            p = os.path.join(d, n)
            with open(p, "rb") as f:
                out[os.path.relpath(p, mnt)] = f.read().hex()[:64] + str(os.path.getsize(p))
    return out
before = snap()
runs = []
for args in spec["commands"]:
    p = subprocess.run([spec["exe"], *args], capture_output=True, text=True)
    runs.append({"code": p.returncode, "err": p.stderr})
print(json.dumps({"before": before, "after": snap(), "runs": runs}))
"""


@pytest.mark.parametrize("fault", ["full", "readonly"])
def test_a_real_full_or_read_only_disk_is_named_and_loses_nothing(fault, inputs, tmp_path):
    """On a tmpfs (in a private mount namespace): ``fit`` and ``transfer`` over their previous
    outputs on a full / read-only file system say so in one line, exit 2, and leave the
    previous model and result byte for byte, with no temporary file."""
    prefix = _namespace()
    if prefix is None:
        pytest.skip("this machine does not let a test mount a tmpfs")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    model_bytes = sum(p.stat().st_size for p in inputs.model.rglob("*") if p.is_file())
    spec = {
        "mount": str(mnt), "size": str(4 * model_bytes + (1 << 20)), "copy": [[str(inputs.model), "model"],
                                                                            [str(inputs.result), "result.json"]],
        "fill": fault == "full", "readonly": fault == "readonly",
        "exe": str(Path(sys.executable).parent / "sparsedff"),
        "commands": [RECIPES["fit"].args(inputs, str(mnt / "model")), RECIPES["transfer"].args(inputs, str(mnt / "result.json"))],
    }
    proc = subprocess.run([*prefix, sys.executable, "-c", DRIVER, json.dumps(spec)], capture_output=True, text=True,
                          env={**os.environ, "MUJOCO_GL": "egl"}, timeout=600)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    words = "no space left on device" if fault == "full" else "read-only file system"
    for run, out in zip(report["runs"], (mnt / "model", mnt / "result.json"), strict=True):
        assert run["code"] == 2, run["err"]
        line = _one_line(run["err"])
        assert line.startswith(f"sparsedff: error: {out}") and words in line, line
    assert report["after"] == report["before"], "the previous outputs changed or a temporary file was left"
