"""Skin tones and object colours for synthetic colour images (thesis 3.2).

Colours here are *albedos* (diffuse reflectances) in **linear** sRGB, 0..1:
the renderer multiplies them by the shading (Lambert term times light) in
linear space, adds sensor noise, and encodes to 8-bit sRGB with
:func:`linear_to_srgb8` for the colour image. Keeping albedo and shading
apart is what makes the colours "shading-independent": a homogeneously
coloured surface keeps its rg chromaticity (r = R/(R+G+B), g = G/(R+G+B)),
the quantity the skin detector (``core.skin``) looks at, whatever the
Lambert factor, up to three effects the renderer and sensor model bring in
and the detector has to live with: (1) sensor noise, which scatters the
chromaticity of dark pixels far more than of bright ones (thesis figure 3.5:
"almost black" skin pixels are never detected); (2) clipping of a channel at
255 in highlights, which pulls saturated colours toward white; (3) the sRGB
transfer curve, which is a pure power law except for a short linear toe near
black, so chromaticities in the encoded image are intensity-independent only
above the toe. Specular highlights are not part of an albedo.

Skin: the ten published swatches of the **Monk Skin Tone (MST) scale**
(Ellis Monk, 2019; released by Google in 2022 under CC BY 4.0,
https://skintone.google), given there as 8-bit sRGB hex values; they are
entered below as data. The skin detector is built from a different, unrelated
source (Jones & Rehg's mixtures fitted to web photographs), so evaluating the
detector on hands coloured from MST is not evaluating it on its own data.

Objects: red, green, blue, white, grey and black are the published 8-bit sRGB
values of patches of the X-Rite (GretagMacbeth) ColorChecker Classic chart
(the values X-Rite published for charts made after November 2009, as
tabulated by BabelColor); "brown" has no ColorChecker patch (its "dark skin"
patch is skin by design) and is *chosen here*: a glazed earthenware brown,
darker and more saturated than dark skin, like the thesis's "brownish pot".
The thesis's figure 3.5 uses a red, a green and a blue candle and a brown pot.

Everything is numpy only; random variation is seeded and reproducible.
"""

from __future__ import annotations

import numpy as np

from .errors import InvalidInputError

#: Monk Skin Tone scale, MST 1 (lightest) .. MST 10 (darkest), 8-bit sRGB (skintone.google).
MONK_SKIN_TONES_SRGB8 = (
    "#f6ede4", "#f3e7db", "#f7ead0", "#eadaba", "#d7bd96",
    "#a07e56", "#825c43", "#604134", "#3a312a", "#292420",
)

#: 8-bit sRGB of ColorChecker Classic patches (X-Rite, post-2009 values) and the chosen brown.
OBJECT_COLORS_SRGB8 = {
    "red": (175, 54, 60),       # ColorChecker patch 15 "red"
    "green": (70, 148, 73),     # patch 14 "green"
    "blue": (56, 61, 150),      # patch 13 "blue"
    "brown": (112, 64, 34),     # chosen (no ColorChecker patch): glazed earthenware
    "white": (243, 243, 242),   # patch 19 "white 9.5"
    "light_grey": (200, 200, 200),  # patch 20 "neutral 8"
    "grey": (122, 122, 121),    # patch 22 "neutral 5"
    "dark_grey": (85, 85, 85),  # patch 23 "neutral 3.5"
    "black": (52, 52, 52),      # patch 24 "black 2"
}


def _hex_to_srgb8(text: str) -> tuple[int, int, int]:
    text = text.lstrip("#")
    return tuple(int(text[i:i + 2], 16) for i in (0, 2, 4))


