"""Procedural textures for the simulated object library (DESIGN §5).

Every generator is a pure function of its arguments and an integer seed, returns an
(H, W, 3) uint8 RGB image with row 0 at the top (texture v = 1), and mixes structure at several
scales: large shapes a few centimetres across (panels, logos, motifs, colour patches), medium
detail (text, crackers, drips, fur clumps) and fine grain (print noise, speckles, fibres). The
large, non-repeating elements are what make one place on an object look different from another,
which dense image features need; pure periodic patterns are avoided.

Building blocks:

* :func:`spectral_noise` / :func:`fbm`: band-limited Gaussian noise made in the Fourier domain,
  periodic in both directions, so a texture wrapped around a lathe has no seam in its noise.
* :func:`paint_disc`, :func:`paint_segment`, :func:`project_decal`: paint in 3-D through the
  (H, W, 3) surface point under every texel (:meth:`sparsedff.sim.objects.geometry.Lathe.texels`),
  so eyes, faces and logos come out undistorted on curved surfaces.
* PIL drawing for print (text, panels, barcodes) in texture space.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont

FloatImage = npt.NDArray[np.float64]
UInt8Image = npt.NDArray[np.uint8]
RGB = tuple[int, int, int]

_WORDS = (
    "BAKED", "WHOLE", "GRAIN", "ORIGINAL", "CHEESE", "SNACK", "CRACKERS", "FAMILY", "SIZE",
    "NEW", "RECIPE", "REAL", "TASTY", "ZESTY", "SEA", "SALT", "LIGHT", "CRISP", "GOLDEN", "OVEN",
    "FRESH", "MADE", "WITH", "FLOUR", "WHEAT", "RYE", "HERB", "ONION", "BUTTER", "THIN", "SERVE",
    "ENJOY", "KEEP", "DRY", "STORE", "COOL", "PLACE", "BEST", "BEFORE", "PER", "SERVING",
)


# ----------------------------------------------------------------------------------------------
# noise and colour helpers


def spectral_noise(shape: tuple[int, int], rng: np.random.Generator,
                   wavelength_px: float | tuple[float, float]) -> FloatImage:
    """(H, W) smooth Gaussian noise with blobs about ``wavelength_px`` across; zero mean, unit
    standard deviation, periodic in both image directions.

    ``wavelength_px`` may be a (rows, columns) pair for streaky, anisotropic noise.
    """
    h, w = shape
    lam_r, lam_c = (wavelength_px, wavelength_px) if np.isscalar(wavelength_px) else wavelength_px
    white = rng.standard_normal((h, w))
    fr = np.fft.fftfreq(h)[:, None]
    fc = np.fft.rfftfreq(w)[None, :]
    sigma_r, sigma_c = float(lam_r) / 4.0, float(lam_c) / 4.0
    gain = np.exp(-2.0 * np.pi**2 * ((fr * sigma_r) ** 2 + (fc * sigma_c) ** 2))
    field = np.fft.irfft2(np.fft.rfft2(white) * gain, s=(h, w))
    field -= field.mean()
    std = field.std()
    return field / std if std > 0 else field


def fbm(shape: tuple[int, int], rng: np.random.Generator, largest_px: float,
        smallest_px: float = 2.0, gain: float = 0.55) -> FloatImage:
    """(H, W) fractal noise: octaves from ``largest_px`` down to ``smallest_px`` wavelength,
    each ``gain`` times weaker; unit standard deviation."""
    total = np.zeros(shape)
    weight, lam = 1.0, float(largest_px)
    while lam >= smallest_px:
        total += weight * spectral_noise(shape, rng, lam)
        weight *= gain
        lam /= 2.0
    return total / total.std()


def rgb(colour: Sequence[float]) -> FloatImage:
    """(3,) float colour in [0, 1] from 0–255 components."""
    return np.asarray(colour, dtype=np.float64) / 255.0


def flat(shape: tuple[int, int], colour: Sequence[float]) -> FloatImage:
    """(H, W, 3) float image of one 0–255 colour."""
    return np.broadcast_to(rgb(colour), (*shape, 3)).copy()


def modulate(image: FloatImage, field: FloatImage, strength: float) -> FloatImage:
    """Brighten/darken (H, W, 3) ``image`` by ``1 + strength · field`` (H, W)."""
    return image * (1.0 + strength * field)[..., None]


def blend(image: FloatImage, colour: Sequence[float] | FloatImage,
          weight: FloatImage) -> FloatImage:
    """Alpha-blend a 0–255 colour (3,) or a float (H, W, 3) image over ``image`` with (H, W)
    ``weight`` in [0, 1]."""
    top = rgb(colour) if np.ndim(colour) == 1 else np.asarray(colour)
    w = np.clip(weight, 0.0, 1.0)[..., None]
    return image * (1.0 - w) + top * w


def to_uint8(image: FloatImage) -> UInt8Image:
    """(H, W, 3) float image in [0, 1] → contiguous uint8."""
    return np.ascontiguousarray(np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8))


def grain(image: FloatImage, rng: np.random.Generator, strength: float = 0.035) -> FloatImage:
    """Add per-pixel and two-pixel noise (print grain, glaze pinholes) to an (H, W, 3) image."""
    shape = image.shape[:2]
    fine = rng.standard_normal(shape) * 0.6 + spectral_noise(shape, rng, 2.5) * 0.8
    return modulate(image, fine, strength)


def speckles(image: FloatImage, rng: np.random.Generator, density: float,
             colour: Sequence[float], max_radius_px: float = 2.0,
             opacity: float = 0.85) -> FloatImage:
    """Scatter soft round speckles (about ``density`` per pixel) of a 0–255 colour."""
    h, w = image.shape[:2]
    count = int(density * h * w)
    canvas = Image.new("L", (w, h), 0)
    draw = ImageDraw.Draw(canvas)
    xs = rng.uniform(0, w, count)
    ys = rng.uniform(0, h, count)
    rs = rng.uniform(0.5, max_radius_px, count)
    alphas = rng.uniform(0.4, 1.0, count)
    for x, y, r, a in zip(xs, ys, rs, alphas, strict=True):
        draw.ellipse((x - r, y - r, x + r, y + r), fill=int(255 * a))
    weight = np.asarray(canvas, dtype=np.float64) / 255.0 * opacity
    return blend(image, colour, weight)


# ----------------------------------------------------------------------------------------------
# 3-D decals on lathe textures


def soft_edge(signed: FloatImage, softness: float) -> FloatImage:
    """Weight 1 where ``signed`` ≤ −softness/2, 0 where ≥ +softness/2, linear in between."""
    return np.clip(0.5 - signed / max(softness, 1e-9), 0.0, 1.0)


def paint_disc(image: FloatImage, texels: FloatImage, centre: Sequence[float], radius: float,
               colour: Sequence[float], softness: float = 0.0015,
               scale: Sequence[float] = (1.0, 1.0, 1.0)) -> FloatImage:
    """Paint a ball of ``radius`` metres around ``centre`` (3,) onto the texels inside it.

    ``texels`` (H, W, 3) are the surface points under the texels; ``scale`` (3,) stretches the
    ball into an ellipsoid (distances are divided by it per axis).
    """
    d = (texels - np.asarray(centre)) / np.asarray(scale)
    dist = np.linalg.norm(d, axis=-1)
    return blend(image, colour, soft_edge(dist - radius, softness))


def paint_segment(image: FloatImage, texels: FloatImage, start: Sequence[float],
                  end: Sequence[float], half_width: float, colour: Sequence[float],
                  softness: float = 0.001) -> FloatImage:
    """Paint a capsule of ``half_width`` metres around the segment ``start``–``end`` (3,)."""
    a = np.asarray(start, dtype=np.float64)
    ab = np.asarray(end, dtype=np.float64) - a
    t = np.clip(((texels - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    dist = np.linalg.norm(texels - (a + t[..., None] * ab), axis=-1)
    return blend(image, colour, soft_edge(dist - half_width, softness))


def project_decal(image: FloatImage, texels: FloatImage, decal: FloatImage,
                  centre: Sequence[float], right: Sequence[float], up: Sequence[float],
                  size_m: tuple[float, float], mask: npt.NDArray[np.bool_] | None = None,
                  depth_m: float = 0.01) -> FloatImage:
    """Project an RGBA ``decal`` (h, w, 4) float image onto the surface like a transfer sticker.

    The decal's rectangle of ``size_m`` (width, height) is centred at ``centre`` (3,) in the
    plane spanned by ``right`` and ``up`` (3,), facing ``right × up``; texels within ``depth_m``
    behind that plane (and where ``mask`` (H, W) is true) receive it.
    """
    r = np.asarray(right, dtype=np.float64)
    u = np.asarray(up, dtype=np.float64)
    r /= np.linalg.norm(r)
    u /= np.linalg.norm(u)
    normal = np.cross(r, u)
    d = texels - np.asarray(centre)
    s = d @ r / size_m[0] + 0.5
    t = d @ u / size_m[1] + 0.5
    inside = (s >= 0) & (s < 1) & (t >= 0) & (t < 1) & (d @ normal > -depth_m)
    if mask is not None:
        inside &= mask
    h, w = decal.shape[:2]
    col = np.clip((s * w).astype(int), 0, w - 1)
    row = np.clip(((1.0 - t) * h).astype(int), 0, h - 1)
    sampled = decal[row, col]
    alpha = np.where(inside, sampled[..., 3], 0.0)
    return blend(image, sampled[..., :3], alpha)


# ----------------------------------------------------------------------------------------------
# drawing helpers (texture space)


@lru_cache(maxsize=64)
def font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's bundled scalable font at ``size`` pixels."""
    return ImageFont.load_default(size=max(int(size), 4))


