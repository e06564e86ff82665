"""Pictures and videos of simulated executions.

:func:`render_phases` pictures a trial at the end of some of its phases (the benchmark's
failure galleries, ``scripts/trial_gallery.py``); a :class:`VideoRecorder` films it.

A :class:`VideoRecorder` watches a trial (:func:`~sparsedff.sim.grasp.run_trial`,
:func:`~sparsedff.sim.touch.run_touch`): after every physics step it is told the phase, and it
renders a frame whenever ``1 / fps`` of simulated time has passed, so the video plays in real
time (0.002 s steps, 30 fps: one frame every 16–17 steps). Rendering only reads the simulation's
state (``mujoco.Renderer.update_scene``), so a recorded trial has the outcome of an unrecorded
one, bit for bit (tested). Each frame shows the views side by side (MuJoCo's free camera, fixed
for the whole trial, looking at a point above the object's starting centre of mass from the
given azimuths), the phase in the corner, and the last second repeats the final frame with the
outcome written on it.

The file is complete when the recorder is closed, and atomic (nothing at the path until then;
nothing at all after a failure): ``.mp4`` frames go to ``imageio`` with the ffmpeg binary of
``imageio-ffmpeg`` (H.264, yuv420p) as they are rendered, so a long trial holds no frames in
memory; ``.gif`` frames are kept quantised (one byte per pixel) and written by Pillow at the end.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any, TypeVar

import mujoco
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from sparsedff.atomic import atomic_file
from sparsedff.errors import InputError
from sparsedff.sim import builder
from sparsedff.raster import caption

#: File suffixes a recorder writes.
VIDEO_SUFFIXES = (".mp4", ".gif")

T = TypeVar("T")


class VideoConfig(BaseModel):
    """What a :class:`VideoRecorder` draws and how often."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    fps: int = Field(30, ge=1, description="Frames per second of simulated time (the video plays in real time).")
    width: int = Field(640, ge=16, description="Width of each view, pixels (a multiple of 16 for .mp4).")
    height: int = Field(480, ge=16, description="Height of each view, pixels (a multiple of 16 for .mp4).")
    azimuths_deg: tuple[float, ...] = Field(
        (35.0, 125.0), min_length=1, description="One view per azimuth of MuJoCo's free camera, side by side."
    )
    distance_m: float = Field(0.75, gt=0, description="Camera distance from the point it looks at, metres.")
    look_above_m: float = Field(
        0.12, description="The cameras look at this far above where the object's centre of mass is at the first "
        "frame (fixed cameras, so a lift is seen as one)."
    )
    elevation_deg: float = Field(-25.0, description="Camera elevation, degrees (negative: from above).")
    hold_s: float = Field(1.0, ge=0, description="How long the final frame with the outcome is shown, seconds.")


def check_video_path(path: str | Path, option: str = "--video") -> Path:
    """``path`` as a :class:`Path` if its suffix is one a recorder writes; an
    :class:`~sparsedff.errors.InputError` naming ``option`` otherwise."""
    p = Path(path)
    if p.suffix.lower() not in VIDEO_SUFFIXES:
        raise InputError(option, f"{p}: a video must end in {' or '.join(VIDEO_SUFFIXES)}")
    if p.exists() and p.is_dir():
        raise InputError(option, f"{p}: is a directory")
    return p


