"""Observation and occlusion models of the hand tracker (thesis 4.3.1 eq. 4.1-4.3, 4.3.2).

A pose sample of a phalanx is rendered into a depth patch (the "model
patch", ``core.handpatches.render_patches``) and compared pixel by pixel
with the range data at the same image pixels (the "data patch"). For every
model pixel u_M with finite model depth zM, in this order:

1. outside the image: excluded (neither counted nor occluded);
2. self-occluded: the data pixel is skin and zD < zM - ``self_occlusion_m``
   (thesis 4.3.2: "regions where the data is substantially closer to the
   camera than predicted by the model", threshold 10 mm, about a finger's
   diameter): excluded;
3. object-occluded: the data pixel is not skin, has valid depth and
   zD < zM - ``object_tolerance_m`` (an object point closer than the skin
   mesh of the sample, 4.3.2): excluded. The tolerance (default 3 mm, three
   times the simulated sensor's 1 mm noise at 0.7 m plus its 1 mm
   quantisation step) keeps an object surface that touches the finger, or a
   finger pixel the skin detector missed, from hiding the model when it lies
   at the model's own depth: such pixels are treated as non-skin (rule 5);
4. skin in the data: d_u = |zM - zD| (the depth difference of 4.3.1);
5. otherwise (non-skin with depth behind the model, or no depth at all):
   d_u = ||P_M - P_D|| with P_M the back-projected model point and P_D the
   3D point of the nearest skin pixel in the image (eq. 4.1), from the
   extended 3D distance transform of figure 4.6.

Data pixels that no model pixel covers (unexplained observations) are
ignored. ``DepthObservation.evaluate`` takes dense (M, h, w) model patches
(``core.handpatches.render_patches``); ``evaluate_sparse`` the same model
pixels as lists (``core.handpatches.render_sparse``), which is faster.
``dhat`` is the mean of d_u over the counted pixels; the likelihood is
L = exp(-alpha (dhat / sigma_obs)^2) (eq. 4.3), alpha the fraction of
unoccluded model pixels of the segment's *predicted* pose (4.3.2), so a
fully occluded segment has a flat likelihood.

Depth is valid where it is finite and > 0 (0, NaN and inf are missing);
skin counts only where depth is valid. Pixel centres lie at integer
coordinates, as in ``core.render`` (which makes the synthetic captures) and
``core.handpatches``: pixel (u, v) with depth z back-projects to
P = z * ((u - cx - K01 * y) / fx, y, 1), y = (v - cy) / fy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .errors import InvalidInputError

#: default self-occlusion threshold, metres (thesis 4.3.2: 10 mm, about a finger's diameter)
SELF_OCCLUSION_M = 0.010
#: default tolerance before a non-skin data point counts as an occluder, metres (module docstring)
OBJECT_TOLERANCE_M = 0.003


@dataclass(frozen=True)
class PatchScores:
    """The comparison of M model patches with the data (all (M,) arrays).

    dhat : float, metres, mean d_u over the counted model pixels (0 where counted == 0)
    counted : int, model pixels that entered dhat
    model_pixels : int, model pixels with finite depth inside the image
    occluded : int, self_occluded + object_occluded
    self_occluded : int, model pixels hidden by closer skin (by more than self_occlusion_m)
    object_occluded : int, model pixels hidden by closer non-skin data
    """

    dhat: np.ndarray
    counted: np.ndarray
    model_pixels: np.ndarray
    occluded: np.ndarray
    self_occluded: np.ndarray
    object_occluded: np.ndarray

    def __len__(self) -> int:
        return len(self.dhat)


def _rays(K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) ray directions with z = 1 through the pixel centres (integer coordinates)."""
    H, W = shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


