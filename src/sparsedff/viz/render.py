"""Offscreen pictures of coloured point clouds (matplotlib's Agg backend; no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

#: Default view of a tabletop cloud: from above the front-left corner, like the paper's figures.
ELEVATION_DEG, AZIMUTH_DEG = 35.0, -60.0


def cloud_image(
    points: npt.ArrayLike,
    colors: npt.ArrayLike,
    title: str = "",
    size: tuple[int, int] = (480, 400),
    point_size: float = 3.0,
    elevation_deg: float = ELEVATION_DEG,
    azimuth_deg: float = AZIMUTH_DEG,
    overlay: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
) -> npt.NDArray[np.uint8]:
    """An (H, W, 3) uint8 image of (N, 3) world points with (N, 3) RGB colours in [0, 1].

    Equal axis scales, axes hidden, the points sorted far to near for the view. ``overlay`` =
    (M, 3) points and (M, 3) colours drawn on top, larger (pruned points, hand points).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(colors, dtype=np.float64).reshape(-1, 3)
    width, height = size
    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 0.93 if title else 1), projection="3d")
    everything = p if overlay is None else np.vstack([p, np.asarray(overlay[0]).reshape(-1, 3)])
    if len(everything):
        centre = (everything.max(0) + everything.min(0)) / 2
        half = max(float((everything.max(0) - everything.min(0)).max()) / 2, 1e-3)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1), zoom=1.2)
    ax.view_init(elev=elevation_deg, azim=azimuth_deg)
    ax.set_axis_off()
    if len(p):
        el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
        toward_viewer = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        order = np.argsort(p @ toward_viewer)
        ax.scatter(p[order, 0], p[order, 1], p[order, 2], c=c[order], s=point_size, depthshade=False, linewidths=0)
    if overlay is not None and len(np.asarray(overlay[0])):
        q = np.asarray(overlay[0], dtype=np.float64).reshape(-1, 3)
        ax.scatter(q[:, 0], q[:, 1], q[:, 2], c=np.asarray(overlay[1]).reshape(-1, 3), s=3 * point_size,
                   depthshade=False, linewidths=0)
    if title:
        fig.suptitle(title, fontsize=10, y=0.99)
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return image


#: Gap between the source and the target cloud when they are shown side by side, metres.
SIDE_GAP_M = 0.1


def side_by_side(clouds: dict[str, npt.NDArray[np.float64]], gap_m: float = SIDE_GAP_M) -> dict[str, npt.NDArray[np.float64]]:
    """Per cloud ((N, 3) world points, by name), the (3,) shift along world x that puts the
    clouds side by side in the order given (source first), ``gap_m`` apart."""
    out, x0 = {}, 0.0
    for name, points in clouds.items():
        lo, hi = points.min(0), points.max(0)
        out[name] = np.array([x0 - lo[0], 0.0, 0.0])
        x0 += float(hi[0] - lo[0]) + gap_m
    return out


def grid(images: Sequence[npt.NDArray[np.uint8]], columns: int) -> npt.NDArray[np.uint8]:
    """Tile equally sized (H, W, 3) images row by row (missing cells white)."""
    if not images:
        raise ValueError("no images")
    h, w = images[0].shape[:2]
    rows = -(-len(images) // columns)
    out = np.full((rows * h, columns * w, 3), 255, dtype=np.uint8)
    for i, image in enumerate(images):
        r, c = divmod(i, columns)
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = image[:h, :w]
    return out


def png_bytes(image: npt.NDArray[np.uint8]) -> bytes:
    """An (H, W, 3) uint8 picture encoded as PNG."""
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", optimize=True)
    return buffer.getvalue()


def png_data_uri(image: npt.NDArray[np.uint8]) -> str:
    """An (H, W, 3) uint8 picture as a ``data:image/png;base64,…`` URI, for pages that need no other file."""
    import base64

    return "data:image/png;base64," + base64.b64encode(png_bytes(image)).decode()


def save_png(image: npt.NDArray[np.uint8], path: Path) -> Path:
    """Write an (H, W, 3) uint8 picture as a PNG, atomically (never a half-written file)."""
    from sparsedff.atomic import write_bytes

    write_bytes(Path(path), png_bytes(image))
    return Path(path)