def _canvas(image: FloatImage) -> tuple[Image.Image, ImageDraw.ImageDraw]:
    pil = Image.fromarray(to_uint8(image))
    return pil, ImageDraw.Draw(pil)


def _back(pil: Image.Image) -> FloatImage:
    return np.asarray(pil.convert("RGB"), dtype=np.float64) / 255.0


def random_words(rng: np.random.Generator, count: int) -> str:
    """``count`` words from a fixed packaging vocabulary, space separated."""
    return " ".join(_WORDS[int(i)] for i in rng.integers(0, len(_WORDS), count))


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


def _shade(colour: RGB, factor: float) -> RGB:
    return tuple(int(np.clip(c * factor, 0, 255)) for c in colour)  # type: ignore[return-value]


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
        tint = _shade(colour, rng.uniform(0.8, 1.12))
        edge = _shade(colour, 0.6)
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
            draw.ellipse((hx - hole, hy - hole, hx + hole, hy + hole), fill=_shade(colour, 0.55))
        for _ in range(int(rng.integers(3, 9))):
            sx, sy = cx + rng.uniform(-half, half) * 0.7, cy + rng.uniform(-half, half) * 0.7
            draw.ellipse((sx - 1, sy - 1, sx + 1, sy + 1), fill=(250, 245, 230))