class DepthObservation:
    """One frame's range data prepared for comparison with model patches.

    depth : (H, W) float, metres; 0, NaN and inf are missing
    skin : (H, W) bool, skin labels (``core.skin.SkinDetector.segment`` or ground truth);
        they count only where depth is valid
    K : (3, 3) float, pixels, the depth camera's matrix
    self_occlusion_m : skin closer than the model by more than this occludes it, metres
    max_distance_m : None (the thesis) or a cap on every pixel's d_u, metres (a robust mean)
    object_tolerance_m : non-skin closer than the model by more than this occludes it, metres

    Precomputed (read-only):
    valid : (H, W) bool; skin : (H, W) bool (skin & valid); has_skin : bool
    depth : (H, W) float32, metres, +inf where missing (so "closer than the model" is false there)
    points : (H, W, 3) float32, metres, back-projected camera-frame points (0 where invalid)
    nearest_skin : (H, W, 3) float32, metres, for every pixel the 3D point of the skin pixel
        nearest to it in the image (2D Euclidean distance, figure 4.6); zeros without skin
    rays : (H, W, 3) float32 ray directions with z = 1
    """

    def __init__(self, depth, skin, K, self_occlusion_m: float = SELF_OCCLUSION_M,
                 object_tolerance_m: float = OBJECT_TOLERANCE_M, max_distance_m: float | None = None):
        d = np.asarray(depth, dtype=np.float64)
        s = np.asarray(skin)
        K = np.asarray(K, dtype=np.float64)
        if d.ndim != 2 or d.size == 0:
            raise InvalidInputError(f"depth must be an (H, W) image, not {d.shape}")
        if s.shape != d.shape:
            raise InvalidInputError(f"skin labels {s.shape} and depth {d.shape} differ in shape")
        if s.dtype != bool:
            raise InvalidInputError(f"skin labels must be bool, not {s.dtype}")
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InvalidInputError(f"camera matrix K must be a finite (3, 3) matrix with positive "
                                    f"focal lengths, not {K.tolist()}")
        for name, value in (("self_occlusion_m", self_occlusion_m), ("object_tolerance_m", object_tolerance_m)):
            if not (np.isfinite(value) and value >= 0):
                raise InvalidInputError(f"{name} must be a number >= 0 (metres), not {value!r}")
        if max_distance_m is not None and not (np.isfinite(max_distance_m) and max_distance_m > 0):
            raise InvalidInputError(f"max_distance_m must be a positive number (metres) or None, "
                                    f"not {max_distance_m!r}")
        self.max_distance_m = None if max_distance_m is None else float(max_distance_m)
        self.K = K
        self.shape = d.shape
        self.self_occlusion_m = float(self_occlusion_m)
        self.object_tolerance_m = float(object_tolerance_m)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(d) & (d > 0)
        self.valid = valid
        self.skin = s & valid
        self.has_skin = bool(self.skin.any())
        z = np.where(valid, d, 0.0)
        rays = _rays(K, d.shape)
        self.rays = rays.astype(np.float32)
        self.points = (rays * z[..., None]).astype(np.float32)
        # depth with missing pixels at +inf: "closer than the model" is then never true
        self.depth = np.where(valid, d, np.inf).astype(np.float32)
        if self.has_skin:
            # nearest skin pixel of every pixel: the EDT of the non-skin mask returns, for
            # each pixel, the index of the nearest zero element, i.e. of the nearest skin pixel
            _, (ri, ci) = ndimage.distance_transform_edt(~self.skin, return_indices=True)
            self.nearest_skin = self.points[ri, ci]
        else:
            self.nearest_skin = np.zeros_like(self.points)
        for a in (self.valid, self.skin, self.rays, self.points, self.depth, self.nearest_skin):
            a.setflags(write=False)
        # What a model pixel needs of its data pixel, in as few gathers as possible: one
        # float32 code per pixel (+depth for skin, -depth for non-skin, -inf for no data),
        # and, only for the model pixels that fall off the skin, the ray's x and y (z = 1)
        # and the nearest skin point.
        self._code = np.where(self.skin, self.depth, -self.depth).reshape(-1).astype(np.float32)
        table = np.zeros((d.size, 5), dtype=np.float32)
        table[:, 0:2] = self.rays.reshape(-1, 3)[:, :2]
        table[:, 2:5] = self.nearest_skin.reshape(-1, 3)
        self._table = table

    def evaluate(self, model_depth, origins, stride: int = 1) -> PatchScores:
        """Compare M model patches with the data (thesis 4.3.1-4.3.2, the module docstring).

        model_depth : (M, h, w) float, metres, np.inf (or NaN, or <= 0) where the model is absent
        origins : (M, 2) int, image pixel (u0, v0) of each patch's pixel (0, 0)
        stride : patch pixel (i, j) is image pixel (u0 + j * stride, v0 + i * stride)
        Returns PatchScores of (M,) arrays; no NaN anywhere.
        """
        zm = np.asarray(model_depth)
        if zm.ndim != 3:
            raise InvalidInputError(f"model_depth must be (M, h, w), not {zm.shape}")
        m, h, w = zm.shape
        o = np.asarray(origins)
        if o.shape != (m, 2) or (o.size and not np.issubdtype(o.dtype, np.integer)):
            raise InvalidInputError(f"origins must be (M, 2) = ({m}, 2) integer pixels, not {o.shape} {o.dtype}")
        if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
            raise InvalidInputError(f"stride must be a whole number >= 1, not {stride!r}")
        H, W = self.shape
        o = o.astype(np.int64)
        # Model pixels (finite, positive depth), compacted: the model covers a small part
        # of each patch, and all later work is per model pixel. (One comparison finds
        # them, NaN included; flatnonzero and divmod beat a 2D nonzero by three times.)
        flat = np.flatnonzero(zm < np.inf)
        zmod = zm.reshape(-1)[flat].astype(np.float32)
        sample, local = np.divmod(flat, h * w)
        positive = zmod > 0
        if not positive.all():
            sample, local, zmod = sample[positive], local[positive], zmod[positive]
        pi, pj = np.divmod(np.arange(h * w, dtype=np.int64), w)
        pi *= stride
        pj *= stride
        # windows reaching beyond the image: drop their outside pixels (neither counted nor occluded)
        crosses = (o[:, 0] < 0) | (o[:, 1] < 0) | (o[:, 0] + (w - 1) * stride >= W) \
            | (o[:, 1] + (h - 1) * stride >= H)
        if crosses.any():
            uu = o[sample, 0] + pj[local]
            vv = o[sample, 1] + pi[local]
            inside = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
            sample, local, zmod = sample[inside], local[inside], zmod[inside]
        pix = (o[:, 1] * W + o[:, 0])[sample] + (pi * W + pj)[local]
        return self._score(sample, pix, zmod, m)

    def evaluate_sparse(self, sample, pixel, model_depth, m: int) -> PatchScores:
        """Score model pixels given as lists (``core.handpatches.render_sparse``'s output).

        sample : (n,) int in 0..m-1, the sample of each model pixel
        pixel : (n,) int, flat image index v * W + u (inside the image)
        model_depth : (n,) float, metres (non-finite or <= 0: not a model pixel)
        m : the number of samples
        Returns PatchScores of (m,) arrays, the same as ``evaluate`` of the dense patches.
        """
        sample = np.asarray(sample)
        pixel = np.asarray(pixel)
        z = np.asarray(model_depth, dtype=np.float32)
        n = len(z)
        if sample.shape != (n,) or pixel.shape != (n,) or z.ndim != 1:
            raise InvalidInputError(f"sample, pixel and model_depth must be (n,) arrays of one length, "
                                    f"not {sample.shape}, {pixel.shape}, {z.shape}")
        if n and (not np.issubdtype(sample.dtype, np.integer) or not np.issubdtype(pixel.dtype, np.integer)):
            raise InvalidInputError("sample and pixel must be integer arrays")
        if n and (sample.min() < 0 or sample.max() >= m):
            raise InvalidInputError(f"sample indices must lie in 0..{m - 1}")
        self._check_pixels(pixel)
        with np.errstate(invalid="ignore"):
            ok = (z > 0) & (z < np.inf)
        if not ok.all():
            sample, pixel, z = sample[ok], pixel[ok], z[ok]
        return self._score(sample.astype(np.int64), pixel.astype(np.int64), z, int(m))

    def occluded(self, pixel, model_depth) -> np.ndarray:
        """(n,) bool: model pixels (flat image index v * W + u (n,) int, camera z (n,) metres)
        that the data hide, by skin (self-occlusion) or by anything else (an object), under the
        rules of 4.3.2 (the module docstring)."""
        pix = np.asarray(pixel, dtype=np.int64)
        z = np.asarray(model_depth, dtype=np.float32)
        if pix.shape != z.shape or pix.ndim != 1:
            raise InvalidInputError(f"pixel and model_depth must be (n,) arrays of one length, not {pix.shape}, {z.shape}")
        self._check_pixels(pix)
        _, _, self_occ, obj_occ = self._occlusion(pix, z)
        return self_occ | obj_occ

    def _check_pixels(self, pixel: np.ndarray) -> None:
        """Refuse flat pixel indices (n,) outside the image."""
        if len(pixel) and (pixel.min() < 0 or pixel.max() >= self.shape[0] * self.shape[1]):
            raise InvalidInputError(f"pixel indices must lie inside the {self.shape[1]}x{self.shape[0]} image")

    def _occlusion(self, pix, zmod):
        """(skin, closer, self-occluded, object-occluded) of model pixels (4.3.2)."""
        code = self._code[pix]
        sk = code > 0
        closer = zmod - np.abs(code)             # > 0: the data lies in front of the model; -inf: no data
        self_occ = sk & (closer > np.float32(self.self_occlusion_m))
        obj_occ = ~sk & (closer > np.float32(self.object_tolerance_m))
        return sk, closer, self_occ, obj_occ

    def _score(self, sample, pix, zmod, m) -> PatchScores:
        """The rules of the module docstring for model pixels (sample, image pixel, depth)."""
        sk, closer, self_occ, obj_occ = self._occlusion(pix, zmod)
        # one bincount for the three classes: 0 compared, 1 self-, 2 object-occluded
        cls = self_occ.view(np.int8) + 2 * obj_occ.view(np.int8)
        counts = np.bincount(3 * sample + cls, minlength=3 * m).reshape(m, 3)
        n_self, n_obj = counts[:, 1].astype(np.int64), counts[:, 2].astype(np.int64)
        model_pixels = counts.sum(axis=1).astype(np.int64)
        if self.has_skin:
            counted = counts[:, 0].astype(np.int64)
            # d_u: the depth difference on skin; off the skin the 3D distance of the
            # back-projected model point to the nearest skin point (eq. 4.1)
            du = np.abs(closer)
            off = np.flatnonzero(~sk & ~obj_occ)
            if len(off):
                g = self._table[pix[off]]
                z = zmod[off]
                ex = g[:, 0] * z - g[:, 2]
                ey = g[:, 1] * z - g[:, 3]
                ez = z - g[:, 4]
                du[off] = np.sqrt(ex * ex + ey * ey + ez * ez)
            if self.max_distance_m is not None:
                # robust: one pixel costs at most this (a corrupted depth value, a silhouette
                # pixel over skin far behind, cannot outweigh the rest of the patch)
                np.minimum(du, np.float32(self.max_distance_m), out=du)
            du *= cls == 0                        # occluded pixels are not counted (finite there)
            total = np.bincount(sample, weights=du, minlength=m)
            dhat = np.divide(total, counted, out=np.zeros(m), where=counted > 0)
        else:
            counted = np.zeros(m, dtype=np.int64)
            dhat = np.zeros(m)
        return PatchScores(dhat=dhat, counted=counted, model_pixels=model_pixels, occluded=n_self + n_obj,
                           self_occluded=n_self, object_occluded=n_obj)


