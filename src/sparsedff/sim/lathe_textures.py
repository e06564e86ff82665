"""Ceramic glazes and turned wood (DESIGN §5): lathe textures, u around the axis, v along the
profile.

Built from the building blocks of :mod:`sparsedff.sim.textures`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import ImageDraw

from sparsedff.sim.textures import (
    RGB,
    FloatImage,
    blend,
    canvas,
    fbm,
    flat,
    from_canvas,
    grain,
    modulate,
    shade,
    soft_edge,
    speckles,
    spectral_noise,
)


@dataclass(frozen=True)
class GlazeStyle:
    """A dipped ceramic glaze.

    Attributes:
        outer: colour of the outer glaze (0–255 RGB).
        inner: colour inside the vessel.
        rim: colour of the rim band and its drips.
        speckle: colour of iron speckles.
        motifs: colours of the painted motifs on the outer wall.
        motif: ``"flowers"``, ``"leaves"`` or ``"dots"``.
        clay: colour of the unglazed foot.
        seed: randomness of every detail.
    """

    outer: RGB
    inner: RGB
    rim: RGB
    speckle: RGB
    motifs: tuple[RGB, ...]
    motif: str
    clay: RGB
    seed: int


@dataclass(frozen=True)
class LatheBands:
    """Where the parts of a vessel lie along texture v (all in [0, 1], increasing).

    ``foot`` ends the unglazed underside, ``rim`` is the top of the rim, the outer wall runs
    from ``foot`` to ``rim``, the inner wall from ``rim`` to ``floor`` and the inner floor from
    ``floor`` to 1. ``bands`` are extra v positions on the outer wall for decoration (hoops,
    stripes).
    """

    foot: float
    rim: float
    floor: float = 1.0
    bands: tuple[float, ...] = ()


def _motif(draw: ImageDraw.ImageDraw, kind: str, x: float, y: float, size: float, angle: float,
           colours: Sequence[RGB], rng: np.random.Generator) -> None:
    main = colours[int(rng.integers(0, len(colours)))]
    second = colours[int(rng.integers(0, len(colours)))]
    if kind == "flowers":
        petals = int(rng.integers(5, 9))
        for k in range(petals):
            a = angle + 2 * np.pi * k / petals
            px, py = x + 0.55 * size * np.cos(a), y + 0.55 * size * np.sin(a)
            r = 0.36 * size
            draw.ellipse((px - r, py - r, px + r, py + r), fill=main)
        r = 0.28 * size
        draw.ellipse((x - r, y - r, x + r, y + r), fill=second)
        draw.line((x, y + size * 0.9, x + size * 0.3, y + size * 2.0), fill=(60, 110, 50),
                  width=max(int(size * 0.12), 1))
    elif kind == "leaves":
        for k in range(int(rng.integers(3, 6))):
            a = angle + rng.uniform(-0.9, 0.9)
            l = size * rng.uniform(0.7, 1.2)
            ex, ey = x + l * np.cos(a), y + l * np.sin(a)
            nx, ny = -np.sin(a) * l * 0.25, np.cos(a) * l * 0.25
            mx, my = 0.5 * (x + ex), 0.5 * (y + ey)
            draw.polygon([(x, y), (mx + nx, my + ny), (ex, ey), (mx - nx, my - ny)],
                         fill=main if k % 2 else second)
            draw.line((x, y, ex, ey), fill=shade(main, 0.6), width=1)
    else:
        for _ in range(int(rng.integers(5, 12))):
            dx, dy = rng.normal(0, size * 0.6, 2)
            r = size * rng.uniform(0.1, 0.35)
            draw.ellipse((x + dx - r, y + dy - r, x + dx + r, y + dy + r),
                         fill=colours[int(rng.integers(0, len(colours)))])


def ceramic_texture(style: GlazeStyle, shape: tuple[int, int], seed_offset: int = 0) -> FloatImage:
    """(H, W, 3) float plain outer glaze of ``style`` (tint, speckles, grain), e.g. a handle."""
    rng = np.random.default_rng(style.seed + 7919 * (seed_offset + 1))
    image = modulate(flat(shape, style.outer), fbm(shape, rng, max(shape) / 3.0, 4.0), 0.06)
    image = speckles(image, rng, 0.004, style.speckle, 1.6)
    return grain(image, rng, 0.025)


def _drip_weight(vv: FloatImage, rim: float, rng: np.random.Generator) -> FloatImage:
    """(H, W) weight of a rim band of uneven width with drips running both ways along v."""
    h, w = vv.shape
    rim_dist = np.abs(vv - rim)
    width = 0.045 + 0.02 * spectral_noise((h, w), rng, (1e9, w / 10))
    columns = np.arange(w)
    drips = np.zeros((h, w))
    for _ in range(int(rng.integers(9, 15))):
        x = rng.uniform(0, w)
        half = rng.uniform(0.006, 0.016) * w
        length = rng.uniform(0.04, 0.16)
        dx = np.abs((columns - x + w / 2) % w - w / 2)
        tip = length * np.sqrt(np.clip(1.0 - (dx / half) ** 2, 0.0, 1.0))
        drips = np.maximum(drips, soft_edge(rim_dist - (width + tip[None, :]), 0.004)
                           * (dx < half)[None, :])
    return np.maximum(soft_edge(rim_dist - width, 0.004), drips)


def _medallion(vv: FloatImage, floor: float, rng: np.random.Generator) -> FloatImage:
    """(H, W) weight of an irregular star with a ring on the inner floor (v > ``floor``)."""
    h, w = vv.shape
    u = (np.arange(w) + 0.5) / w
    span = max(1.0 - floor, 1e-3)
    lobes = int(rng.integers(5, 8))
    wobble = 0.15 * spectral_noise((1, w), rng, (1.0, w / 6))[0]
    edge = 1.0 - span * (0.55 + 0.25 * np.cos(2 * np.pi * lobes * u + rng.uniform(0, 6.3)) + wobble)
    star = soft_edge(edge[None, :] - vv, 0.004)
    ring = soft_edge(np.abs(vv - (1.0 - 0.95 * span)) - 0.05 * span, 0.003)
    return np.maximum(star, ring) * (vv > floor)


def glaze_texture(style: GlazeStyle, bands: LatheBands, shape: tuple[int, int]) -> FloatImage:
    """(H, W, 3) float texture of a glazed vessel lathe (u around, v along the profile).

    The unglazed foot (v < ``bands.foot``), the outer glaze with a few large painted motifs,
    a rim band of uneven width with drips running down both sides, wavy stripes at
    ``bands.bands``, the inner glaze, iron speckles and pinhole grain. Returned as float so
    callers can paint decals before :func:`~sparsedff.sim.textures.to_uint8`.
    """
    rng = np.random.default_rng(style.seed)
    h, w = shape
    v = 1.0 - (np.arange(h) + 0.5) / h
    vv = np.broadcast_to(v[:, None], shape)
    outer = modulate(flat(shape, style.outer), fbm(shape, rng, w / 4, 4.0), 0.06)
    inner = modulate(flat(shape, style.inner), fbm(shape, rng, w / 4, 4.0), 0.05)
    image = np.where((vv > bands.rim)[..., None], inner, outer)
    for band in bands.bands:
        wave = band + 0.008 * np.sin(2 * np.pi * np.arange(w) / w * rng.integers(2, 5)
                                     + rng.uniform(0, 6.3))
        image = blend(image, style.rim, soft_edge(np.abs(vv - wave[None, :]) - 0.006, 0.003))
    pil, draw = canvas(image)
    inner_span = max(bands.floor - bands.rim, 1e-3)
    outer_span = max(bands.rim - bands.foot, 1e-3)
    places = [bands.foot + outer_span * rng.uniform(0.3, 0.65) for _ in range(rng.integers(5, 8))]
    places += [bands.rim + inner_span * rng.uniform(0.35, 0.7) for _ in range(rng.integers(3, 5))]
    for v_place in places:
        x = rng.uniform(0, w)
        size = rng.uniform(0.05, 0.09) * w * 0.5
        seed = int(rng.integers(0, 2**31))
        angle = rng.uniform(0, 2 * np.pi)
        for dx in (-w, 0, w):
            _motif(draw, style.motif, x + dx, (1.0 - v_place) * h, size, angle, style.motifs,
                   np.random.default_rng(seed))
    image = from_canvas(pil)
    rim = modulate(flat(shape, style.rim), fbm(shape, rng, 40.0, 2.0), 0.1)
    image = blend(image, rim, _drip_weight(vv, bands.rim, rng))
    image = blend(image, style.motifs[0], _medallion(vv, bands.floor, rng))
    clay = modulate(flat(shape, style.clay), fbm(shape, rng, 30.0, 1.5), 0.12)
    foot_edge = bands.foot + 0.006 * spectral_noise(shape, rng, (1e9, 40.0))
    image = np.where((vv < foot_edge)[..., None], clay, image)
    image = speckles(image, rng, 0.004, style.speckle, 1.6)
    return grain(image, rng, 0.025)


def wood_texture(seed: int, bands: LatheBands, shape: tuple[int, int], staves: int = 14,
                 wood: RGB = (150, 96, 52), hoop: RGB = (55, 55, 60)) -> FloatImage:
    """(H, W, 3) float texture of a barrel mug: staves of uneven width and tint with long
    grain and knots, dark joints, metal hoops with rivets at ``bands.bands``, darker inside."""
    rng = np.random.default_rng(seed)
    h, w = shape
    v = 1.0 - (np.arange(h) + 0.5) / h
    vv = np.broadcast_to(v[:, None], shape)
    edges = np.cumsum(rng.uniform(0.6, 1.4, staves))
    edges = np.concatenate([[0.0], edges / edges[-1] * w])
    column = np.arange(w) + 0.5
    stave = np.clip(np.searchsorted(edges, column) - 1, 0, staves - 1)
    tints = rng.uniform(0.78, 1.18, staves)
    image = flat(shape, wood) * tints[stave][None, :, None]
    streaks = spectral_noise(shape, rng, (60.0, 2.0)) + 0.5 * spectral_noise(shape, rng, (8, 1.5))
    image = modulate(image, streaks, 0.12)
    image = modulate(image, fbm(shape, rng, w / 6, 6.0), 0.08)
    pil, draw = canvas(image)
    for _ in range(int(rng.integers(6, 11))):
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        for ring in range(4, 0, -1):
            rx, ry = ring * 2.2, ring * 4.5
            draw.ellipse((x - rx, y - ry, x + rx, y + ry),
                         fill=shade(wood, 0.45 + 0.12 * (ring % 2)))
    image = from_canvas(pil)
    joint = np.min(np.abs(column[None, :] - edges[:, None]), axis=0)
    image = modulate(image, np.broadcast_to(-(joint < 1.5).astype(float), shape), 0.55)
    inside = vv > bands.rim
    image = np.where(inside[..., None], image * 0.72, image)
    image = np.where((vv < bands.foot)[..., None], image * 0.8, image)
    for band in bands.bands:
        metal = modulate(flat(shape, hoop), spectral_noise(shape, rng, (1.5, 30.0)), 0.2)
        weight = soft_edge(np.abs(vv - band) - 0.035, 0.004)
        image = blend(image, metal, weight)
        for x in rng.uniform(0, w, int(rng.integers(8, 14))):
            image = blend(image, (200, 200, 190),
                          soft_edge(np.hypot((column[None, :] - x) / 2.5,
                                              (vv - band) * h / 2.5) - 1.0, 0.4))
    return grain(image, rng, 0.03)
