"""Raster helpers shared by the simulator's videos (:mod:`sparsedff.sim.video`) and the
pictures (:mod:`sparsedff.viz`): a caption written on an (H, W, 3) uint8 picture."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def caption(frame: npt.NDArray[np.uint8], text: str, background: tuple[int, int, int] = (0, 0, 0),
            ink: tuple[int, int, int] = (255, 255, 255)) -> npt.NDArray[np.uint8]:
    """A copy of the (H, W, 3) picture ``frame`` with ``text`` at its top left, in ``ink`` on a
    band of ``background`` (the font scaled to the picture's height)."""
    from PIL import Image, ImageDraw, ImageFont

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default(size=max(12, frame.shape[0] // 24))
    left, top, right, bottom = draw.textbbox((10, 8), text, font=font)
    draw.rectangle((left - 6, top - 4, right + 6, bottom + 4), fill=background)
    draw.text((10, 8), text, fill=ink, font=font)
    return np.asarray(image)
