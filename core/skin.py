"""Skin colour segmentation (thesis 3.2, figure 3.5).

The thesis separates the hand's depth points from the object's by the colour
registered to each depth point: two Gaussian mixture models, of skin colour
p(c|skin) and of non-skin colour p(c|not skin), learned by EM from a large
labelled photo collection [Jones and Rehg 2002]; Bayes' rule *without the
prior* p(skin) (equation 3.1), i.e. with equal priors::

    p(skin|c) = p(c|skin) / (p(c|skin) + p(c|not skin))

a threshold theta_skin in 0..1 (skin where p(skin|c) > theta_skin); c in rg
chromaticity, r = R/(R+G+B), g = G/(R+G+B) (equations 3.2, 3.3), for
robustness to illumination changes, stored in a lookup table; and a binary
median filter over the labels.

The mixtures (data, entered below)
----------------------------------
M. J. Jones and J. M. Rehg, "Statistical color models with application to
skin detection", IJCV 46(1):81-96, 2002 (also Compaq CRL technical report
98/11, 1998): their 16-component mixtures of the skin and of the non-skin
model, in 8-bit RGB of web images, each component with a mean (R, G, B), a
*diagonal* covariance (the three variances) and a mixing weight. The numbers
below are that published table as the author of this module recalls it; the
paper itself was not at hand to check against, but every value (means,
variances, weights) was cross-checked against several independent public
transcriptions of the table, which agree with each other and with these.
The weights as published sum to 0.9992 (skin) and 0.9996 (non-skin); they
are used normalised.

From RGB mixtures to an rg table
--------------------------------
The mixtures are densities over RGB; the thesis looks colours up by their
chromaticity. The rg likelihood of a class is the RGB density *marginalised
over intensity*: with s = R + G + B, the colours of chromaticity (r, g) are
the ray c = s (r, g, 1 - r - g), 0 <= s <= S(r, g) = 255 / max(r, g, b) (the
ray ends where it leaves the 8-bit cube), and the change of variables
(R, G, B) -> (r, g, s) has Jacobian s^2, so::

    p(r, g | class) = integral_0^S p_RGB(s (r, g, 1 - r - g) | class) s^2 ds

evaluated by the midpoint rule in ``RAY_SAMPLES`` steps (for a Gaussian
wider than the step the rule is accurate to many digits; the narrowest
component, non-skin white with RGB variances 2.8/2.8/5.5, is about one step
wide along the neutral ray), in log space (a log-sum-exp, each ray's terms
scaled by an analytic upper bound) so that neither model underflows far
from its data. p(skin|r, g) then follows from Bayes
without the prior. :func:`skin_probability_rg` evaluates this directly at
any chromaticity; :func:`skin_table` tabulates it at the centres of a
``size`` x ``size`` grid over r, g in [0, 1] (cells whose centre lies beyond
r + g = 1 use the nearest point on that edge); a pixel is looked up in the
cell floor(r size), floor(g size). Pixels darker than ``dark`` (R + G + B)
carry no usable chromaticity (sensor noise dominates) and get p = 0, like
the "almost black" skin pixels the thesis's figure 3.5 never detects.

Evaluation (figure 3.5)
-----------------------
:func:`roc` gives the true- and false-positive rates of the per-pixel rule
over thresholds for skin pixels against one object's pixels, each "captured
in isolation": :func:`rendered_isolation_image` renders the skinned
synthetic hand or a candle / pot with the captures' renderer and colour
noise, :func:`isolation_image` is a simpler shaded-ellipsoid stand-in, and
:func:`capture_pixels` takes both from a recording with ground truth (e.g.
a synthetic capture of a hand and a cup). Skin colours come from
``core.appearance`` (Monk Skin Tone swatches), a source unrelated to the
mixtures, which are never fitted to any of these images. ``hoi skin-roc``
prints the table and plots the curves (docs/images/skin_roc.png): against
blue and green objects the skin TPR is about 100 % at 0 % FPR; against red
and brown ones it is low (about 40 % and 25 % at FPR <= 5 %), the weakness the
thesis reports ("colours between red and brown are typically detected as
skin").
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import ndimage
from scipy.special import expit, logsumexp

from .errors import InvalidInputError

# Jones & Rehg 2002, skin model: mean R, G, B; variance R, G, B (diagonal covariance); weight
JONES_REHG_SKIN = np.array([
    [73.53, 29.94, 17.76, 765.40, 121.44, 112.80, 0.0294],
    [249.71, 233.94, 217.49, 39.94, 154.44, 396.05, 0.0331],
    [161.68, 116.25, 96.95, 291.03, 60.48, 162.85, 0.0654],
    [186.07, 136.62, 114.40, 274.95, 64.60, 198.27, 0.0756],
    [189.26, 98.37, 51.18, 633.18, 222.40, 250.69, 0.0554],
    [247.00, 152.20, 90.84, 65.23, 691.53, 609.92, 0.0314],
    [150.10, 72.66, 37.76, 408.63, 200.77, 257.57, 0.0454],
    [206.85, 171.09, 156.34, 530.08, 155.08, 572.79, 0.0469],
    [212.78, 152.82, 120.04, 160.57, 84.52, 243.90, 0.0956],
    [234.87, 175.43, 138.94, 163.80, 121.57, 279.22, 0.0763],
    [151.19, 97.74, 74.59, 425.40, 73.56, 175.11, 0.1100],
    [120.52, 77.55, 59.82, 330.45, 70.34, 151.82, 0.0676],
    [192.20, 119.62, 82.32, 152.76, 92.14, 259.15, 0.0755],
    [214.29, 136.08, 87.24, 204.90, 140.17, 270.19, 0.0500],
    [99.57, 54.33, 38.06, 448.13, 90.18, 151.29, 0.0667],
    [238.88, 203.08, 176.91, 178.38, 156.27, 404.99, 0.0749],
])

# Jones & Rehg 2002, non-skin model (same columns)
JONES_REHG_NONSKIN = np.array([
    [254.37, 254.41, 253.82, 2.77, 2.81, 5.46, 0.0637],
    [9.39, 8.09, 8.52, 46.84, 33.59, 32.48, 0.0516],
    [96.57, 96.95, 91.53, 280.69, 156.79, 436.58, 0.0864],
    [160.44, 162.49, 159.06, 355.98, 115.89, 591.24, 0.0636],
    [74.98, 63.23, 46.33, 414.84, 245.95, 361.27, 0.0747],
    [121.83, 60.88, 18.31, 2502.24, 1383.53, 237.18, 0.0365],
    [202.18, 154.88, 91.04, 957.42, 1766.94, 1582.52, 0.0349],
    [193.06, 201.93, 206.55, 562.88, 190.23, 447.28, 0.0649],
    [51.88, 57.14, 61.55, 344.11, 191.77, 433.40, 0.0656],
    [30.88, 26.84, 25.32, 222.07, 118.65, 182.41, 0.1189],
    [44.97, 85.96, 131.95, 651.32, 840.52, 963.67, 0.0362],
    [236.02, 236.27, 230.70, 225.03, 117.29, 331.95, 0.0849],
    [207.86, 191.20, 164.12, 494.04, 237.69, 533.52, 0.0368],
    [99.83, 148.11, 188.17, 955.88, 654.95, 916.70, 0.0389],
    [135.06, 131.92, 123.10, 350.35, 130.30, 388.43, 0.0943],
    [135.96, 103.89, 66.88, 806.44, 642.20, 350.36, 0.0477],
])

#: midpoint-rule steps along each intensity ray (s = R + G + B from 0 to S(r, g))
RAY_SAMPLES = 256
#: default lookup-table resolution (cells per axis over r, g in [0, 1])
TABLE_SIZE = 256
#: default darkness limit: pixels with R + G + B below this get p(skin) = 0
DARK = 24
#: default threshold theta_skin
THETA = 0.5


class ColorMixture:
    """A Gaussian mixture with diagonal covariances over 8-bit RGB.

    means (K, 3), variances (K, 3), weights (K,) (normalised on construction)
    """

    def __init__(self, means, variances, weights, name: str = "mixture"):
        self.means = np.asarray(means, dtype=float)
        self.variances = np.asarray(variances, dtype=float)
        w = np.asarray(weights, dtype=float)
        self.weights = w / w.sum()
        self.name = name
        # log of w_k / ((2 pi)^(3/2) sqrt(prod var)) per component
        self._log_norm = (np.log(self.weights) - 1.5 * np.log(2 * np.pi)
                          - 0.5 * np.log(self.variances).sum(axis=1))

    @classmethod
    def from_table(cls, table, name: str) -> "ColorMixture":
        table = np.asarray(table, dtype=float)
        return cls(table[:, 0:3], table[:, 3:6], table[:, 6], name)

    def log_pdf(self, rgb) -> np.ndarray:
        """log p(c) for colours (..., 3) in 0..255 -> (...,)."""
        c = np.asarray(rgb, dtype=float)[..., None, :]
        q = ((c - self.means) ** 2 / self.variances).sum(axis=-1)
        return logsumexp(self._log_norm - 0.5 * q, axis=-1)

    def log_pdf_rg(self, r, g, samples: int = RAY_SAMPLES, chunk: int = 4096) -> np.ndarray:
        """log p(r, g) = log integral_0^S p(s (r, g, b)) s^2 ds (module docstring), for arrays r, g."""
        r, g = np.broadcast_arrays(np.asarray(r, dtype=float), np.asarray(g, dtype=float))
        u = np.stack([r.ravel(), g.ravel(), 1.0 - r.ravel() - g.ravel()], axis=1)
        out = np.full(len(u), -np.inf)
        valid = np.all(u >= -1e-12, axis=1) & (u.max(axis=1) > 0)
        u = np.clip(u, 0.0, 1.0)
        precision = 1.0 / self.variances                      # (K, 3)
        c_k = (self.means**2 * precision).sum(axis=1)         # (K,)
        t = (np.arange(samples) + 0.5) / samples              # (n,) fractions of S
        for start in range(0, len(u), chunk):
            block = u[start:start + chunk][valid[start:start + chunk]]
            if len(block) == 0:
                continue
            top = 255.0 / block.max(axis=1)                   # S per ray, (m,)
            s = top[:, None] * t[None, :]                     # (m, n)
            log_s2 = (2 * np.log(s)).astype(np.float32)
            # along the ray, component k is exp(peak_k - a_k (s - centre_k)^2 / 2)
            a = (block**2) @ precision.T                      # (m, K)
            b = block @ (self.means * precision).T            # (m, K)
            centre = (b / a).astype(np.float32)
            peak = self._log_norm[None, :] - 0.5 * (c_k[None, :] - b * b / a)
            shift = peak.max(axis=1) + 2 * np.log(top)        # an upper bound of every log term
            # float32 suffices in this centred form; components negligible (< e^-60 of the
            # bound) in the whole block are skipped
            total = np.zeros(s.shape, dtype=np.float32)
            s32, half_a = s.astype(np.float32), (0.5 * a).astype(np.float32)
            offset = (peak - shift[:, None]).astype(np.float32)
            for k in np.flatnonzero(offset.max(axis=0) > -60):
                total += np.exp(offset[:, k, None] + log_s2 - half_a[:, k, None] * (s32 - centre[:, k, None]) ** 2)
            with np.errstate(divide="ignore"):
                value = np.log(total.sum(axis=1, dtype=np.float64)) + shift + np.log(top / samples)
            index = np.flatnonzero(valid[start:start + chunk]) + start
            out[index] = value
        return out.reshape(r.shape)


SKIN_MIXTURE = ColorMixture.from_table(JONES_REHG_SKIN, "skin (Jones & Rehg 2002)")
NONSKIN_MIXTURE = ColorMixture.from_table(JONES_REHG_NONSKIN, "non-skin (Jones & Rehg 2002)")


def bayes_without_prior(log_skin, log_nonskin) -> np.ndarray:
    """p(skin|c) = p(c|skin) / (p(c|skin) + p(c|not skin)) from the two log-likelihoods (eq. 3.1).

    Equal priors; computed as expit(log_skin - log_nonskin) so that it stays
    exact when both likelihoods underflow. Where both are zero (-inf) the
    colour is unexplained by both models and gets 0.5.
    """
    ls, ln = np.broadcast_arrays(np.asarray(log_skin, dtype=float), np.asarray(log_nonskin, dtype=float))
    both = np.isneginf(ls) & np.isneginf(ln)
    with np.errstate(invalid="ignore"):
        p = expit(ls - ln)
    return np.where(both, 0.5, p)


def skin_probability_rgb(rgb) -> np.ndarray:
    """p(skin|c) with c in RGB (no chromaticity, no table), for colours (..., 3) 0..255."""
    return bayes_without_prior(SKIN_MIXTURE.log_pdf(rgb), NONSKIN_MIXTURE.log_pdf(rgb))


def skin_probability_rg(r, g, samples: int = RAY_SAMPLES) -> np.ndarray:
    """p(skin|r, g), evaluated directly (no table) at chromaticities r, g (arrays, r + g <= 1)."""
    return bayes_without_prior(SKIN_MIXTURE.log_pdf_rg(r, g, samples), NONSKIN_MIXTURE.log_pdf_rg(r, g, samples))


def _cell_centres(size: int) -> tuple[np.ndarray, np.ndarray]:
    centre = (np.arange(size) + 0.5) / size
    r, g = np.meshgrid(centre, centre, indexing="ij")
    excess = np.maximum(r + g - 1.0, 0.0) / 2       # move centres beyond r + g = 1 onto that edge
    return r - excess, g - excess


@lru_cache(maxsize=4)
def _table(size: int) -> np.ndarray:
    r, g = _cell_centres(size)
    table = np.zeros((size, size))
    reachable = (np.floor(r * size) + np.floor(g * size)) <= size  # cells some colour falls into
    table[reachable] = skin_probability_rg(r[reachable], g[reachable])
    table.setflags(write=False)
    return table


def skin_table(size: int = TABLE_SIZE) -> np.ndarray:
    """The lookup table p(skin|r, g), (size, size), indexed [floor(r size), floor(g size)]; cached."""
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 16 <= size <= 1024:
        raise InvalidInputError(f"table_size: expected an integer 16..1024, got {size!r}")
    return _table(int(size))


def _check_color_image(color, name: str = "color") -> np.ndarray:
    if not isinstance(color, np.ndarray):
        raise InvalidInputError(f"{name}: expected a numpy array (H, W, 3) uint8, got {type(color).__name__}")
    if color.dtype != np.uint8:
        raise InvalidInputError(f"{name}: expected dtype uint8 (8-bit RGB), got {color.dtype}")
    if color.ndim != 3 or color.shape[2] != 3:
        raise InvalidInputError(f"{name}: expected shape (H, W, 3), got {color.shape}")
    return color


def _check_theta(theta, name: str = "theta") -> float:
    try:
        value = float(theta)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name}: expected a number in 0..1, got {theta!r}") from None
    if not 0.0 <= value <= 1.0:
        raise InvalidInputError(f"{name}: theta_skin must lie in 0..1, got {value:g}")
    return value


def chromaticity(color) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r, g (eq. 3.2, 3.3) and s = R + G + B of uint8 colours (..., 3); r = g = 1/3 where s = 0."""
    c = np.asarray(color, dtype=np.float64)
    s = c.sum(axis=-1)
    safe = np.where(s > 0, s, 3.0)
    r = np.where(s > 0, c[..., 0] / safe, 1 / 3)
    g = np.where(s > 0, c[..., 1] / safe, 1 / 3)
    return r, g, s