class VideoRecorder:
    """Frames of a simulated trial, written to ``path`` on :meth:`close` (module docstring).

    Args:
        sim: the trial's simulation (a :class:`~sparsedff.sim.handsim.GraspSim`: ``model``,
            ``data`` and ``object_centre()``).
        path: ``.mp4`` or ``.gif`` (:func:`check_video_path`).
        config: cameras, size and frame rate.

    Use :meth:`step` as a trial's ``on_step``, :meth:`finish` with the outcome's caption, and
    close it (a context manager: the file is written on a clean exit only).
    """

    def __init__(self, sim: Any, path: str | Path, config: VideoConfig | None = None) -> None:
        self.path = check_video_path(path)
        self.config = config or VideoConfig()
        self.sim = sim
        self.frame_count = 0
        """Frames written so far (the last second's repeats of the outcome included)."""
        self.last_frame: npt.NDArray[np.uint8] | None = None
        """The latest (H, W, 3) frame."""
        self._gif: list[Any] = []  # a GIF's frames, quantised (Pillow writes them all at the end)
        self._renderer = mujoco.Renderer(sim.model, height=self.config.height, width=self.config.width)
        self._option = visual_scene_option()
        self._files = ExitStack()  # the temporary file and, for .mp4, its open encoder
        self._writer = None
        try:
            self._tmp = self._files.enter_context(atomic_file(self.path))
            if self.path.suffix.lower() == ".mp4":
                self._writer = _mp4_writer(self._tmp, self.config.fps)
                # closed whatever happens (imageio's own __exit__ leaves ffmpeg running after an
                # exception, and ffmpeg would write the temporary file again once it was removed)
                self._files.callback(self._writer.close)
        except BaseException:
            self._files.close()
            self._renderer.close()
            raise
        self._next_t: float | None = None
        self._lookat: npt.NDArray[np.float64] | None = None

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(self, kind: Any, value: Any, traceback: Any) -> None:
        """Release the renderer, then on a clean exit with frames complete the file at
        :attr:`path`; otherwise (an exception, or no frame) leave nothing there."""
        self._renderer.close()
        if kind is None and self.frame_count == 0:
            kind, value = _NoFrames, _NoFrames()
        if kind is None and self._writer is None:
            _write_gif(self._tmp, self._gif, self.config.fps)
        try:
            self._files.__exit__(kind, value, traceback)
        except _NoFrames:
            pass

    def close(self) -> None:
        """Release the renderer and write the file."""
        self.__exit__(None, None, None)

    def step(self, phase: str) -> None:
        """After a physics step of ``phase``: a frame when ``1 / fps`` of simulated time has passed."""
        t = float(self.sim.data.time)
        if self._next_t is not None and t + 1e-9 < self._next_t:
            return
        self._next_t = (t if self._next_t is None else self._next_t) + 1.0 / self.config.fps
        self._add(self._frame(phase))

    def finish(self, caption: str) -> None:
        """The final frame with ``caption`` (the outcome), shown for ``hold_s``."""
        frame = self._frame(caption)
        for _ in range(max(1, int(round(self.config.hold_s * self.config.fps)))):
            self._add(frame)

    def _add(self, frame: npt.NDArray[np.uint8]) -> None:
        """Encode ``frame`` now (.mp4), or keep it quantised (.gif)."""
        if self._writer is not None:
            self._writer.append_data(frame)
        else:
            from PIL import Image

            self._gif.append(Image.fromarray(frame).convert("P", palette=Image.Palette.ADAPTIVE))
        self.frame_count += 1
        self.last_frame = frame

    def _frame(self, text: str) -> npt.NDArray[np.uint8]:
        c = self.config
        if self._lookat is None:
            self._lookat = np.asarray(self.sim.object_centre(), dtype=np.float64) + [0.0, 0.0, c.look_above_m]
        views = []
        for azimuth in c.azimuths_deg:
            camera = mujoco.MjvCamera()
            camera.lookat[:] = self._lookat
            camera.distance, camera.azimuth, camera.elevation = c.distance_m, azimuth, c.elevation_deg
            self._renderer.update_scene(self.sim.data, camera=camera, scene_option=self._option)
            views.append(self._renderer.render())
        return caption(np.concatenate(views, axis=1), text)


class _NoFrames(Exception):
    """A recorder closed before its first frame: nothing is written."""


