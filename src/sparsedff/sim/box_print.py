"""Cracker box print (DESIGN §5): the six faces of a printed cardboard box.

Built from the building blocks of :mod:`sparsedff.sim.textures`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from sparsedff.sim.textures import (
    RGB,
    FloatImage,
    UInt8Image,
    canvas,
    fbm,
    flat,
    font,
    from_canvas,
    grain,
    modulate,
    random_words,
    shade,
    to_uint8,
)


# ----------------------------------------------------------------------------------------------
# print helpers


def _text_block(draw: ImageDraw.ImageDraw, rng: np.random.Generator,
                box: tuple[float, float, float, float], size: int, ink: RGB,
                spacing: float = 1.45) -> None:
    """Fill ``box`` (x0, y0, x1, y1) with left-aligned lines of small random words."""
    x0, y0, x1, y1 = box
    f = font(size)
    y = y0
    while y + size <= y1:
        words = random_words(rng, 12)
        line = ""
        for word in words.split():
            trial = f"{line} {word}".strip()
            if f.getlength(trial) > (x1 - x0) * rng.uniform(0.75, 1.0):
                break
            line = trial
        draw.text((x0, y), line.lower() if rng.random() < 0.7 else line, font=f, fill=ink)
        y += size * spacing


def _barcode(draw: ImageDraw.ImageDraw, rng: np.random.Generator,
             box: tuple[float, float, float, float]) -> None:
    x0, y0, x1, y1 = box
    draw.rectangle(box, fill=(250, 250, 250))
    x = x0 + 3
    while x < x1 - 4:
        w = float(rng.choice([1.0, 1.0, 2.0, 3.0]))
        draw.rectangle((x, y0 + 3, x + w - 1, y1 - 8), fill=(10, 10, 10))
        x += w + float(rng.choice([1.0, 2.0, 2.0, 3.0]))
    draw.text((0.5 * (x0 + x1), y1 - 1), "".join(str(d) for d in rng.integers(0, 10, 12)),
              font=font(max(int((y1 - y0) * 0.16), 5)), fill=(10, 10, 10), anchor="md")


def _star(draw: ImageDraw.ImageDraw, centre: tuple[float, float], outer: float, inner: float,
          points: int, angle: float, fill: RGB, outline: RGB | None = None) -> None:
    k = np.arange(2 * points)
    radius = np.where(k % 2 == 0, outer, inner)
    phi = angle + np.pi * k / points
    xy = [(centre[0] + r * np.cos(p), centre[1] + r * np.sin(p)) for r, p in zip(radius, phi,
                                                                                 strict=True)]
    draw.polygon(xy, fill=fill, outline=outline)


def _rotated_square(centre: tuple[float, float], half: float, angle: float,
                    aspect: float = 1.0) -> list[tuple[float, float]]:
    c, s = np.cos(angle), np.sin(angle)
    corners = [(-half, -half * aspect), (half, -half * aspect), (half, half * aspect),
               (-half, half * aspect)]
    return [(centre[0] + c * x - s * y, centre[1] + s * x + c * y) for x, y in corners]


# ----------------------------------------------------------------------------------------------
# cracker boxes


@dataclass(frozen=True)
class BoxPrint:
    """The print design of one cracker box.

    Attributes:
        brand: big logo word on the front.
        base: background colour (0–255 RGB) of the cardboard print.
        accent: banner and badge colour.
        ink: dark colour of outlines and small text.
        cracker: colour of the crackers in the product photo.
        round_crackers: round instead of square crackers.
        seed: randomness of the layout and detail.
    """

    brand: str
    base: RGB
    accent: RGB
    ink: RGB
    cracker: RGB
    round_crackers: bool
    seed: int


def _cardboard(shape: tuple[int, int], colour: RGB, rng: np.random.Generator) -> FloatImage:
    h, w = shape
    image = flat(shape, colour)
    ramp = np.linspace(-1.0, 1.0, h)[:, None] * 0.6 + np.linspace(-1.0, 1.0, w)[None, :] * 0.4
    image = modulate(image, ramp + 0.6 * fbm(shape, rng, max(h, w) / 3, 8.0), 0.07)
    return image


def _crackers(draw: ImageDraw.ImageDraw, rng: np.random.Generator,
              box: tuple[float, float, float, float], colour: RGB, round_: bool,
              count: int) -> None:
    """A pile of crackers (square with docking holes, or round) filling ``box``."""
    x0, y0, x1, y1 = box
    size = 0.16 * min(x1 - x0, (y1 - y0) * 1.6)
    for _ in range(count):
        cx = rng.uniform(x0 + size, x1 - size)
        cy = rng.uniform(y0 + size, y1 - size * 0.8)
        half = size * rng.uniform(0.42, 0.6)
        angle = rng.uniform(0, np.pi)
        tint = shade(colour, rng.uniform(0.8, 1.12))
        edge = shade(colour, 0.6)
        if round_:
            draw.ellipse((cx - half, cy - half * 0.85, cx + half, cy + half * 0.85), fill=tint,
                         outline=edge, width=2)
            holes = [(cx + half * 0.45 * np.cos(a), cy + half * 0.38 * np.sin(a))
                     for a in np.linspace(0, 2 * np.pi, 7)[:-1] + angle]
            holes.append((cx, cy))
        else:
            draw.polygon(_rotated_square((cx, cy), half, angle, 0.9), fill=tint, outline=edge)
            c, s = np.cos(angle), np.sin(angle)
            holes = [(cx + c * i * half * 0.5 - s * j * half * 0.45,
                      cy + s * i * half * 0.5 + c * j * half * 0.45)
                     for i in (-1, 0, 1) for j in (-1, 0, 1)]
        hole = max(size * 0.03, 1.0)
        for hx, hy in holes:
            draw.ellipse((hx - hole, hy - hole, hx + hole, hy + hole), fill=shade(colour, 0.55))
        for _ in range(int(rng.integers(3, 9))):
            sx, sy = cx + rng.uniform(-half, half) * 0.7, cy + rng.uniform(-half, half) * 0.7
            draw.ellipse((sx - 1, sy - 1, sx + 1, sy + 1), fill=(250, 245, 230))


def _box_front(style: BoxPrint, shape: tuple[int, int], rng: np.random.Generator) -> FloatImage:
    h, w = shape
    image = _cardboard(shape, style.base, rng)
    pil, draw = canvas(image)
    cx, cy = w * rng.uniform(0.4, 0.6), h * rng.uniform(0.22, 0.3)
    for k in range(18):
        a0 = 2 * np.pi * k / 18 + rng.uniform(-0.05, 0.05)
        a1 = a0 + np.pi / 18 * rng.uniform(0.6, 1.2)
        far = 2.0 * max(w, h)
        draw.polygon([(cx, cy), (cx + far * np.cos(a0), cy + far * np.sin(a0)),
                      (cx + far * np.cos(a1), cy + far * np.sin(a1))],
                     fill=shade(style.base, 1.12))
    band = (w * 0.04, h * 0.08, w * 0.96, h * 0.34)
    draw.rounded_rectangle(band, radius=h * 0.05, fill=style.accent, outline=style.ink, width=3)
    size = int(min(h * 0.14, w * 1.5 / max(len(style.brand), 1)))
    draw.text((0.5 * w, 0.21 * h), style.brand, font=font(size), fill=(255, 255, 255),
              stroke_width=max(size // 12, 2), stroke_fill=style.ink, anchor="mm")
    draw.text((0.5 * w, 0.385 * h), random_words(rng, 2), font=font(int(h * 0.045)),
              fill=(255, 255, 255), stroke_width=1, stroke_fill=style.ink, anchor="mm")
    photo = (w * 0.06, h * 0.45, w * 0.94, h * 0.86)
    draw.ellipse(photo, fill=shade(style.accent, 0.85), outline=(255, 255, 255), width=4)
    _crackers(draw, rng, photo, style.cracker, style.round_crackers, 14)
    badge = (w * rng.choice([0.2, 0.8]), h * 0.47)
    _star(draw, badge, w * 0.13, w * 0.1, 14, rng.uniform(0, 1), (255, 230, 40), style.ink)
    draw.text(badge, rng.choice(["NEW!", "50%", "BIG", "XL"]), font=font(int(w * 0.06)),
              fill=style.ink, anchor="mm")
    draw.rectangle((0, h * 0.9, w, h), fill=shade(style.base, 0.55))
    draw.text((0.5 * w, 0.95 * h), f"NET WT {rng.integers(7, 16)}.{rng.integers(0, 9)} OZ",
              font=font(int(h * 0.035)), fill=(255, 255, 255), anchor="mm")
    return from_canvas(pil)


def _nutrition_table(draw: ImageDraw.ImageDraw, rng: np.random.Generator,
                     box: tuple[float, float, float, float]) -> None:
    x0, y0, x1, y1 = box
    draw.rectangle(box, fill=(252, 252, 248), outline=(0, 0, 0), width=2)
    size = max(int((x1 - x0) * 0.09), 6)
    draw.text((x0 + 4, y0 + 3), "Nutrition Facts", font=font(size), fill=(0, 0, 0))
    y = y0 + size * 1.6
    while y < y1 - size:
        thick = 3 if rng.random() < 0.15 else 1
        draw.line((x0 + 3, y, x1 - 3, y), fill=(0, 0, 0), width=thick)
        small = max(int(size * 0.6), 5)
        draw.text((x0 + 5, y + 2), random_words(rng, 2).title(), font=font(small), fill=(0, 0, 0))
        draw.text((x1 - 5, y + 2), f"{rng.integers(0, 40)}%", font=font(small), fill=(0, 0, 0),
                  anchor="ra")
        y += small * 1.6


def _box_back(style: BoxPrint, shape: tuple[int, int], rng: np.random.Generator) -> FloatImage:
    h, w = shape
    image = _cardboard(shape, style.base, rng)
    pil, draw = canvas(image)
    draw.text((0.5 * w, 0.07 * h), style.brand, font=font(int(h * 0.07)), fill=style.accent,
              stroke_width=2, stroke_fill=style.ink, anchor="mm")
    panel = (w * 0.06, h * 0.14, w * 0.62, h * 0.62)
    draw.rounded_rectangle(panel, radius=w * 0.04, fill=(255, 250, 235), outline=style.ink, width=2)
    _text_block(draw, rng, (panel[0] + 8, panel[1] + 8, panel[2] - 8, panel[3] - 8),
                max(int(h * 0.022), 6), style.ink)
    dish = (w * 0.66, h * 0.16, w * 0.95, h * 0.4)
    draw.ellipse(dish, fill=(245, 245, 245), outline=style.ink, width=2)
    _crackers(draw, rng, dish, style.cracker, style.round_crackers, 5)
    _nutrition_table(draw, rng, (w * 0.62, h * 0.45, w * 0.95, h * 0.88))
    _text_block(draw, rng, (w * 0.06, h * 0.66, w * 0.55, h * 0.8), max(int(h * 0.026), 6),
                (255, 255, 255))
    _barcode(draw, rng, (w * 0.08, h * 0.82, w * 0.42, h * 0.95))
    return from_canvas(pil)


def _box_side(style: BoxPrint, shape: tuple[int, int], rng: np.random.Generator,
              logo: bool) -> FloatImage:
    h, w = shape
    image = _cardboard(shape, style.base, rng)
    pil, draw = canvas(image)
    if logo:
        strip = Image.new("RGB", (h, w), style.accent)
        sdraw = ImageDraw.Draw(strip)
        sdraw.text((h * 0.5, w * 0.5), style.brand, font=font(int(w * 0.5)), fill=(255, 255, 255),
                   stroke_width=2, stroke_fill=style.ink, anchor="mm")
        pil.paste(strip.rotate(90, expand=True).crop((0, int(h * 0.05), w, int(h * 0.55))),
                  (0, int(h * 0.05)))
        panel = (w * 0.08, h * 0.6, w * 0.92, h * 0.95)
        draw.rectangle(panel, fill=(255, 250, 235), outline=style.ink)
        _text_block(draw, rng, (panel[0] + 4, panel[1] + 4, panel[2] - 4, panel[3] - 4),
                    max(int(w * 0.07), 5), style.ink)
    else:
        _nutrition_table(draw, rng, (w * 0.08, h * 0.05, w * 0.92, h * 0.62))
        _barcode(draw, rng, (w * 0.1, h * 0.7, w * 0.9, h * 0.9))
    return from_canvas(pil)


def _box_flap(style: BoxPrint, shape: tuple[int, int], rng: np.random.Generator,
              opening: bool) -> FloatImage:
    h, w = shape
    image = _cardboard(shape, shade(style.base, 0.92), rng)
    pil, draw = canvas(image)
    y = h * rng.uniform(0.3, 0.45)
    for x in np.arange(0, w, 10):
        draw.line((x, y, x + 5, y), fill=style.ink, width=2)
    if opening:
        draw.text((w * 0.5, h * 0.68), "OPEN HERE", font=font(int(h * 0.2)), fill=(255, 255, 255),
                  stroke_width=1, stroke_fill=style.ink, anchor="mm")
        for x in (w * 0.15, w * 0.85):
            draw.polygon([(x - 8, h * 0.6), (x + 8, h * 0.6), (x, h * 0.8)], fill=style.accent)
    else:
        draw.text((w * 0.08, h * 0.7), f"LOT {rng.integers(1000, 9999)}  {random_words(rng, 2)}",
                  font=font(int(h * 0.12)), fill=style.ink)
    return from_canvas(pil)


def cracker_box_faces(style: BoxPrint, size_m: tuple[float, float, float],
                      px_per_m: float = 2400.0) -> dict[str, UInt8Image]:
    """Printed faces of a cracker box standing on its ``-z`` face.

    Args:
        style: the print design.
        size_m: (x, y, z) outer size, metres; the large faces are x × z, the narrow sides y × z.
        px_per_m: texture resolution.

    Returns:
        (H, W, 3) uint8 images, each reading upright from outside, keyed ``front`` (the −y
        face), ``back`` (+y), ``right`` (+x), ``left`` (−x), ``top`` (+z), ``bottom`` (−z).
    """
    rng = np.random.default_rng(style.seed)
    sx, sy, sz = (max(int(round(s * px_per_m)), 16) for s in size_m)
    faces = {
        "front": _box_front(style, (sz, sx), rng),
        "back": _box_back(style, (sz, sx), rng),
        "right": _box_side(style, (sz, sy), rng, logo=True),
        "left": _box_side(style, (sz, sy), rng, logo=False),
        "top": _box_flap(style, (sy, sx), rng, opening=True),
        "bottom": _box_flap(style, (sy, sx), rng, opening=False),
    }
    return {name: to_uint8(grain(image, rng, 0.03)) for name, image in faces.items()}