class SkinDetector:
    """Skin colour detection after thesis 3.2.

    theta : threshold theta_skin in 0..1; a pixel is skin where p(skin|c) > theta
    table_size : cells per axis of the rg lookup table
    median : side of the binary median filter over the labels (odd; 1 = none)
    dark : pixels with R + G + B below this get p(skin) = 0
    """

    def __init__(self, theta: float = THETA, table_size: int = TABLE_SIZE, median: int = 5, dark: int = DARK):
        self.theta = _check_theta(theta)
        if isinstance(median, bool) or not isinstance(median, (int, np.integer)) or median < 1 or median % 2 == 0:
            raise InvalidInputError(f"median: the median filter's size must be an odd integer >= 1, got {median!r}")
        if isinstance(dark, bool) or not isinstance(dark, (int, float, np.integer, np.floating)) \
                or not 0 <= dark <= 765:
            raise InvalidInputError(f"dark: expected a sum R + G + B in 0..765, got {dark!r}")
        self.table_size = int(table_size)
        self.table = skin_table(table_size)
        self.median = int(median)
        self.dark = dark

    def __repr__(self) -> str:
        return (f"SkinDetector(theta={self.theta:g}, table_size={self.table_size}, "
                f"median={self.median}, dark={self.dark})")

    def lookup(self, colors) -> np.ndarray:
        """p(skin|c) from the table for uint8 colours of any shape (..., 3) -> (...)."""
        r, g, s = chromaticity(colors)
        n = self.table_size
        i = np.minimum((r * n).astype(np.intp), n - 1)
        j = np.minimum((g * n).astype(np.intp), n - 1)
        return np.where(s >= max(self.dark, 1), self.table[i, j], 0.0)

    def probability(self, color) -> np.ndarray:
        """p(skin|c) per pixel of a colour image (H, W, 3) uint8 -> (H, W) float 0..1."""
        return self.lookup(_check_color_image(color))

    def segment(self, color, depth=None) -> np.ndarray:
        """Skin labels (H, W) bool: p(skin|c) > theta, then the binary median filter.

        depth : optional (H, W) metres registered to ``color``; pixels without
            depth (NaN or <= 0) are not depth points, count as non-skin in the
            filter and are never skin.
        """
        labels = self.probability(color) > self.theta
        valid = None
        if depth is not None:
            d = np.asarray(depth, dtype=float)
            if d.shape != labels.shape:
                raise InvalidInputError(f"depth: shape {d.shape} differs from the colour image's {labels.shape}")
            valid = np.isfinite(d) & (d > 0)
            labels &= valid
        if self.median > 1:
            labels = binary_median(labels, self.median)
        if valid is not None:
            labels &= valid
        return labels