def unoccluded_fraction(scores: PatchScores) -> np.ndarray:
    """alpha of eq. 4.3: (model_pixels - occluded) / model_pixels, (M,) float in 0..1.

    0 where a sample has no model pixel in the image. The tracker evaluates it
    for the *predicted* pose of each segment (thesis 4.3.2) and passes that
    one value to ``segment_log_likelihood`` for all of the segment's samples.
    """
    mp = np.asarray(scores.model_pixels, dtype=np.float64)
    visible = mp - np.asarray(scores.occluded, dtype=np.float64)
    return np.divide(visible, mp, out=np.zeros_like(mp), where=mp > 0)


def object_occluded_fraction(scores: PatchScores) -> np.ndarray:
    """object_occluded / model_pixels, (M,) float in 0..1: the share of each sample's model
    pixels that an object hides (rule 3); 0 where a sample has no model pixel in the image."""
    mp = np.asarray(scores.model_pixels, dtype=np.float64)
    hidden = np.asarray(scores.object_occluded, dtype=np.float64)
    return np.divide(hidden, mp, out=np.zeros_like(mp), where=mp > 0)


def segment_log_likelihood(dhat, counted, alpha, sigma_obs: float) -> np.ndarray:
    """log L = -alpha (dhat / sigma_obs)^2 (eq. 4.3) for the samples of ONE segment.

    dhat : (N,) float, metres; counted : (N,) int (``PatchScores``)
    alpha : float or (N,) float in 0..1 (``unoccluded_fraction`` of the predicted pose)
    sigma_obs : float, metres, the accuracy of the range data (thesis: a user parameter)
    Samples with counted == 0 (no evidence: wholly occluded or off the data) get the
    worst dhat among the segment's samples that have evidence, so that hiding in
    occlusion is not rewarded; if no sample has any, log L = 0 for all (flat).
    Returns (N,) float, finite, <= 0.
    """
    d = np.asarray(dhat, dtype=np.float64)
    c = np.asarray(counted)
    if d.ndim != 1 or c.shape != d.shape:
        raise InvalidInputError(f"dhat and counted must be (N,) arrays of one length, not {d.shape}, {c.shape}")
    if not (np.isfinite(sigma_obs) and sigma_obs > 0):
        raise InvalidInputError(f"sigma_obs must be a positive number of metres, not {sigma_obs!r}")
    a = np.broadcast_to(np.asarray(alpha, dtype=np.float64), d.shape)
    if not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > 1):
        raise InvalidInputError("alpha must lie in 0..1 (the unoccluded fraction)")
    ok = (c > 0) & np.isfinite(d)
    if not ok.any():
        return np.zeros(d.shape)
    d = np.where(ok, d, d[ok].max())
    return -a * (d / sigma_obs) ** 2


__all__ = ["SELF_OCCLUSION_M", "OBJECT_TOLERANCE_M", "PatchScores", "DepthObservation",
           "unoccluded_fraction", "object_occluded_fraction", "segment_log_likelihood"]
