"""Videos of simulated executions: the outcome unchanged, the frames, the files, bad paths."""

from __future__ import annotations

import time

import imageio.v3 as iio
import numpy as np
import pytest
from PIL import Image

from sparsedff.errors import InputError
from sparsedff.sim.demo_store import canonical_source_request, stored_demo
from sparsedff.sim.grasp import execute_grasp, run_trial
from sparsedff.sim.handsim import build_grasp_sim, settled_gt
from sparsedff.sim.video import VideoConfig, VideoRecorder, check_video_path

#: Small frames: the tests check timing and files, not the picture.
SMALL = VideoConfig(width=128, height=96, fps=10, hold_s=0.5, azimuths_deg=(35.0,))


@pytest.fixture(scope="module")
def box():
    gt = settled_gt(canonical_source_request("box1"))
    return gt, build_grasp_sim(gt), stored_demo("box1")


def _comparable(outcome) -> dict:
    data = outcome.model_dump(mode="json")
    data.pop("timing_s")
    return data


def test_recording_does_not_change_the_outcome_and_films_every_phase(tmp_path, box):
    gt, sim, demo = box
    plain = run_trial(sim, demo)
    path = tmp_path / "trial.mp4"
    filmed = execute_grasp(gt, demo, video=path, video_config=SMALL)
    assert _comparable(filmed) == _comparable(plain)
    frames = np.stack(list(iio.imiter(path)))
    config = sim.config
    seconds = config.settle_s + config.approach_s + config.close_s + config.squeeze_s + config.lift_s + config.hold_s
    expected = round(seconds * SMALL.fps) + round(SMALL.hold_s * SMALL.fps)
    assert frames.shape[1:] == (96, 128, 3) and abs(frames.shape[0] - expected) <= 2
    assert frames[0].std() > 5, "the scene is drawn"
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 1, "the hand moved"
    assert [p.name for p in tmp_path.iterdir()] == ["trial.mp4"], "no temporary file left"


def test_a_gif_with_two_views_and_the_outcome_caption(tmp_path, box):
    _, sim, demo = box
    path = tmp_path / "trial.gif"
    config = SMALL.model_copy(update={"azimuths_deg": (0.0, 90.0), "fps": 5})
    with VideoRecorder(sim, path, config) as recorder:
        outcome = run_trial(sim, demo, on_step=recorder.step)
        recorder.finish(f"success: {outcome.reason}")
    image = Image.open(path)
    durations, frames = [], []
    for i in range(image.n_frames):  # Pillow merges repeated frames into longer ones
        image.seek(i)
        durations.append(image.info["duration"])
        frames.append(np.asarray(image.convert("RGB")))
    assert image.size == (256, 96) and sum(durations) == recorder.frame_count * 1000 // config.fps
    assert durations[-1] == max(1, round(config.hold_s * config.fps)) * 1000 // config.fps, "the outcome is held"
    last, before = frames[-1], frames[-2]
    assert np.abs(last[:20, :100].astype(int) - before[:20, :100].astype(int)).mean() > 1, "the caption changes"


def test_a_failed_trial_leaves_no_file(tmp_path, box):
    _, sim, demo = box
    path = tmp_path / "broken.mp4"
    with pytest.raises(RuntimeError, match="stop"):
        with VideoRecorder(sim, path, SMALL) as recorder:
            recorder.step("settle")
            raise RuntimeError("stop")
    assert not path.exists() and list(tmp_path.iterdir()) == []
    with VideoRecorder(sim, path, SMALL):
        pass  # closed before its first frame
    time.sleep(0.5)  # an encoder left running would write its file again by now
    assert list(tmp_path.iterdir()) == [], "no frame, no file"


def test_bad_video_paths_are_input_errors(tmp_path):
    with pytest.raises(InputError, match=r"\.mp4 or \.gif"):
        check_video_path(tmp_path / "trial.avi")
    (tmp_path / "dir.mp4").mkdir()
    with pytest.raises(InputError, match="is a directory"):
        check_video_path(tmp_path / "dir.mp4")


def test_sim_grasp_and_touch_take_a_video(tmp_path, capsys):
    from sparsedff.cli import main
    from sparsedff.sim.demo_store import demo_path

    assert main(["sim", "scene", "--object", "box1", "--out", str(tmp_path / "s"), "--width", "64", "--height", "48",
                 "--quiet"]) == 0
    pose = demo_path("box1")
    assert main(["sim", "grasp", "--scene", str(tmp_path / "s"), "--pose", str(pose), "--video", str(tmp_path / "g.mp4")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("success: lifted") and f"wrote {tmp_path / 'g.mp4'}" in out
    assert (tmp_path / "g.mp4").stat().st_size > 10_000
    assert main(["sim", "grasp", "--scene", str(tmp_path / "s"), "--pose", str(pose), "--video", str(tmp_path / "g.avi")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sparsedff: error: --video: ") and not (tmp_path / "g.avi").exists()
    assert main(["sim", "scene", "--object", "monkey", "--articulation", "0", "--out", str(tmp_path / "m"),
                 "--width", "64", "--height", "48", "--quiet"]) == 0
    assert main(["sim", "touch", "--scene", str(tmp_path / "m"), "--pose", str(demo_path("monkey", "rear")), "--part",
                 "rear", "--video", str(tmp_path / "t.gif"), "--quiet"]) == 0
    assert Image.open(tmp_path / "t.gif").n_frames > 10