def srgb_to_linear(srgb) -> np.ndarray:
    """sRGB-encoded values 0..1 (any shape) -> linear values 0..1 (IEC 61966-2-1)."""
    c = np.clip(np.asarray(srgb, dtype=float), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(linear) -> np.ndarray:
    """Linear values 0..1 (any shape; clipped) -> sRGB-encoded values 0..1."""
    c = np.clip(np.asarray(linear, dtype=float), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


def linear_to_srgb8(linear) -> np.ndarray:
    """Linear rgb 0..1 (..., 3) -> 8-bit sRGB (..., 3) uint8, as a colour camera delivers."""
    return np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8)


#: MST swatches as linear rgb, (10, 3); row i is MST i+1.
MONK_SKIN_TONES = srgb_to_linear(np.array([_hex_to_srgb8(h) for h in MONK_SKIN_TONES_SRGB8]) / 255.0)

#: object albedos as linear rgb (3,), by name
OBJECT_COLORS = {name: srgb_to_linear(np.array(v) / 255.0) for name, v in OBJECT_COLORS_SRGB8.items()}


def _generator(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise InvalidInputError(f"rng: expected a numpy Generator or an integer seed, got {type(rng).__name__}")


def _check_color(name: str, value) -> np.ndarray:
    color = np.asarray(value, dtype=float)
    if color.shape != (3,) or not np.all(np.isfinite(color)) or color.min() < 0 or color.max() > 1:
        raise InvalidInputError(f"{name}: expected 3 linear rgb values in 0..1, got {np.asarray(value).tolist()}")
    return color


def _check_points(points) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"points: expected shape (N, 3) in metres, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InvalidInputError("points: contain NaN or infinite coordinates")
    return p


def skin_tone(rng, monk: int | None = None) -> np.ndarray:
    """A person's skin albedo, (3,) linear rgb 0..1, from the Monk Skin Tone scale.

    rng : numpy Generator (or an integer seed)
    monk : MST index 1..10, or None to pick one uniformly

    Variation around the swatch, so that two people of one MST class differ:
    a blend toward a neighbouring swatch (up to 30 %), lightness x exp(N(0, 0.05)),
    redness (haemoglobin: green and blue absorbed) and yellowness (melanin,
    carotene: blue absorbed) each by a small normal amount; R >= G >= B is kept.
    """
    g = _generator(rng)
    if monk is None:
        monk = int(g.integers(1, 11))
    if isinstance(monk, bool) or not isinstance(monk, (int, np.integer)) or not 1 <= monk <= 10:
        raise InvalidInputError(f"monk: the Monk Skin Tone index is 1..10, got {monk!r}")
    i = int(monk) - 1
    t = g.uniform(-0.3, 0.3)
    j = min(max(i + (1 if t > 0 else -1), 0), 9)
    tone = (1 - abs(t)) * MONK_SKIN_TONES[i] + abs(t) * MONK_SKIN_TONES[j]
    lightness = np.exp(g.normal(0.0, 0.05))
    redness, yellowness = g.normal(0.0, 0.04), g.normal(0.0, 0.04)
    tone = tone * lightness * np.exp(-redness * np.array([-0.2, 1.0, 0.6]) - yellowness * np.array([0, 0.2, 1.0]))
    # skin reflects more toward red across the visible: the jitter never reverses R >= G >= B
    return np.clip(np.minimum.accumulate(tone), 0.0, 1.0)


def smooth_noise(points: np.ndarray, seed: int, wavelengths=(0.006, 0.03), waves: int = 32) -> np.ndarray:
    """A smooth random field over 3-D points, (N,) with zero mean and unit variance.

    A sum of ``waves`` plane waves with random directions, phases and
    wavelengths (metres) log-uniform in ``wavelengths``; evaluated on the
    points' coordinates, so it sticks to the surface if the points are the
    rest-pose (or object-frame) positions.
    """
    g = np.random.default_rng(seed)
    direction = g.normal(size=(waves, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    wavelength = np.exp(g.uniform(np.log(wavelengths[0]), np.log(wavelengths[1]), size=waves))
    phase = g.uniform(0, 2 * np.pi, size=waves)
    k = direction * (2 * np.pi / wavelength)[:, None]
    return np.sqrt(2.0 / waves) * np.cos(points @ k.T + phase).sum(axis=1)


#: keypoints (core.handmodel order) where skin is redder: knuckles (MCP, PIP, DIP, thumb MCP/IP) and tips
_KNUCKLES = (2, 3, 5, 6, 7, 9, 10, 11, 13, 14, 15, 17, 18, 19)
_TIPS = (4, 8, 12, 16, 20)


def skin_albedo(points, tone, seed: int = 0, keypoints=None,
                mottling: float = 0.04, flush: float = 0.25) -> np.ndarray:
    """Per-point skin albedo over a hand's surface, (N, 3) linear rgb 0..1.

    points : (N, 3) metres, the hand mesh's vertices in its **rest pose** (palm
        frame), so the pattern moves with the skin when the hand is posed
    tone : (3,) linear rgb from :func:`skin_tone`
    seed : the pattern's seed (same seed, same hand)
    keypoints : optional (21, 3) rest-pose keypoints in the same frame
        (core.handmodel.KEYPOINT_NAMES order); when given, skin is redder
        (more haemoglobin: less green and blue reflected) within about a
        centimetre of the knuckles and fingertips
    mottling : relative amplitude of the smooth lightness mottling (0 = none)
    flush : strength of the reddening at knuckles and tips (0 = none)

    The mottling is a smooth random field (wavelengths 6-30 mm) plus a finer,
    weaker one (2-5 mm), mostly in lightness with a little redness; it
    changes brightness far more than rg chromaticity, as real skin does.
    """
    p = _check_points(points)
    base = _check_color("tone", tone)
    if not (0 <= mottling <= 0.5 and 0 <= flush <= 1):
        raise InvalidInputError(f"mottling must be in 0..0.5 and flush in 0..1, got {mottling}, {flush}")
    seed = int(seed)
    coarse = smooth_noise(p, seed, (0.006, 0.03))
    fine = smooth_noise(p, seed + 1, (0.002, 0.005))
    red = smooth_noise(p, seed + 2, (0.01, 0.04))
    lightness = np.exp(mottling * (coarse + 0.4 * fine))
    # haemoglobin absorbs green most, then blue: redness moves G and B down, R up a little
    redden = np.array([-0.1, 0.9, 0.6])
    log_factor = np.log(lightness)[:, None] - (0.3 * mottling * red)[:, None] * redden
    if keypoints is not None:
        k = np.asarray(keypoints, dtype=float)
        if k.shape != (21, 3) or not np.all(np.isfinite(k)):
            raise InvalidInputError(f"keypoints: expected 21 finite (x, y, z) in metres, got shape {k.shape}")
        weight = np.zeros(len(p))
        for indices, sigma in ((_KNUCKLES, 0.007), (_TIPS, 0.009)):
            d2 = ((p[:, None, :] - k[None, list(indices), :]) ** 2).sum(axis=2)
            weight = np.maximum(weight, np.exp(-d2 / (2 * sigma**2)).max(axis=1))
        log_factor = log_factor - (flush * weight)[:, None] * redden
    return np.clip(base[None, :] * np.exp(log_factor), 0.0, 1.0)


def object_albedo(color, points, seed: int = 0, variation: float = 0.03) -> np.ndarray:
    """Per-point albedo of a homogeneously coloured object, (N, 3) linear rgb 0..1.

    color : a name of :data:`OBJECT_COLORS` or a (3,) linear rgb
    points : (N, 3) metres in the object frame (so the pattern sticks to the object)
    variation : relative amplitude of a smooth, low-frequency unevenness of the
        pigment (wax, glaze, paint), mostly lightness, slightly hue (a tenth)
    """
    if isinstance(color, str):
        if color not in OBJECT_COLORS:
            raise InvalidInputError(f"color: unknown object colour {color!r}; known: {', '.join(OBJECT_COLORS)}")
        base = OBJECT_COLORS[color]
    else:
        base = _check_color("color", color)
    p = _check_points(points)
    if not 0 <= variation <= 0.5:
        raise InvalidInputError(f"variation must be in 0..0.5, got {variation}")
    seed = int(seed)
    lightness = variation * smooth_noise(p, seed, (0.01, 0.08))
    hue = 0.1 * variation * np.stack([smooth_noise(p, seed + 1 + c, (0.02, 0.08)) for c in range(3)], axis=1)
    return np.clip(base[None, :] * np.exp(lightness[:, None] + hue), 0.0, 1.0)
