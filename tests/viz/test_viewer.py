"""``sparsedff view`` (sparsedff.viz.viewer): the live viser view builds its scene and switches
colours, the command serves a page that headless Chromium draws (the clouds and hands visible,
nothing fetched from the network), SIGTERM stops it with 143, and bad input is one line."""

from __future__ import annotations

import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from chromium import CONSOLE, OFFLINE, needs_chromium, run_chromium
from PIL import Image

from sparsedff.cli import main
from sparsedff.errors import InputError
from sparsedff.sim.demo_store import demo_path

def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("view")
    shutil.copy(demo_path("box1"), tmp / "demo.json")
    small = ["--width", "128", "--height", "96", "--quiet"]
    assert main(["sim", "scene", "--object", "box1", "--out", str(tmp / "src"), *small]) == 0
    assert main(["sim", "scene", "--object", "box2", "--yaw", "30", "--out", str(tmp / "tgt"), *small]) == 0
    assert main(["fit", "--scene", str(tmp / "src"), "--demo", str(tmp / "demo.json"), "--out", str(tmp / "model"),
                 "--iterations", "10", "--quiet"]) == 0
    assert main(["transfer", "--model", str(tmp / "model"), "--scene", str(tmp / "tgt"), "--out", str(tmp / "result.json"),
                 "--restarts", "2", "--iterations", "5", "--record", "--quiet"]) == 0
    return {"model": tmp / "model", "source": tmp / "src", "target": tmp / "tgt", "result": tmp / "result.json"}


def test_the_view_builds_its_scene_and_switches_colours(fitted):
    from sparsedff.hand.hands import recorded_hand
    from sparsedff.model import load_model
    from sparsedff.scene.io import read_scene
    from sparsedff.viz.colors import PRUNED_RGB
    from sparsedff.viz.html import hand_mesh
    from sparsedff.viz.mesh_render import posed_hand_mesh
    from sparsedff.viz.viewer import COLORINGS, serve_view

    model = load_model(fitted["model"])
    port = free_port()
    viewer = serve_view(model, read_scene(fitted["source"]), read_scene(fitted["target"]), result=fitted["result"],
                        port=port)
    try:
        nodes = set(viewer.server.scene._handle_from_node_name) - {"/WorldAxes"}
        assert nodes == {"/source/cloud", "/source/pruned", "/source/demo_hand", "/target/cloud", "/target/pruned",
                         "/target/result_hand", "/target/restart_ends"}
        assert len(viewer.restarts.points) == 2
        hand = recorded_hand(model.info)
        vertices, faces = posed_hand_mesh(hand, model.demo)
        np.testing.assert_allclose(viewer.hands["demo"].vertices, vertices + viewer.shifts["source"], atol=1e-5)
        np.testing.assert_array_equal(hand_mesh(hand, model.demo, "orange", "demo").i, faces[:, 0])  # one definition
        assert viewer.shifts["target"][0] > viewer.shifts["source"][0]
        kept = viewer.kept["source"]
        assert 0 < (~kept).sum() < kept.sum() == len(viewer.clouds["source"].points)
        seen = []
        for key, label in COLORINGS.items():
            viewer.coloring.value = label  # as the dropdown does
            colours = viewer.clouds["source"].colors
            np.testing.assert_array_equal(colours, viewer.colors["source"][key][kept])
            seen.append(colours.copy())
        assert all(not np.array_equal(a, b) for i, a in enumerate(seen) for b in seen[i + 1:])
        viewer.show_pruned.value = True
        red = np.round(255 * np.asarray(PRUNED_RGB))
        assert (viewer.pruned["target"].colors == red).all()
        viewer.show_hands.value = False
        assert not viewer.hands["result"].visible and not viewer.restarts.visible
        page = urllib.request.urlopen(viewer.url, timeout=10).read().decode()
        assert "<div id=\"root\">" in page and "googletagmanager" not in page and "src=\"http" not in page
        with pytest.raises(InputError, match="in use"):
            serve_view(model, read_scene(fitted["source"]), port=port)
    finally:
        viewer.stop()
    with pytest.raises(InputError, match="--scene"):
        serve_view(model, read_scene(fitted["source"]), result=fitted["result"], port=free_port())


def _serve(fitted: dict[str, Path], port: int) -> tuple[subprocess.Popen, queue.Queue]:
    """``sparsedff view`` in a subprocess, its stdout lines fed to a queue."""
    exe = Path(sys.executable).parent / "sparsedff"
    proc = subprocess.Popen([str(exe), "view", "--model", str(fitted["model"]), "--result", str(fitted["result"]),
                             "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    return proc, lines


def _wait_for_url(proc: subprocess.Popen, lines: queue.Queue, url: str, timeout_s: float = 180) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            line = lines.get(timeout=1)
        except queue.Empty:
            assert proc.poll() is None, proc.stderr.read()
            continue
        if line.startswith("serving on"):
            assert line.strip() == f"serving on {url} (Ctrl-C to stop)"
            return
    raise AssertionError("the viewer did not start")


@needs_chromium
def test_the_command_serves_a_page_that_draws_the_scene(fitted, tmp_path):
    port = free_port()
    proc, lines = _serve(fitted, port)
    try:
        url = f"http://127.0.0.1:{port}"
        _wait_for_url(proc, lines, url)
        shot = tmp_path / "view.png"
        run = run_chromium(url, f"--screenshot={shot}", *OFFLINE, *CONSOLE)
        assert run.returncode == 0, run.stderr[-2000:]
        console = [line for line in run.stderr.splitlines() if "CONSOLE" in line]
        assert any("Connected!" in line for line in console), console
        assert not [line for line in console if "Uncaught" in line or "rror #" in line], console
        image = np.asarray(Image.open(shot).convert("RGB")).astype(np.int16)
        coloured = image.max(-1) - image.min(-1) > 60  # saturated: the PCA-coloured clouds and the hands
        assert image.std() > 5 and coloured[:, :650].mean() > 0.03, "the clouds are not drawn"
        orange = (image[..., 0] > 180) & (image[..., 1] > 90) & (image[..., 1] < 190) & (image[..., 2] < 90)
        assert orange.sum() > 500, "the demo hand is not drawn"
        start = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 143
        assert time.monotonic() - start < 15
        err = proc.stderr.read().strip().splitlines()
        assert err == ["sparsedff: error: terminated"], err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize(("args", "names"), [
    (["--port", "0"], "--port"),
    (["--port", "70000"], "--port"),
    (["--port", "{busy}"], "in use"),
    (["--host", "no-such-host.invalid"], "--host"),
    ([], "model directory not found"),
])
def test_bad_input_is_one_line(tmp_path, capsys, args, names):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        args = [a.replace("{busy}", str(busy.getsockname()[1])) for a in args]
        if "--port" not in args:
            args += ["--port", str(free_port())]
        code = main(["view", "--model", str(tmp_path / "missing"), *args])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("sparsedff: error: ") and names in lines[0], err


@pytest.mark.parametrize(("args", "names"), [
    (["--result", "{tmp}/none.json"], "none.json: no such file"),
    (["--result", "{result}", "--hand", "inspire"], "pose is for hand"),
    (["--source", "{tmp}"], "source scene not found"),
])
def test_a_bad_result_or_source_is_one_line_before_serving(fitted, tmp_path, capsys, args, names):
    args = [a.replace("{tmp}", str(tmp_path)).replace("{result}", str(fitted["result"])) for a in args]
    code = main(["view", "--model", str(fitted["model"]), "--port", str(free_port()), *args])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("sparsedff: error: ") and names in lines[0], lines