def _box_front(style: BoxPrint, shape: tuple[int, int], rng: np.random.Generator) -> FloatImage:
    h, w = shape
    image = _cardboard(shape, style.base, rng)
    pil, draw = _canvas(image)
    cx, cy = w * rng.uniform(0.4, 0.6), h * rng.uniform(0.22, 0.3)
    for k in range(18):
        a0 = 2 * np.pi * k / 18 + rng.uniform(-0.05, 0.05)
        a1 = a0 + np.pi / 18 * rng.uniform(0.6, 1.2)
        far = 2.0 * max(w, h)
        draw.polygon([(cx, cy), (cx + far * np.cos(a0), cy + far * np.sin(a0)),
                      (cx + far * np.cos(a1), cy + far * np.sin(a1))],
                     fill=_shade(style.base, 1.12))
    band = (w * 0.04, h * 0.08, w * 0.96, h * 0.34)
    draw.rounded_rectangle(band, radius=h * 0.05, fill=style.accent, outline=style.ink, width=3)
    size = int(min(h * 0.14, w * 1.5 / max(len(style.brand), 1)))
    draw.text((0.5 * w, 0.21 * h), style.brand, font=font(size), fill=(255, 255, 255),
              stroke_width=max(size // 12, 2), stroke_fill=style.ink, anchor="mm")
    draw.text((0.5 * w, 0.385 * h), random_words(rng, 2), font=font(int(h * 0.045)),
              fill=(255, 255, 255), stroke_width=1, stroke_fill=style.ink, anchor="mm")
    photo = (w * 0.06, h * 0.45, w * 0.94, h * 0.86)
    draw.ellipse(photo, fill=_shade(style.accent, 0.85), outline=(255, 255, 255), width=4)
    _crackers(draw, rng, photo, style.cracker, style.round_crackers, 14)
    badge = (w * rng.choice([0.2, 0.8]), h * 0.47)
    _star(draw, badge, w * 0.13, w * 0.1, 14, rng.uniform(0, 1), (255, 230, 40), style.ink)
    draw.text(badge, rng.choice(["NEW!", "50%", "BIG", "XL"]), font=font(int(w * 0.06)),
              fill=style.ink, anchor="mm")
    draw.rectangle((0, h * 0.9, w, h), fill=_shade(style.base, 0.55))
    draw.text((0.5 * w, 0.95 * h), f"NET WT {rng.integers(7, 16)}.{rng.integers(0, 9)} OZ",
              font=font(int(h * 0.035)), fill=(255, 255, 255), anchor="mm")
    return _back(pil)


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
    pil, draw = _canvas(image)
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
    return _back(pil)


def _box_side(style: BoxPrint, shape: tuple[int, int], rng: np.random.Generator,
              logo: bool) -> FloatImage:
    h, w = shape
    image = _cardboard(shape, style.base, rng)
    pil, draw = _canvas(image)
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
    return _back(pil)


def _box_flap(style: BoxPrint, shape: tuple[int, int], rng: np.random.Generator,
              opening: bool) -> FloatImage:
    h, w = shape
    image = _cardboard(shape, _shade(style.base, 0.92), rng)
    pil, draw = _canvas(image)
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
    return _back(pil)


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


# ----------------------------------------------------------------------------------------------
# ceramics and wood (lathe textures: u around the axis, v along the profile)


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
            draw.line((x, y, ex, ey), fill=_shade(main, 0.6), width=1)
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
    callers can paint decals before :func:`to_uint8`.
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
    pil, draw = _canvas(image)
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
    image = _back(pil)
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
    pil, draw = _canvas(image)
    for _ in range(int(rng.integers(6, 11))):
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        for ring in range(4, 0, -1):
            rx, ry = ring * 2.2, ring * 4.5
            draw.ellipse((x - rx, y - ry, x + rx, y + ry),
                         fill=_shade(wood, 0.45 + 0.12 * (ring % 2)))
    image = _back(pil)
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


# ----------------------------------------------------------------------------------------------
# plush fur, plastics, metal


def fur_texture(seed: int, shape: tuple[int, int], base: RGB, tip: RGB,
                patch_strength: float = 0.14) -> FloatImage:
    """(H, W, 3) float plush fur: fibres streaking along v, clumps, large tint patches.

    ``base`` is the fur's root colour, ``tip`` the colour at the fibre tips.
    """
    rng = np.random.default_rng(seed)
    fibres = spectral_noise(shape, rng, (9.0, 1.2))
    clumps = spectral_noise(shape, rng, 7.0)
    mix = 1.0 / (1.0 + np.exp(-(1.1 * fibres + 0.8 * clumps)))
    image = flat(shape, base) * (1.0 - mix[..., None]) + rgb(tip) * mix[..., None]
    image = modulate(image, fbm(shape, rng, max(shape) / 3.0, 10.0), patch_strength)
    return grain(image, rng, 0.04)


def plastic_texture(seed: int, shape: tuple[int, int], colour: RGB,
                    sparkle: float = 0.02) -> FloatImage:
    """(H, W, 3) float moulded plastic: a faint large tint, mould texture and sparkle."""
    rng = np.random.default_rng(seed)
    image = modulate(flat(shape, colour), fbm(shape, rng, max(shape) / 3.0, 6.0), 0.05)
    image = modulate(image, spectral_noise(shape, rng, 2.0), sparkle)
    return grain(image, rng, 0.02)


def rubber_texture(seed: int, shape: tuple[int, int], colour: RGB = (38, 38, 42),
                   dot_px: float = 5.0) -> FloatImage:
    """(H, W, 3) float grip rubber: a jittered field of raised dots (no exact period)."""
    rng = np.random.default_rng(seed)
    image = plastic_texture(seed + 1, shape, colour, 0.05)
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    warp_x = 1.5 * spectral_noise(shape, rng, 30.0)
    warp_y = 1.5 * spectral_noise(shape, rng, 30.0)
    phase = np.cos(2 * np.pi * (xs + warp_x) / dot_px) * np.cos(2 * np.pi * (ys + warp_y) / dot_px)
    return modulate(image, np.clip(phase, 0.0, 1.0), 0.6)


def metal_texture(seed: int, shape: tuple[int, int], colour: RGB = (165, 165, 170),
                  grooves: int = 0) -> FloatImage:
    """(H, W, 3) float brushed metal (streaks along u); ``grooves`` dark lines along v,
    irregularly spaced around u."""
    rng = np.random.default_rng(seed)
    image = modulate(flat(shape, colour), spectral_noise(shape, rng, (1.5, 40.0)), 0.12)
    image = modulate(image, fbm(shape, rng, max(shape) / 2.0, 8.0), 0.1)
    if grooves:
        w = shape[1]
        centres = (np.arange(grooves) + rng.uniform(-0.25, 0.25, grooves)) * w / grooves
        column = np.arange(w)[None, :]
        dist = np.min(np.abs((column - centres[:, None] + w / 2) % w - w / 2), axis=0)
        image = modulate(image, np.broadcast_to(-(dist < 1.5).astype(float), shape), 0.6)
    return grain(image, rng, 0.03)


def label_decal(text: str, size_px: tuple[int, int], fill: RGB, ink: RGB,
                shape: str = "rounded", subtitle: str = "", rounding: float = 0.3) -> FloatImage:
    """An (h, w, 4) float RGBA sticker: a ``shape`` (``rounded``, ``ellipse`` or ``none``) in
    ``fill`` with ``text`` (and a smaller ``subtitle``) in ``ink``; transparent outside."""
    w, h = size_px
    pil = Image.new("RGBA", (w, h), (0, 0, 0, 0))
    draw = ImageDraw.Draw(pil)
    if shape == "rounded":
        draw.rounded_rectangle((1, 1, w - 2, h - 2), radius=int(min(w, h) * rounding),
                               fill=(*fill, 255), outline=(*ink, 255), width=max(h // 20, 1))
    elif shape == "ellipse":
        draw.ellipse((1, 1, w - 2, h - 2), fill=(*fill, 255), outline=(*ink, 255),
                     width=max(h // 20, 1))
    size = int(min(h * (0.5 if subtitle else 0.7), 1.6 * w / max(len(text), 1)))
    y = h * (0.42 if subtitle else 0.5)
    draw.text((w / 2, y), text, font=font(size), fill=(*ink, 255), anchor="mm")
    if subtitle:
        draw.text((w / 2, h * 0.78), subtitle, font=font(int(h * 0.2)), fill=(*ink, 255),
                  anchor="mm")
    return np.asarray(pil, dtype=np.float64) / 255.0


#: Diameter of the cat face's round background, as a fraction of the decal's size.
CAT_FACE_EXTENT = 0.96


def cat_face_decal(size_px: int, background: RGB | None = None, ink: RGB = (40, 35, 35),
                   cheek: RGB = (240, 150, 160), nose: RGB = (225, 110, 120)) -> FloatImage:
    """A square (n, n, 4) float RGBA cat face: eyes with highlights, nose, mouth, whiskers,
    cheeks; on a round ``background`` of diameter :data:`CAT_FACE_EXTENT` · n, or transparent."""
    n = size_px
    pil = Image.new("RGBA", (n, n), (0, 0, 0, 0))
    draw = ImageDraw.Draw(pil)
    if background is not None:
        margin = 0.5 * (1.0 - CAT_FACE_EXTENT) * n
        draw.ellipse((margin, margin, n - margin, n - margin), fill=(*background, 255),
                     outline=(*ink, 255), width=max(n // 80, 1))
    line = max(n // 40, 2)
    for side in (-1, 1):
        ex, ey = n / 2 + side * n * 0.2, n * 0.38
        draw.ellipse((ex - n * 0.07, ey - n * 0.09, ex + n * 0.07, ey + n * 0.09), fill=(*ink, 255))
        draw.ellipse((ex - n * 0.01 + side * 0.02 * n, ey - n * 0.06,
                      ex + n * 0.025 + side * 0.02 * n, ey - n * 0.025), fill=(255, 255, 255, 255))
        cx, cy = n / 2 + side * n * 0.3, n * 0.6
        draw.ellipse((cx - n * 0.08, cy - n * 0.05, cx + n * 0.08, cy + n * 0.05),
                     fill=(*cheek, 200))
        for k, dy in enumerate((-0.04, 0.0, 0.05)):
            x0 = n / 2 + side * n * 0.14
            x1 = n / 2 + side * n * (0.46 - 0.02 * k)
            draw.line((x0, n * (0.58 + dy * 0.3), x1, n * (0.55 + dy * 1.6)), fill=(*ink, 255),
                      width=line)
    draw.polygon([(n * 0.45, n * 0.5), (n * 0.55, n * 0.5), (n * 0.5, n * 0.57)], fill=(*nose, 255))
    draw.arc((n * 0.41, n * 0.5, n * 0.5, n * 0.64), 0, 180, fill=(*ink, 255), width=line)
    draw.arc((n * 0.5, n * 0.5, n * 0.59, n * 0.64), 0, 180, fill=(*ink, 255), width=line)
    return np.asarray(pil, dtype=np.float64) / 255.0


def pattern_texture(rng: np.random.Generator, shape: tuple[int, int]) -> UInt8Image:
    """(H, W, 3) uint8 random distractor print: stripes, checks or blobs in random colours,
    with a few printed words on top."""
    h, w = shape
    colours = [tuple(int(c) for c in rng.integers(30, 240, 3)) for _ in range(3)]
    kind = int(rng.integers(0, 3))
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    warp = 4.0 * spectral_noise(shape, rng, 40.0)
    if kind == 0:
        period = rng.uniform(12, 30)
        mask = np.sin(2 * np.pi * (xs * rng.uniform(-1, 1) + ys + warp) / period) > 0
    elif kind == 1:
        period = rng.uniform(16, 40)
        mask = (np.floor((xs + warp) / period) + np.floor((ys - warp) / period)) % 2 == 0
    else:
        mask = spectral_noise(shape, rng, rng.uniform(20, 50)) > 0.2
    image = np.where(mask[..., None], rgb(colours[0]), rgb(colours[1]))
    image = modulate(image, fbm(shape, rng, max(shape) / 3.0, 4.0), 0.06)
    pil, draw = _canvas(image)
    for _ in range(int(rng.integers(1, 4))):
        draw.text((rng.uniform(0, w * 0.6), rng.uniform(0, h * 0.8)), random_words(rng, 1),
                  font=font(int(rng.uniform(0.08, 0.18) * h)), fill=colours[2],
                  stroke_width=1, stroke_fill=(20, 20, 20))
    return to_uint8(grain(_back(pil), rng, 0.03))