def binary_median(labels, size: int) -> np.ndarray:
    """The binary median filter: (H, W) bool -> (H, W) bool over ``size`` x ``size`` windows (odd).

    For 0/1 labels the median of a window is 1 exactly when more than half its
    size^2 labels are 1, so it is computed as a box count (scipy.ndimage's
    separable uniform filter, borders by nearest-pixel extension), several
    times faster than ``ndimage.median_filter`` and identical to it.
    """
    mean = ndimage.uniform_filter(np.asarray(labels, dtype=np.float32), size=size, mode="nearest")
    return mean * (size * size) > (size * size) / 2


def default_thresholds(count: int = 201) -> np.ndarray:
    """Thresholds from 1 down to 0 (the order of figure 3.5: bottom-left to top-right)."""
    return np.linspace(1.0, 0.0, count)


def _pixels(values, name: str) -> np.ndarray:
    if not isinstance(values, np.ndarray) or values.dtype != np.uint8 or values.ndim < 2 or values.shape[-1] != 3:
        shape = getattr(values, "shape", None)
        dtype = getattr(values, "dtype", type(values).__name__)
        raise InvalidInputError(f"{name}: expected uint8 colours of shape (..., 3), got shape {shape}, dtype {dtype}")
    pixels = values.reshape(-1, 3)
    if len(pixels) == 0:
        raise InvalidInputError(f"{name}: no pixels")
    return pixels