def final_frame(path: str | Path) -> npt.NDArray[np.uint8]:
    """The last frame of a video written by a :class:`VideoRecorder` (the outcome's caption on
    it), (H, W, 3) uint8."""
    import imageio.v2 as imageio

    path = Path(path)
    if path.suffix.lower() == ".gif":
        from PIL import Image, ImageSequence

        with Image.open(path) as image:
            frames = list(ImageSequence.Iterator(image))
            return np.asarray(frames[-1].convert("RGB"))
    last = None
    with imageio.get_reader(path, format="FFMPEG") as reader:
        for frame in reader:
            last = frame
    if last is None:
        raise InputError(path, "a video with no frames")
    return np.asarray(last)


def visual_scene_option() -> mujoco.MjvOption:
    """A scene option that draws only the visual geoms (group 0 and the hand's visual group),
    not the collision primitives."""
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    option.geomgroup[0] = option.geomgroup[builder.VISUAL_GROUP] = 1
    return option


def render_phases(
    sim: Any,
    execute: Callable[[Callable[[str], None]], T],
    phases: Sequence[str],
    azimuths_deg: Sequence[float] = (0.0, 90.0),
    size: tuple[int, int] = (320, 240),
    distance_m: float = 0.45,
    elevation_deg: float = -30.0,
) -> tuple[T, npt.NDArray[np.uint8]]:
    """Run ``execute(on_phase)`` (a trial that calls ``on_phase(name)`` at the end of each
    phase) and picture it: one row per phase in ``phases``, one column per view.

    The views look at the object's centre of mass from ``distance_m`` at ``elevation_deg``
    (negative: from above) and the given azimuths (MuJoCo's free camera). Only visual geoms
    are drawn. Returns the trial's result and the (rows·H, columns·W, 3) RGB image.
    """
    width, height = size
    renderer = mujoco.Renderer(sim.model, height=height, width=width)
    option = visual_scene_option()
    rows: list[npt.NDArray[np.uint8]] = []

    def snap(phase: str) -> None:
        if phase not in phases:
            return
        views = []
        for azimuth in azimuths_deg:
            camera = mujoco.MjvCamera()
            camera.lookat[:] = sim.object_centre()
            camera.distance, camera.azimuth, camera.elevation = distance_m, azimuth, elevation_deg
            renderer.update_scene(sim.data, camera=camera, scene_option=option)
            views.append(renderer.render().copy())
        rows.append(np.concatenate(views, axis=1))

    try:
        result = execute(snap)
    finally:
        renderer.close()
    image = np.concatenate(rows, axis=0) if rows else np.zeros((0, 0, 3), dtype=np.uint8)
    return result, image


def filmed(sim: Any, path: str | Path | None, config: VideoConfig | None,
           trial: Callable[[Callable[[str], None] | None], T], caption: Callable[[T], str]) -> T:
    """``trial(on_step)`` run as it is when ``path`` is ``None``, else filmed into ``path``
    (``on_step`` a :class:`VideoRecorder`'s, the last frames captioned ``caption(outcome)``)."""
    if path is None:
        return trial(None)
    with VideoRecorder(sim, path, config) as recorder:
        outcome = trial(recorder.step)
        recorder.finish(caption(outcome))
    return outcome


def outcome_caption(success: bool, reason: str, detail: str) -> str:
    """An outcome as a video's last caption: ``success: lifted (lift 18.6 cm)``."""
    return f"{'success' if success else 'failure'}: {reason} ({detail})"


def _mp4_writer(path: Path, fps: int) -> Any:
    """An ``imageio`` writer of H.264 (yuv420p) frames into ``path``, through the ffmpeg binary
    of ``imageio-ffmpeg`` (a context manager; each ``append_data`` is encoded at once)."""
    import imageio.v2 as imageio

    return imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                              quality=6, macro_block_size=16, ffmpeg_log_level="error")


def _write_gif(path: Path, frames: list[Any], fps: int) -> None:
    """Write Pillow images (quantised) as a looping GIF."""
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:], duration=round(1000 / fps), loop=0)
