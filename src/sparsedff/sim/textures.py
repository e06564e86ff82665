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
* PIL drawing for print (text, panels) in texture space: :func:`canvas`, :func:`from_canvas`,
  :func:`font`, :func:`random_words`.

The textures of whole objects: fur, plastic, rubber and metal, stickers (:func:`label_decal`,
:func:`cat_face_decal`) and distractor prints here; cracker boxes in
:mod:`sparsedff.sim.box_print`; ceramic glazes and turned wood in
:mod:`sparsedff.sim.lathe_textures`.
"""

from __future__ import annotations

from collections.abc import Sequence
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


def canvas(image: FloatImage) -> tuple[Image.Image, ImageDraw.ImageDraw]:
    """A float image as a PIL image and a drawing context on it (back with :func:`from_canvas`)."""
    pil = Image.fromarray(to_uint8(image))
    return pil, ImageDraw.Draw(pil)


def from_canvas(pil: Image.Image) -> FloatImage:
    """A PIL image (a :func:`canvas`) as an (H, W, 3) float image."""
    return np.asarray(pil.convert("RGB"), dtype=np.float64) / 255.0


def random_words(rng: np.random.Generator, count: int) -> str:
    """``count`` words from a fixed packaging vocabulary, space separated."""
    return " ".join(_WORDS[int(i)] for i in rng.integers(0, len(_WORDS), count))


def shade(colour: RGB, factor: float) -> RGB:
    """``colour`` scaled by ``factor`` (darker below 1), clipped to 0–255."""
    return tuple(int(np.clip(c * factor, 0, 255)) for c in colour)  # type: ignore[return-value]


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
    pil, draw = canvas(image)
    for _ in range(int(rng.integers(1, 4))):
        draw.text((rng.uniform(0, w * 0.6), rng.uniform(0, h * 0.8)), random_words(rng, 1),
                  font=font(int(rng.uniform(0.08, 0.18) * h)), fill=colours[2],
                  stroke_width=1, stroke_fill=(20, 20, 20))
    return to_uint8(grain(from_canvas(pil), rng, 0.03))