def roc(detector: SkinDetector, skin_pixels, object_pixels, thresholds=None) -> tuple[np.ndarray, np.ndarray]:
    """ROC of the per-pixel classifier p(skin|c) > theta (figure 3.5).

    skin_pixels : uint8 colours (..., 3) of hand pixels (positives)
    object_pixels : uint8 colours (..., 3) of one object's pixels (negatives)
    thresholds : (T,) values in 0..1 (default :func:`default_thresholds`)
    Returns (tpr, fpr), each (T,): the fraction of skin pixels and of object
    pixels with p(skin|c) > theta. With thresholds decreasing, both rise.
    The median filter is not part of it (it needs images; see ``segment``).
    """
    if not isinstance(detector, SkinDetector):
        raise InvalidInputError(f"detector: expected a SkinDetector, got {type(detector).__name__}")
    positives = detector.lookup(_pixels(skin_pixels, "skin_pixels"))
    negatives = detector.lookup(_pixels(object_pixels, "object_pixels"))
    theta = default_thresholds() if thresholds is None else np.asarray(thresholds, dtype=float)
    if theta.ndim != 1 or len(theta) == 0:
        raise InvalidInputError(f"thresholds: expected a non-empty 1-D array, got shape {theta.shape}")
    if not np.all(np.isfinite(theta)) or theta.min() < 0 or theta.max() > 1:
        raise InvalidInputError("thresholds: theta_skin must lie in 0..1")
    pos, neg = np.sort(positives), np.sort(negatives)
    tpr = 1.0 - np.searchsorted(pos, theta, side="right") / len(pos)
    fpr = 1.0 - np.searchsorted(neg, theta, side="right") / len(neg)
    return tpr, fpr


def operating_point(tpr, fpr, thresholds, max_fpr: float = 0.05) -> tuple[float, float, float]:
    """The best true-positive rate with fpr <= max_fpr: (tpr, fpr, theta); (0, 0, 1) if none."""
    tpr, fpr, thresholds = (np.asarray(a, dtype=float) for a in (tpr, fpr, thresholds))
    ok = fpr <= max_fpr
    if not ok.any():
        return 0.0, 0.0, 1.0
    best = np.flatnonzero(ok)[np.argmax(np.where(ok, tpr, -1)[ok])]
    return float(tpr[best]), float(fpr[best]), float(thresholds[best])


# --- captures "in isolation" (figure 3.5): synthetic colour images of one hand or one object ---

#: shapes of the isolated subjects, semi-axes of an ellipsoid (metres, x right, y down, z toward the camera)
ISOLATION_SHAPES = {"hand": (0.045, 0.09, 0.02), "candle": (0.025, 0.1, 0.025), "pot": (0.07, 0.06, 0.07)}


def isolation_image(subject: str, seed: int = 0, size: tuple[int, int] = (120, 96), monk: int | None = None,
                    noise: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A synthetic colour image of a hand or of one object alone, with its mask.

    subject : "hand" or a name of ``core.appearance.OBJECT_COLORS``
    seed : everything random (tone, pattern, light, exposure, white balance, noise)
    size : (height, width) pixels
    monk : the hand's Monk Skin Tone 1..10 (None: random)
    noise : scale of the sensor noise (1 = the default model, 0 = none)
    Returns (color (H, W, 3) uint8 sRGB, mask (H, W) bool of the subject's pixels).

    The subject is an ellipsoid (a flattish hand seen from the back, a candle,
    a pot) filling most of the image, orthographic view. Its albedo comes
    from ``core.appearance`` (a person's tone from ``skin_tone`` with
    ``skin_albedo``'s mottling and reddening at 21 pseudo-knuckles scattered
    over the surface; an object colour with ``object_albedo``), in linear rgb;
    shading is Lambert, ambient 0.15-0.35 plus a directional light within 50
    degrees of the view axis; exposure 0.55-1.1; a white-balance error of a
    few percent per channel; sensor noise in linear light with a read part
    (sigma 0.002) and a shot part (variance 0.0004 x value); then sRGB
    encoding and 8-bit quantisation, as a colour camera delivers.
    """
    from .appearance import OBJECT_COLORS, linear_to_srgb8, object_albedo, skin_albedo, skin_tone

    if subject != "hand" and subject not in OBJECT_COLORS:
        raise InvalidInputError(f"subject: expected 'hand' or one of {', '.join(OBJECT_COLORS)}, got {subject!r}")
    height, width = size
    rng = np.random.default_rng(seed)
    shape = "hand" if subject == "hand" else ("pot" if subject == "brown" else "candle")
    ax, ay, az = ISOLATION_SHAPES[shape]
    y, x = np.meshgrid(np.linspace(-1.1 * ay, 1.1 * ay, height), np.linspace(-1.1 * ax, 1.1 * ax, width),
                       indexing="ij")
    inside = 1.0 - (x / ax) ** 2 - (y / ay) ** 2
    mask = inside > 0.02
    z = az * np.sqrt(np.clip(inside, 0, None))
    points = np.stack([x[mask], y[mask], z[mask]], axis=1)
    normal = np.stack([points[:, 0] / ax**2, points[:, 1] / ay**2, points[:, 2] / az**2], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    if subject == "hand":
        pseudo_knuckles = points[rng.choice(len(points), 21, replace=False)]
        albedo = skin_albedo(points, skin_tone(rng, monk), seed=int(rng.integers(1 << 30)),
                             keypoints=pseudo_knuckles)
    else:
        albedo = object_albedo(subject, points, seed=int(rng.integers(1 << 30)))
    tilt, azimuth = np.radians(rng.uniform(0, 50)), rng.uniform(0, 2 * np.pi)
    light = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
    ambient = rng.uniform(0.15, 0.35)
    shading = ambient + (1 - ambient) * np.clip(normal @ light, 0, None)
    gains = rng.uniform(0.55, 1.1) * np.exp(rng.normal(0, 0.03, 3))
    value = albedo * shading[:, None] * gains[None, :]
    sigma = noise * np.sqrt(0.002**2 + 0.0004 * np.clip(value, 0, None))
    value = value + sigma * rng.normal(size=value.shape)
    color = np.zeros((height, width, 3), np.uint8)
    color[:] = linear_to_srgb8(np.array([0.02, 0.02, 0.022]))
    color[mask] = linear_to_srgb8(value)
    return color, mask


def isolation_pixels(subject: str, images: int, seed: int = 0, size=(120, 96)) -> np.ndarray:
    """The subject's pixels, (N, 3) uint8, from ``images`` isolation images.

    For the hand, the images cycle through the ten Monk Skin Tone classes so
    every tone is equally represented.
    """
    parts = []
    for i in range(images):
        monk = (i % 10) + 1 if subject == "hand" else None
        color, mask = isolation_image(subject, seed=seed * 1000 + i, size=size, monk=monk)
        parts.append(color[mask])
    return np.concatenate(parts)


def _revolved_mesh(profile: np.ndarray, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A closed surface of revolution about +Z: profile (P, 2) of (radius, z), ends at radius 0."""
    angle = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    rows = [np.column_stack([radius * ring, np.full(segments, z)]) for radius, z in profile]
    vertices = np.concatenate(rows)
    faces = []
    for p in range(len(profile) - 1):
        a, b = p * segments, (p + 1) * segments
        for k in range(segments):
            k1 = (k + 1) % segments
            faces += [(a + k, a + k1, b + k1), (a + k, b + k1, b + k)]
    return vertices, np.array(faces)


def _isolation_object_mesh(subject: str) -> tuple[np.ndarray, np.ndarray]:
    """A candle (cylinder, 2.5 cm radius, 14 cm) or, for brown, a pot (7 cm bowl), object frame +Z up."""
    if subject == "brown":
        t = np.linspace(0, np.pi, 17)
        profile = np.column_stack([0.07 * np.sin(t) * (1 - 0.15 * np.cos(t)) + 1e-6, 0.055 * (1 - np.cos(t))])
    else:
        z = np.linspace(0, 0.14, 12)
        profile = np.vstack([[1e-6, 0], np.column_stack([np.full(12, 0.025), z]), [1e-6, 0.14]])
    return _revolved_mesh(profile)


def _rotation(axis, angle) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * angle).as_matrix()


@lru_cache(maxsize=4)
def _person_mesh(person: int):
    from .handmesh import hand_mesh
    from .scenarios import persons

    anatomy = persons(max(person + 1, 1), 0)[person]
    return anatomy, hand_mesh(anatomy)


def _kinect_camera(resolution):
    from types import SimpleNamespace

    width, height = resolution
    focal = 525.0 * width / 640.0
    return SimpleNamespace(K=np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]]),
                           width=width, height=height)


def _placed_hand(rng, monk=None, distance=(0.4, 0.6)):
    """The skinned hand of one of four persons in a random mild pose, facing the camera (palm or back).

    Returns (vertices (V, 3), faces, albedo (V, 3), keypoints (21, 3)), camera frame.
    """
    from .appearance import skin_albedo, skin_tone
    from .handmesh import skin_vertices
    from .handmodel import joint_limits_deg
    from .kinematics import HandPose, forward_kinematics, keypoints_from_segments

    anatomy, mesh = _person_mesh(int(rng.integers(4)))
    limits = np.radians(joint_limits_deg(anatomy.side))
    angles = limits[..., 0] + (limits[..., 1] - limits[..., 0]) * rng.uniform(0.3, 0.6, size=(15, 3))
    angles[:, 2] = 0.0
    segments = forward_kinematics(anatomy, HandPose(np.eye(4)[None], angles[None]))
    vertices = skin_vertices(mesh, anatomy, segments)[0]
    keypoints = keypoints_from_segments(anatomy, segments)[0]
    albedo = skin_albedo(mesh.vertices, skin_tone(rng, monk), seed=int(rng.integers(1 << 30)),
                         keypoints=anatomy.rest_keypoints)
    kp = anatomy.rest_keypoints
    normal = np.cross(kp[5] - kp[0], kp[17] - kp[0])
    facing = np.array([0.0, 0.0, rng.choice([-1.0, 1.0])])
    axis = np.cross(normal, facing)
    angle = np.arccos(np.clip(normal @ facing / np.linalg.norm(normal), -1, 1))
    rotation = _rotation(axis, angle) if np.linalg.norm(axis) > 1e-9 else np.eye(3)
    rotation = _random_turn(rng) @ rotation
    centre = vertices.mean(axis=0)
    offset = np.array([0.0, 0.0, rng.uniform(*distance)])
    return ((vertices - centre) @ rotation.T + offset, np.asarray(mesh.faces), albedo,
            (keypoints - centre) @ rotation.T + offset)


def _random_turn(rng) -> np.ndarray:
    return _rotation([0, 0, 1], rng.uniform(-0.6, 0.6)) @ _rotation(rng.normal(size=3), rng.uniform(0, 0.4))


def _placed_object(subject, rng, distance=(0.4, 0.6)):
    """A candle or (brown) pot upright, tipped toward the camera: (vertices, faces, albedo, pose (4, 4))."""
    from .appearance import object_albedo

    vertices, faces = _isolation_object_mesh(subject)
    albedo = object_albedo(subject, vertices, seed=int(rng.integers(1 << 30)))
    # +Z up in the object frame -> -Y (up) in the camera frame, tipped toward the camera
    rotation = _rotation([1, 0, 0], np.pi / 2 + rng.uniform(-0.5, -0.1)) @ _rotation([0, 0, 1], rng.uniform(0, 6.3))
    rotation = _random_turn(rng) @ rotation
    centre = vertices.mean(axis=0)
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.array([0.0, 0.0, rng.uniform(*distance)]) - rotation @ centre
    return vertices @ rotation.T + pose[:3, 3], faces, albedo, pose


def rendered_isolation_image(subject: str, seed: int = 0, resolution: tuple[int, int] = (320, 240),
                             monk: int | None = None, color_noise: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """A hand or one object alone, rendered like the synthetic captures: (color uint8, mask bool).

    The project's own capture pipeline: ``core.render.Renderer`` (Kinect-like
    camera, f = 525 px at 640 px width, Lambert shading, ambient 0.2-0.4, a
    point light at a random place near the camera) and the colour noise of
    ``core.sensor.SensorModel`` (``color_noise`` 8-bit levels). The hand is the
    skinned synthetic hand of one of four persons (``core.scenarios.persons``)
    in a random mild grasp-like pose, palm or back to the camera, 0.4-0.6 m
    away, coloured by ``skin_tone`` (MST ``monk``, or random) and
    ``skin_albedo`` on its rest-pose vertices; an object is a candle
    (cylinder, red/green/blue/...) or, for "brown", a pot, coloured by
    ``object_albedo``. mask: the subject's pixels (the render's label).
    """
    from .appearance import OBJECT_COLORS
    from .render import HAND_LABEL, OBJECT_LABEL, Renderer
    from .sensor import SensorModel

    if subject != "hand" and subject not in OBJECT_COLORS:
        raise InvalidInputError(f"subject: expected 'hand' or one of {', '.join(OBJECT_COLORS)}, got {subject!r}")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 303])
    renderer = Renderer(_kinect_camera(resolution), ambient=rng.uniform(0.2, 0.4),
                        light_position=rng.uniform(-0.2, 0.2, 3) * [1, 1, 0.2])
    if subject == "hand":
        vertices, faces, albedo, _ = _placed_hand(rng, monk)
        rendered, label = renderer.render(vertices, faces, albedo), HAND_LABEL
    else:
        vertices, faces, albedo, _ = _placed_object(subject, rng)
        rendered, label = renderer.render(None, None, None, objects=[(vertices, faces, albedo)]), OBJECT_LABEL
    mask = rendered.label == label
    sensor = SensorModel(seed=int(rng.integers(1 << 30)), color_noise=color_noise)
    noisy = sensor.apply_color(rendered.color, 0)     # noise on the subject only, as the captures do
    return np.where(mask[..., None], noisy, rendered.color), mask


def scene_frame(subject: str, seed: int = 0, resolution: tuple[int, int] = (320, 240), monk: int | None = None,
                color_noise: float = 1.5):
    """A hand beside (and partly in front of) a candle or pot, rendered together, as in a capture.

    Returns (color (H, W, 3) uint8, rendered ``core.render.RenderedFrame``
    (depth, label: 1 hand, 2 object), hand keypoints (21, 3) and object pose
    (4, 4), both in the camera frame, the object mesh (vertices, faces) in its
    own frame).
    """
    from .appearance import OBJECT_COLORS
    from .render import Renderer
    from .sensor import SensorModel

    if subject not in OBJECT_COLORS:
        raise InvalidInputError(f"subject: expected one of {', '.join(OBJECT_COLORS)}, got {subject!r}")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 404])
    renderer = Renderer(_kinect_camera(resolution), ambient=rng.uniform(0.25, 0.4))
    hand_v, hand_f, hand_albedo, keypoints = _placed_hand(rng, monk, distance=(0.45, 0.5))
    object_v, object_f, object_albedo, pose = _placed_object(subject, rng, distance=(0.5, 0.55))
    hand_shift, object_shift = np.array([-0.05, 0.0, 0.0]), np.array([0.06, 0.0, 0.0])
    pose[:3, 3] += object_shift
    rendered = renderer.render(hand_v + hand_shift, hand_f, hand_albedo,
                               objects=[(object_v + object_shift, object_f, object_albedo)])
    noisy = SensorModel(seed=int(rng.integers(1 << 30)), color_noise=color_noise).apply_color(rendered.color, 0)
    color = np.where(rendered.valid[..., None], noisy, rendered.color)
    return color, rendered, keypoints + hand_shift, pose, _isolation_object_mesh(subject)


# --- evaluation on recorded captures with ground truth (e.g. the synthetic sample recordings) ---

#: keypoint pairs whose segments stand for the hand's volume: the finger chains and a fan over the palm
_HAND_BONES = ([(0, 1), (1, 2), (2, 3), (3, 4)]
               + [(b + i, b + i + 1) for b in (5, 9, 13, 17) for i in range(3)]
               + [(0, 5), (0, 9), (0, 13), (0, 17), (5, 9), (9, 13), (13, 17), (1, 5), (2, 5)])


def _distance_to_bones(points: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    a = keypoints[[i for i, _ in _HAND_BONES]]
    b = keypoints[[j for _, j in _HAND_BONES]]
    ab = b - a
    t = np.clip(((points[:, None, :] - a) * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0, 1)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)


def frame_masks(renderer, calibration, mesh, frame, hand_margin: float = 0.025, object_tolerance: float = 0.008,
                clearance: float = 0.04, in_front: float = 0.025) -> tuple[np.ndarray, np.ndarray]:
    """(skin, object) masks (H, W) bool of one frame from its ground truth (see :func:`capture_pixels`)."""
    depth = np.asarray(frame.depth, dtype=float)
    valid = np.isfinite(depth) & (depth > 0)
    vertices = mesh[0] @ frame.object_pose[:3, :3].T + frame.object_pose[:3, 3]
    rendered = renderer.render(None, None, None, objects=[(vertices, mesh[1], np.full(3, 0.5))])
    object_depth = np.asarray(rendered.depth, dtype=float)
    behind = np.isfinite(object_depth)
    on_object = valid & behind & (np.abs(depth - np.where(behind, object_depth, 0.0)) < object_tolerance)
    # skin: where no object is behind the pixel, or the surface seen is clearly in front of it
    clear = ~behind | (depth < np.where(behind, object_depth, np.inf) - in_front)
    points = calibration.backproject(np.where(valid, depth, np.nan))
    near = np.full(depth.shape, np.inf)
    near[valid] = _distance_to_bones(points[valid], np.asarray(frame.hand_keypoints, float))
    return valid & clear & (near < hand_margin), on_object & (near > clearance)


def capture_pixels(path, frames: int = 12, hand_margin: float = 0.025, object_tolerance: float = 0.008,
                   clearance: float = 0.04, in_front: float = 0.025) -> tuple[np.ndarray, np.ndarray]:
    """Skin and object pixels of a recording with ground truth: (skin (N, 3), object (M, 3)) uint8.

    Labels come from the ground truth, not from colour: a pixel is the
    object's where its depth lies within ``object_tolerance`` of the attached
    object mesh rendered at the frame's /object/pose (the rest mesh: moved
    articulated parts do not count) and it is over ``clearance`` from the
    hand; it is skin where its point lies within ``hand_margin`` of the
    hand's bones (segments between the ground-truth keypoints, with a fan
    over the palm) and either no object surface is behind it or the surface
    seen is more than ``in_front`` in front of the object's. Pixels in
    between (fingers touching the object, depth corrupted by the sensor
    model near moving edges) are left out of both.
    ``frames`` frames spread evenly over the recording are used.
    """
    from .recording import open_recording
    from .render import Renderer

    skin, objects = [], []
    with open_recording(path) as rec:
        mesh = rec.object_mesh()
        if not rec.ground_truth or mesh is None:
            raise InvalidInputError(f"{path}: skin evaluation needs a recording with ground truth "
                                    "(/hand/keypoints, /object/pose) and its object.ply attachment")
        renderer = Renderer(rec.calibration, ambient=1.0)
        indices = np.unique(np.linspace(0, rec.frame_count - 1, min(frames, rec.frame_count)).round().astype(int))
        for index in indices:
            frame = rec.frame(int(index))
            if frame.color is None or frame.hand_keypoints is None or frame.object_pose is None:
                continue
            skin_mask, object_mask = frame_masks(renderer, rec.calibration, mesh, frame, hand_margin,
                                                 object_tolerance, clearance, in_front)
            skin.append(frame.color[skin_mask])
            objects.append(frame.color[object_mask])
    if not skin or sum(len(s) for s in skin) == 0 or sum(len(o) for o in objects) == 0:
        raise InvalidInputError(f"{path}: no frame shows both hand and object pixels")
    return np.concatenate(skin), np.concatenate(objects)
