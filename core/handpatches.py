"""The tracker's own hand surface and its model patches (thesis 4.2.1-4.2.2, 4.3.1).

The hand tracker of chapter 4 compares, for every pose sample of a phalanx,
a rendered depth patch of that phalanx (the "model patch") with the range
data around it. Its surface is deliberately *not* the skinned synthetic hand
that makes the synthetic captures (``core.handmesh``): the thesis models
each phalanx on its own as "a composition of shape primitives like cylinders
and spheres" (4.2.1) whose length, thickness (front to back) and broadness
(side to side) adapt to the hand (4.2.2). Here every phalanx (segments
1..15; the palm, segment 0, has no observation model, thesis 4.3.1) is one
*elliptic capsule* in its segment frame (shared/spec/hand-model.md: origin
at the proximal keypoint, +Y along the segment, +Z palmar, +X = Y x Z):

* a tapered elliptic cylinder (an elliptic cone) around the Y axis from y = y0
  to y = y1: at y0 its semi-axes are ``radius_z`` = thickness_scale * r(y0)
  along Z (front to back) and ``radius_x`` = broadness_scale * r(y0) along X,
  at y1 both times ``taper`` = r(y1) / r(y0). r(y) is the finger's radius
  profile (``finger_profile``): half the anatomy's thickness at the proximal
  joint, falling linearly to half the next segment's thickness at the next
  joint; a distal phalanx narrows at its parent's rate continued over its own
  length (the anatomy has no thickness at the tip). These are the "ruled
  surfaces for the skin" of thesis figure 4.3a; a finger is thinner at its
  tip than at its knuckle (default index: 9.5, 8.25, 7.25 mm at the three
  joints, 6.8 mm at the tip's cap);
* closed by two end caps, the ellipsoids centred on the axis at y0 and y1
  with the cone's cross-section there and semi-axis ``cap`` (times ``taper``
  at y1) = the Z semi-axis along Y, so the caps are round and the primitive
  convex;
* y1 = L (the segment length) for the proximal and middle phalanges and the
  thumb's metacarpal, whose caps at the joints overlap their neighbours'
  (the joints look round, as in the thesis's figure 4.3a); for the distal
  phalanges y1 + taper * cap = L, so that the rounded tip ends at the tip
  keypoint (the anatomy's fingertip is the end of the finger).
  ``tracker_shapes(..., tapered=False)`` gives the capsules of constant
  cross-section this module had before (fist at 640x480, 160 frames: 7.91 mm
  mean frame error with them, 6.82 mm tapered).

Default broadness (``BREADTH_TO_DEPTH``): finger breadth is slightly larger
than finger depth at the same level. Hand anthropometric surveys of adults
(e.g. Garrett 1971, "The adult human hand: some anthropometric and
biomechanical considerations", Human Factors 13(2); Greiner 1991, "Hand
anthropometry of U.S. Army personnel", Natick TR-92/011) report breadths at
the finger joints roughly 5 to 15 % larger than the depths there; we take
the round figure 1.1 (our reading of those tables, not a fitted value). The
synthetic hand uses 1.04 before its finger gaps are cut (``core.handmesh``),
so the two surfaces differ, as a tracker's model and a real hand do.

Rendering is analytic ray casting on the CPU (the thesis rendered all
samples "as one big texture on the GPU"), vectorised over many samples at
once. A ray through image pixel (u, v) starts at the camera centre with
direction ((u - cx - K01 * y) / fx, y, 1), y = (v - cy) / fy: pixel centres
at integer coordinates, the convention of ``core.render`` and
``core.recording.CameraCalibration.backproject``. With a direction whose z
is 1 the ray parameter t *is* the depth z of the hit. Each ray is mapped
into the sample's segment frame and X, Z are divided by the radii so that
the cross section at y0 becomes the unit circle (a linear map keeps t; along
Y it then grows or shrinks linearly to ``taper``); the primitive is the union
of the finite cone and the two full ellipsoids (every point of the cone's flat
ends lies inside a cap), so for a camera outside it its first hit is the
smallest positive entry among the cone's near root (kept where y0 <= y <= y1)
and the two ellipsoids'
near roots (the cone's, tapered, is a quadratic too, written out in ``_trace``).
Near roots use the cancellation-free form t = g / (sqrt(D) - b)
of a t^2 + 2 b t + g = 0, and the discriminant Lagrange's form
D = b^2 - a g = |d|^2 - |o x d|^2 (unit circle or sphere), which keeps
float32 accurate: depths agree with a float64 brute-force ray march to
about 1e-5 m, grazing silhouette rays included.

Speed (numpy only, no GPU): per sample, the ray directions of its patch are
affine in the patch indices (i, j), so every quantity that is linear in the
direction (eleven of them) is one small matrix product per chunk of
samples; about forty float32 operations a ray follow, without masked
selects (the nearest hit is the largest inverse depth, misses are NaN and
skipped by ``np.fmax``). Only the pixels inside the exact image bounds of
two spheres that enclose each capsule are traced (a sub-window per sample,
common to a chunk of samples of about 32k rays, which stays in the CPU
cache). ``render_sparse`` returns only the hits, as lists, for
``core.observation.DepthObservation.evaluate_sparse``: the tracker's fast
path, which never fills or scans dense (M, h, w) patches whose windows
must cover all samples of a segment (``benchmarks/bench_patches.py``
measures both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anatomy import Anatomy
from .errors import InvalidInputError
from .handmodel import FINGER_SEGMENTS, N_SEGMENTS

#: default side-to-side / front-to-back diameter of a phalanx (see the module docstring)
BREADTH_TO_DEPTH = 1.1
#: where the primitives of the segments that start inside the palm begin, as a fraction of the
#: segment's length. Seen from the palm's side the palm's distal pad covers a proximal phalanx up
#: to the palmar digital crease, about a third of its length from the MCP (our reading of the
#: crease-to-bone relations of Bugbee & Botte 1993, Clin. Orthop. 296); the thumb's metacarpal lies in the thenar eminence, whose
#: surface is the palm's for about half its length. A capsule there compares the palm's surface
#: with a finger's and rewards sliding the finger along its axis away from the palm (measured on
#: the fist capture: dhat of index_pp 2.57 mm at the true pose, 2.28 mm 6 mm distally; with the
#: primitive starting at 0.35 L: 1.86 mm, flat along the axis).
PROXIMAL_START = {1: 0.5, 4: 0.35, 7: 0.35, 10: 0.35, 13: 0.35}
#: segments that carry a primitive (the palm has no observation model, thesis 4.3.1)
PHALANX_SEGMENTS = np.arange(1, N_SEGMENTS)
#: distal phalanges: their rounded tip ends at the tip keypoint
DISTAL_SEGMENTS = FINGER_SEGMENTS[:, 2]
#: rays traced per chunk of samples (float32 temporaries of this many elements stay in cache)
CHUNK_RAYS = 1 << 15
#: a primitive nearer to the camera's plane than this (metres) has an unbounded projection
MIN_DEPTH = 1e-4


@dataclass(frozen=True)
class TrackerShapes:
    """The primitives of the tracker's hand, one per segment (index 0, the palm, is unused).

    length : (16,) float, metres, segment length L (proximal to distal keypoint)
    radius_x : (16,) float, metres, side-to-side semi-axis (along the segment's X)
    radius_z : (16,) float, metres, front-to-back semi-axis (along Z)
    cap : (16,) float, metres, semi-axis of the end caps along Y
    y0, y1 : (16,) float, metres, the cone's ends along Y (cap centres)
    has_model : (16,) bool, False for the palm (renders as nothing)
    taper : (16,) float, the cross-section at y1 over the one at y0 (radius_x, radius_z and
        cap above are those at y0; the cap at y1 has all three times ``taper``); 1 is a
        capsule of constant cross-section. Default: ones
    """

    length: np.ndarray
    radius_x: np.ndarray
    radius_z: np.ndarray
    cap: np.ndarray
    y0: np.ndarray
    y1: np.ndarray
    has_model: np.ndarray
    taper: np.ndarray | None = None

    def __post_init__(self):
        if self.taper is None:
            object.__setattr__(self, "taper", np.ones(N_SEGMENTS))
        for name in ("length", "radius_x", "radius_z", "cap", "y0", "y1", "has_model", "taper"):
            a = np.array(getattr(self, name), dtype=bool if name == "has_model" else float)
            if a.shape != (N_SEGMENTS,):
                raise InvalidInputError(f"tracker shapes: {name} must have 16 values, not {a.shape}")
            if a.dtype == float and not np.all(np.isfinite(a)):
                raise InvalidInputError(f"tracker shapes: {name} holds NaN or infinite values")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        m = self.has_model
        if np.any(self.radius_x[m] <= 0) or np.any(self.radius_z[m] <= 0) or np.any(self.cap[m] <= 0):
            raise InvalidInputError("tracker shapes: radii and caps must be positive")
        if np.any(self.taper[m] <= 0):
            raise InvalidInputError("tracker shapes: tapers must be positive")
        if np.any(self.y1[m] < self.y0[m]):
            raise InvalidInputError("tracker shapes: a cylinder ends before it starts (y1 < y0)")

    def extent(self) -> tuple[np.ndarray, np.ndarray]:
        """(16, 3) lower and upper corner of each primitive's bounding box in its segment frame, metres."""
        wide = np.maximum(self.taper, 1.0)          # the larger of the two ends' cross-sections
        lo = np.stack([-wide * self.radius_x, np.minimum(self.y0 - self.cap, self.y1 - self.taper * self.cap),
                       -wide * self.radius_z], axis=1)
        hi = np.stack([wide * self.radius_x, self.y1 + self.taper * self.cap, wide * self.radius_z], axis=1)
        return lo, hi


def tracker_shapes(anatomy: Anatomy, thickness_scale: float = 1.0,
                   broadness_scale: float | None = None,
                   proximal_start: dict | None = None, tapered: bool = True) -> TrackerShapes:
    """The tracker's primitives for ``anatomy`` (thesis 4.2.2: elongation, thickness, broadness).

    thickness_scale : factor on the anatomy's front-to-back diameter (radius_z = s * thickness / 2)
    broadness_scale : factor on the same diameter for the side-to-side one
        (radius_x = b * thickness / 2); default BREADTH_TO_DEPTH * thickness_scale
    proximal_start : {segment index: fraction of its length} where its primitive starts (y0);
        default PROXIMAL_START. The bases of the proximal phalanges and the thumb's metacarpal
        lie inside the palm's flesh, so their surface there is the palm's, not a capsule's
    tapered : the phalanges narrow toward the tip (``finger_profile``); False: capsules of
        constant cross-section (the shapes before the taper, for comparison)
    """
    for name, value in (("thickness_scale", thickness_scale), ("broadness_scale", broadness_scale)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise InvalidInputError(f"{name} must be a positive number, not {value!r}")
    if broadness_scale is None:
        broadness_scale = BREADTH_TO_DEPTH * thickness_scale
    length = np.asarray(anatomy.segment_lengths, dtype=float).copy()
    # the radius profile along each segment: r(y) = r_joint (1 - slope y / L)
    slope = finger_profile(anatomy) if tapered else np.zeros(N_SEGMENTS)
    half = 0.5 * np.asarray(anatomy.thickness, dtype=float)
    y0 = np.zeros(N_SEGMENTS)
    for segment, fraction in (PROXIMAL_START if proximal_start is None else proximal_start).items():
        if not 0.0 <= fraction < 1.0:
            raise InvalidInputError(f"proximal_start of segment {segment} must lie in 0..1, not {fraction!r}")
        y0[segment] = fraction * length[segment]
    y1 = length.copy()
    # the fingertip's cap ends at the tip keypoint: y1 + r(y1) = L (a (very short) distal
    # phalanx keeps at least a point-like cone)
    d = DISTAL_SEGMENTS
    r_tip_joint = thickness_scale * half[d]
    y1[d] = np.maximum((length[d] - r_tip_joint) / (1.0 - r_tip_joint * slope[d] / length[d]), 0.0)
    y0 = np.minimum(y0, y1)
    at = 1.0 - slope * y0 / length              # the profile's factor at y0 and at y1
    taper = (1.0 - slope * y1 / length) / at
    radius_z = thickness_scale * half * at
    radius_x = broadness_scale * half * at
    cap = radius_z.copy()
    has_model = np.ones(N_SEGMENTS, dtype=bool)
    has_model[0] = False
    return TrackerShapes(length, radius_x, radius_z, cap, y0, y1, has_model, taper)


def finger_profile(anatomy: Anatomy) -> np.ndarray:
    """(16,) the relative narrowing of every phalanx from its proximal joint to its far end.

    A phalanx's radius falls linearly from half its thickness at its proximal joint, r(y) =
    r_0 (1 - slope y / L): a proximal or middle phalanx to half its child's thickness at the
    next joint (the anatomy's thickness is given joint by joint, and a finger is a tapering
    ruled surface, thesis figure 4.3a), a distal phalanx at the rate of its parent continued
    over its own length (the fingertip narrows as the finger does; the anatomy has no thickness
    at the tip). Default right hand: index 0.13 / 0.12 / 0.09. The palm's entry is 0.
    """
    th = np.asarray(anatomy.thickness, dtype=float)
    length = np.asarray(anatomy.segment_lengths, dtype=float)
    slope = np.zeros(N_SEGMENTS)
    for chain in FINGER_SEGMENTS:
        for k in range(2):
            s, child = chain[k], chain[k + 1]
            slope[s] = max(0.0, 1.0 - th[child] / th[s])
        parent, tip = chain[1], chain[2]
        slope[tip] = min(slope[parent] * length[tip] / length[parent], 0.5)
    return slope


# ----------------------------------------------------------------------------
# argument checks


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InvalidInputError(f"camera matrix K must be a finite (3, 3) matrix with positive focal "
                                f"lengths, not {K.tolist()}")
    return K


def _check_call(shapes, segments, poses, K, size, stride):
    """The arguments every renderer takes, checked: (segments, poses, K, (rows, cols), stride)."""
    if not isinstance(shapes, TrackerShapes):
        raise InvalidInputError("shapes must be a TrackerShapes (see tracker_shapes)")
    seg, T = _check_samples(segments, poses)
    return seg, T, _check_K(K), _check_size(size), _check_stride(stride)


def _check_samples(segments, poses) -> tuple[np.ndarray, np.ndarray]:
    seg = np.asarray(segments)
    if seg.ndim != 1 or (seg.size and not np.issubdtype(seg.dtype, np.integer)):
        raise InvalidInputError(f"segments must be a (M,) integer array, not {seg.shape} {seg.dtype}")
    seg = seg.astype(np.intp)
    if seg.size and (seg.min() < 0 or seg.max() >= N_SEGMENTS):
        raise InvalidInputError(f"segment indices must lie in 0..{N_SEGMENTS - 1}")
    T = np.asarray(poses, dtype=float)
    if T.shape != (len(seg), 4, 4):
        raise InvalidInputError(f"poses must be (M, 4, 4) = ({len(seg)}, 4, 4), not {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InvalidInputError("poses hold NaN or infinite values")
    return seg, T


def _check_stride(stride) -> int:
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise InvalidInputError(f"stride must be a whole number >= 1, not {stride!r}")
    return int(stride)


def _check_size(size) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in size)
    except (TypeError, ValueError):
        raise InvalidInputError(f"patch size must be (h, w), not {size!r}") from None
    if h < 1 or w < 1:
        raise InvalidInputError(f"patch size must be positive, not {h}x{w}")
    return h, w


def _check_origins(origins, m: int) -> np.ndarray:
    o = np.asarray(origins)
    if o.shape != (m, 2) or (o.size and not np.issubdtype(o.dtype, np.integer)):
        raise InvalidInputError(f"origins must be (M, 2) = ({m}, 2) integer pixels (u0, v0), "
                                f"not {o.shape} {o.dtype}")
    return o.astype(np.int64)


def _project_boxes(shapes: TrackerShapes, seg: np.ndarray, T: np.ndarray, K: np.ndarray):
    """Image bounding boxes of the primitives' projections (conservative).

    Each capsule lies in the convex hull of two spheres about its cap centres
    (radius the largest semi-axis), so its projection lies in the hull of the
    spheres' projections. A sphere's exact extent in u (v likewise) follows
    from the two planes x = k z through the camera centre tangent to it:
    k = (Cx Cz +- r sqrt(Cx^2 + Cz^2 - r^2)) / (Cz^2 - r^2). This is much
    tighter than the projected corners of a bounding box when the segment is
    turned. With a skewed camera (K01 != 0) the corners of the bounding box
    are projected instead.

    Returns u_lo, u_hi, v_lo, v_hi (M,) float pixels, and (M,) bool ``whole``:
    the primitive reaches to or behind the camera's plane, so its projection
    is unbounded (callers then take everything). Primitives wholly behind the
    camera get empty ranges (lo = inf, hi = -inf).
    """
    if K[0, 1] != 0.0:
        return _project_corners(shapes, seg, T, K)
    R, t = T[:, :3, :3], T[:, :3, 3]
    r = np.maximum(np.maximum(shapes.radius_x[seg], shapes.radius_z[seg]), shapes.cap[seg]) \
        * np.maximum(shapes.taper[seg], 1.0)
    ends = np.stack([t + R[:, :, 1] * shapes.y0[seg][:, None], t + R[:, :, 1] * shapes.y1[seg][:, None]], 1)
    C = ends                                                                 # (M, 2, 3) sphere centres
    rr = r[:, None]
    cz = C[..., 2]
    front = cz - rr > MIN_DEPTH
    behind = cz + rr <= MIN_DEPTH
    den = cz * cz - rr * rr
    lo_hi = []
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, f, c in ((0, K[0, 0], K[0, 2]), (1, K[1, 1], K[1, 2])):
            ca = C[..., axis]
            root = rr * np.sqrt(np.maximum(ca * ca + cz * cz - rr * rr, 0.0))
            k_lo = (ca * cz - root) / den
            k_hi = (ca * cz + root) / den
            lo_hi.append((np.where(front, f * k_lo + c, np.inf).min(axis=1),
                          np.where(front, f * k_hi + c, -np.inf).max(axis=1)))
    (u_lo, u_hi), (v_lo, v_hi) = lo_hi
    whole = ~(front | behind).all(axis=1) | (front.any(axis=1) & behind.any(axis=1))
    return u_lo, u_hi, v_lo, v_hi, whole


def _project_corners(shapes: TrackerShapes, seg: np.ndarray, T: np.ndarray, K: np.ndarray):
    """As ``_project_boxes``, from the projected corners of the primitives' bounding boxes."""
    lo, hi = shapes.extent()
    corners = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(8, 3)
    local = np.where(corners[None] == 1, hi[seg][:, None, :], lo[seg][:, None, :])  # (M, 8, 3)
    cam = np.einsum("mij,mkj->mki", T[:, :3, :3], local) + T[:, None, :3, 3]       # (M, 8, 3)
    z = cam[..., 2]
    front = z > MIN_DEPTH
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (K[0, 0] * cam[..., 0] + K[0, 1] * cam[..., 1]) / z + K[0, 2]
        v = K[1, 1] * cam[..., 1] / z + K[1, 2]
    whole = front.any(axis=1) & ~front.all(axis=1)
    u_lo = np.where(front, u, np.inf).min(axis=1)
    u_hi = np.where(front, u, -np.inf).max(axis=1)
    v_lo = np.where(front, v, np.inf).min(axis=1)
    v_hi = np.where(front, v, -np.inf).max(axis=1)
    return u_lo, u_hi, v_lo, v_hi, whole


def _patch_boxes(shapes, seg, T, K, o, size, stride):
    """Per sample, the patch pixels (inclusive index ranges, clipped to the patch) that may
    see its primitive: i_lo, i_hi, j_lo, j_hi (M,) int64; empty where hi < lo."""
    h, w = size
    u_lo, u_hi, v_lo, v_hi, whole = _project_boxes(shapes, seg, T, K)
    with np.errstate(invalid="ignore"):
        j_lo = np.floor((u_lo - o[:, 0]) / stride)
        j_hi = np.ceil((u_hi - o[:, 0]) / stride)
        i_lo = np.floor((v_lo - o[:, 1]) / stride)
        i_hi = np.ceil((v_hi - o[:, 1]) / stride)
    j_lo[whole], i_lo[whole], j_hi[whole], i_hi[whole] = 0, 0, w - 1, h - 1
    empty = ~np.isfinite(j_lo) | ~np.isfinite(i_lo)
    out = []
    for v, top in ((i_lo, h - 1), (i_hi, h - 1), (j_lo, w - 1), (j_hi, w - 1)):
        out.append(np.clip(np.nan_to_num(v, nan=0.0, posinf=top + 1, neginf=-1), -1, top + 1))
    i_lo, i_hi, j_lo, j_hi = out
    i_lo, j_lo = np.maximum(i_lo, 0), np.maximum(j_lo, 0)
    i_hi, j_hi = np.minimum(i_hi, h - 1), np.minimum(j_hi, w - 1)
    i_hi[empty] = -1
    return (i_lo.astype(np.int64), i_hi.astype(np.int64), j_lo.astype(np.int64), j_hi.astype(np.int64))


# ----------------------------------------------------------------------------
# ray casting


def _trace(shapes: TrackerShapes, seg, T, K, o, size, stride):
    """Trace the samples' rays chunk by chunk (checked arguments as in ``render_patches``).

    Yields (idx (n,) sample indices, i0 (n,), j0 (n,) int64 patch pixel of each
    sub-window's corner, depth (n, hs, ws) float32, inf = miss): sub-window pixel
    (a, b) of sample idx[k] is its patch pixel (i0[k] + a, j0[k] + b). Samples
    whose primitive cannot be seen in the patch (or the palm) are not yielded.
    """
    h, w = size
    m = len(seg)
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    # ray direction of patch pixel (i, j) = p + i * q + j * r (camera frame, z = 1)
    yv = (o[:, 1] - cy) / fy
    p = np.stack([(o[:, 0] - cx - skew * yv) / fx, yv, np.ones(m)], axis=1)        # (M, 3)
    q = np.array([-skew * stride / (fx * fy), stride / fy, 0.0])
    r = np.array([stride / fx, 0.0, 0.0])
    # into the segment frame, X and Z divided by the radii: A = S R^T, origin = -A t
    rx, rz = shapes.radius_x[seg], shapes.radius_z[seg]
    scale = np.stack([1.0 / rx, np.ones(m), 1.0 / rz], axis=1)                      # (M, 3)
    A = np.swapaxes(T[:, :3, :3], 1, 2) * scale[:, :, None]                          # (M, 3, 3)
    O = -np.einsum("mij,mj->mi", A, T[:, :3, 3])                                     # (M, 3)
    P = np.einsum("mij,mj->mi", A, p)
    Q = A @ q                                                                         # (M, 3)
    R = A @ r
    c = shapes.cap[seg]
    y0, y1 = shapes.y0[seg], shapes.y1[seg]
    # Quadratics a t^2 + 2 b t + g = 0 with the discriminant in Lagrange's form,
    # b^2 - a g = |D|^2 - |O x D|^2 (for a unit circle or sphere), which avoids the
    # cancellation of b^2 against a g (both ~ (distance / radius)^4) in float32.
    # Every term that is linear in the ray direction is a "field": per-sample
    # coefficients (M, 3) dotted with D = P + i Q + j R.
    w0 = (O[:, 1] - y0) / c                   # cap centres' offsets in the caps' unit space
    w1 = (O[:, 1] - y1) / c
    zero = np.zeros(m)
    coef = {
        "dx": (1.0 + zero, zero, zero), "dy": (zero, 1.0 + zero, zero), "dz": (zero, zero, 1.0 + zero),
        "b": (O[:, 0], zero, O[:, 2]),                   # cylinder's half b
        "cy": (O[:, 2], zero, -O[:, 0]),                 # y component of O x D (shared by all three)
        "b0": (O[:, 0], w0 / c, O[:, 2]), "b1": (O[:, 0], w1 / c, O[:, 2]),
        "cx0": (zero, -O[:, 2] / c, w0), "cz0": (-w0, O[:, 0] / c, zero),
        "cx1": (zero, -O[:, 2] / c, w1), "cz1": (-w1, O[:, 0] / c, zero),
    }
    names = list(coef)
    slot = {name: n for n, name in enumerate(names)}
    k = np.stack([np.stack(coef[name], axis=1) for name in names])                # (F, M, 3)
    # field value at patch pixel (i, j) = fp + i fq + j fr
    fp, fq, fr = (np.einsum("fmi,mi->fm", k, V) for V in (P, Q, R))            # (F, M) each
    # The tapered side is a cone about Y with radius rho(y) = 1 + kappa (y - y0) in this space
    # (1 at y0, taper at y1): with e = rho at the origin's y, the quadratic is
    # (dx^2 + dz^2 - kappa^2 dy^2) t^2 + 2 (b - kappa e dy) t + (Ox^2 + Oz^2 - e^2) = 0, and its
    # discriminant, in the same Lagrange-like form, e^2 (dx^2 + dz^2) - cy^2
    # - 2 kappa e dy b + kappa^2 dy^2 (Ox^2 + Oz^2) (kappa = 0: the cylinder's a - cy^2).
    tau = shapes.taper[seg]
    span = y1 - y0
    kappa = np.divide(tau - 1.0, span, out=np.zeros(m), where=span > 0)
    e = 1.0 + kappa * (O[:, 1] - y0)
    oxz = O[:, 0] ** 2 + O[:, 2] ** 2
    g_cone = oxz - e * e
    g0 = oxz - 1.0 + w0 ** 2
    # the far cap: the near cap's ellipsoid times tau, i.e. a unit sphere once every axis is
    # divided by tau; multiplied through by tau^2, its b and cross products keep their fields
    g1 = oxz + w1 ** 2 - tau * tau
    inv_c2 = 1.0 / (c * c)

    # Each primitive covers only a part of its patch: trace, per sample, the part that holds
    # the projection of its two bounding spheres (a common sub-window size per chunk of
    # samples). The rays of sub-window pixel (a, b) are those of patch
    # pixel (i0 + a, j0 + b).
    i_lo, i_hi, j_lo, j_hi = _patch_boxes(shapes, seg, T, K, o, (h, w), stride)
    active = np.flatnonzero(shapes.has_model[seg] & (i_hi >= i_lo) & (j_hi >= j_lo))
    # larger boxes first, so that a chunk's common sub-window wastes little
    order = active[np.argsort(-((i_hi - i_lo + 1) * (j_hi - j_lo + 1))[active], kind="stable")]
    f32 = np.float32
    start = 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        while start < len(order):
            first = order[start]
            chunk = max(1, CHUNK_RAYS // int((i_hi[first] - i_lo[first] + 1) * (j_hi[first] - j_lo[first] + 1)))
            idx = order[start:start + chunk]
            start += len(idx)
            hs = int((i_hi[idx] - i_lo[idx]).max() + 1)
            ws = int((j_hi[idx] - j_lo[idx]).max() + 1)
            # sub-windows inside the patch (hs <= h, ws <= w)
            i0 = np.minimum(i_lo[idx], h - hs)
            j0 = np.minimum(j_lo[idx], w - ws)
            # all fields of the chunk in one matrix product: (F * n, 3) @ (3, hs * ws), each
            # field a contiguous (n, hs * ws) block (long inner loops for the ufuncs below)
            basis = np.ones((3, hs * ws), dtype=f32)
            basis[1] = np.repeat(np.arange(hs, dtype=f32), ws)
            basis[2] = np.tile(np.arange(ws, dtype=f32), hs)
            shifted = fp[:, idx] + i0 * fq[:, idx] + j0 * fr[:, idx]
            cf = np.stack([shifted, fq[:, idx], fr[:, idx]], axis=-1).astype(f32)   # (F, n, 3)
            fields = (cf.reshape(-1, 3) @ basis).reshape(len(names), len(idx), hs * ws)

            def F(name):            # (n, hs * ws) float32 values of a linear field
                return fields[slot[name]]

            def col(v):             # (n, 1) float32 per-sample constant
                return v[idx].astype(f32)[:, None]

            dx, dy, dz = F("dx"), F("dy"), F("dz")
            a = dx * dx
            a += dz * dz
            cy2 = F("cy") ** 2
            # Nearest hit as the largest inverse depth: misses give NaN (fmax skips it),
            # hits behind the camera negative values (below the start, 0), and no masked
            # select is needed (np.where costs ~5 ns a pixel, ten times an arithmetic op).
            # the side: near root, kept where its y lies between the cap centres
            b = F("b")
            ke = col(kappa * e)
            kdy = col(kappa) * dy
            disc = a * col(e * e)
            disc -= cy2
            disc -= f32(2.0) * ke * dy * b
            disc += kdy * kdy * col(oxz)
            t = col(g_cone) / (np.sqrt(disc) - (b - ke * dy))
            y = col(O[:, 1]) + t * dy
            inv = ((y >= col(y0)) & (y <= col(y1))) / t
            # the two caps (unit spheres once Y is divided by c, the far one also every axis
            # by tau): |D_k|^2 = a + Dy^2 / c^2
            a += dy * dy * col(inv_c2)
            for k, gk in ((0, g0), (1, g1)):
                cx, cz = F(f"cx{k}"), F(f"cz{k}")
                disc = a * col(tau * tau) if k == 1 else a.copy()
                disc -= cy2
                disc -= cx * cx
                disc -= cz * cz
                np.fmax(inv, (np.sqrt(disc) - F(f"b{k}")) / col(gk), out=inv)
            np.fmax(inv, f32(0.0), out=inv)
            best = f32(1.0) / inv                    # 1 / 0 = inf where nothing is hit
            yield idx, i0, j0, best.reshape(len(idx), hs, ws)




def render_patches(shapes: TrackerShapes, segments, poses, K, origins, size, stride: int = 1) -> np.ndarray:
    """Depth patches of many pose samples of phalanges, by analytic ray casting.

    shapes : TrackerShapes (``tracker_shapes``)
    segments : (M,) int, the segment of every sample (0, the palm, renders as nothing)
    poses : (M, 4, 4) float, segment frame -> camera frame (OpenCV), metres
    K : (3, 3) float, pixels, the camera matrix
    origins : (M, 2) int, image pixel (u0, v0) of every patch's top-left pixel
    size : (h, w) patch size in patch pixels
    stride : patch pixel (i, j) is image pixel (u0 + j * stride, v0 + i * stride)
    Returns (M, h, w) float32, metres: camera z of the nearest hit, np.inf where the
    ray misses (or the primitive lies behind the camera).
    """
    seg, T, K, (h, w), stride = _check_call(shapes, segments, poses, K, size, stride)
    o = _check_origins(origins, len(seg))
    m = len(seg)
    out = np.full((m, h, w), np.inf, dtype=np.float32)
    # slices per sample: cheaper than one fancy-indexed scatter (~10 ns a pixel)
    for idx, i0, j0, best in _trace(shapes, seg, T, K, o, (h, w), stride):
        hs, ws = best.shape[1:]
        for m_, r_, c_, patch in zip(idx.tolist(), i0.tolist(), j0.tolist(), best):
            out[m_, r_:r_ + hs, c_:c_ + ws] = patch
    return out


def render_sparse(shapes: TrackerShapes, segments, poses, K, image_shape, stride: int = 1):
    """The model pixels of many pose samples, without dense patches (the tracker's fast path).

    Only the image pixels of the stride grid (u and v multiples of ``stride``)
    inside the image are traced, each sample's within the projection of its
    primitive's bounding box; only hits are returned. ``core.observation``'s
    ``DepthObservation.evaluate_sparse`` scores them. The same depths as
    ``render_patches`` with any patch covering the sample (origins on the grid).

    shapes, segments (M,), poses (M, 4, 4), K (3, 3): as for ``render_patches``
    image_shape : (H, W) pixels
    Returns sample (n,) int64 (index into the M samples; in no particular order), pixel (n,)
    int64 flat image index v * W + u, depth (n,) float32 metres (camera z).
    """
    seg, T, K, (H, W), stride = _check_call(shapes, segments, poses, K, image_shape, stride)
    m = len(seg)
    size = (-(-H // stride), -(-W // stride))
    parts_s, parts_p, parts_z = [], [], []
    for idx, i0, j0, best in _trace(shapes, seg, T, K, np.zeros((m, 2), dtype=np.int64), size, stride):
        n, hs, ws = best.shape
        # boolean-mask selection: several times faster than nonzero plus fancy indexing
        hit = best < np.inf
        offsets = (np.arange(hs)[:, None] * W + np.arange(ws)[None, :]).reshape(-1) * stride
        corner = (i0 * W + j0) * stride
        parts_z.append(best[hit])
        hit = hit.reshape(n, hs * ws)
        parts_p.append((corner[:, None] + offsets[None, :])[hit])
        parts_s.append(np.broadcast_to(idx[:, None], hit.shape)[hit])
    if not parts_s:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
    return np.concatenate(parts_s), np.concatenate(parts_p), np.concatenate(parts_z)


def patch_windows(shapes: TrackerShapes, segments, poses, K, image_shape, margin_px: int = 2,
                  stride: int = 1) -> tuple[np.ndarray, tuple[int, int]]:
    """Patch origins and one common patch size that cover every sample's projection.

    One window per segment (the data patch "around the predicted position",
    thesis 4.3.1): the bounding box, in image pixels, of the projected
    bounding-box corners of all given samples of that segment, widened by
    ``margin_px`` and clipped to the image (pixels outside it are never
    compared). All samples of a segment share its window; the patch size is
    the largest window of the call (smaller windows grow about their centre,
    so one (M, h, w) array holds every patch; parts outside the image are
    ignored by ``core.observation``). Corners at or behind the camera's plane
    are ignored; a segment whose samples project nowhere inside the image
    gets a window at the image corner nearest to it (it renders misses).

    shapes, segments (M,), poses (M, 4, 4), K (3, 3): as for ``render_patches``
    image_shape : (H, W) pixels
    Returns origins (M, 2) int64 (u0, v0) and size (h, w) in patch pixels
    (a window of (h - 1) * stride + 1 by (w - 1) * stride + 1 image pixels).
    """
    seg, T, K, (H, W), stride = _check_call(shapes, segments, poses, K, image_shape, stride)
    margin = int(margin_px)
    if margin < 0:
        raise InvalidInputError(f"margin_px must be >= 0, not {margin_px!r}")
    m = len(seg)
    if m == 0:
        return np.zeros((0, 2), dtype=np.int64), (1, 1)
    u_lo, u_hi, v_lo, v_hi, crossing = _project_boxes(shapes, seg, T, K)
    # a box crossing the camera's plane projects unboundedly: take the whole image
    u_lo[crossing], v_lo[crossing] = 0.0, 0.0
    u_hi[crossing], v_hi[crossing] = W - 1.0, H - 1.0
    segs, inverse = np.unique(seg, return_inverse=True)
    n = len(segs)
    box = np.empty((n, 4))
    for k, agg in enumerate((np.minimum, np.maximum, np.minimum, np.maximum)):
        vals = (u_lo, u_hi, v_lo, v_hi)[k]
        init = np.inf if agg is np.minimum else -np.inf
        acc = np.full(n, init)
        agg.at(acc, inverse, vals)
        box[:, k] = acc
    seen = np.isfinite(box).all(axis=1)
    box[~seen] = 0.0
    c0 = np.clip(np.floor(box[:, 0]) - margin, 0, W - 1)
    c1 = np.clip(np.ceil(box[:, 1]) + margin, 0, W - 1)
    r0 = np.clip(np.floor(box[:, 2]) - margin, 0, H - 1)
    r1 = np.clip(np.ceil(box[:, 3]) + margin, 0, H - 1)
    # boxes entirely off the image were clipped to a line on its border: fine (misses)
    need_w = np.ceil((c1 - c0) / stride).astype(np.int64) + 1
    need_h = np.ceil((r1 - r0) / stride).astype(np.int64) + 1
    w, h = int(need_w.max()), int(need_h.max())
    # grow every window about its centre to the common size
    u0 = np.round(0.5 * (c0 + c1) - 0.5 * (w - 1) * stride).astype(np.int64)
    v0 = np.round(0.5 * (r0 + r1) - 0.5 * (h - 1) * stride).astype(np.int64)
    # keep each window's own box inside the grown window (rounding)
    u0 = np.minimum(u0, c0.astype(np.int64))
    v0 = np.minimum(v0, r0.astype(np.int64))
    origins = np.stack([u0[inverse], v0[inverse]], axis=1)
    return origins, (h, w)


def render_full(shapes: TrackerShapes, poses, K, image_shape) -> np.ndarray:
    """Depth image of all 15 phalanges of one hand pose (for debugging pictures).

    poses : (16, 4, 4) segment -> camera transforms; K (3, 3); image_shape (H, W)
    Returns (H, W) float32 metres, np.inf where no phalanx is hit.
    """
    T = np.asarray(poses, dtype=float)
    if T.shape != (N_SEGMENTS, 4, 4):
        raise InvalidInputError(f"poses must be (16, 4, 4), not {T.shape}")
    H, W = _check_size(image_shape)
    seg = PHALANX_SEGMENTS
    depth = render_patches(shapes, seg, T[seg], K, np.zeros((len(seg), 2), dtype=np.int64), (H, W))
    return depth.min(axis=0)


def surface_distance(shapes: TrackerShapes, segments, poses, points) -> np.ndarray:
    """Approximate signed distances of points from phalanx primitives at many poses.

    segments : one phalanx (1..15) for all poses, or (M,) one per pose; poses : (M, 4, 4)
    segment -> camera; points : (P, 3) camera-frame points for every pose, or (M, P, 3) a set
    per pose, metres. Returns (M, P) float32 metres, negative inside.

    Each of the primitive's three parts (the cone between y0 and y1, the two end ellipsoids) is
    measured along the ray from its axis (the cone: from the axis point at the same y; a cap:
    from its centre): the distance is (n - 1) times the part's radius in the point's direction,
    n being the point's radius in the part's unit space (X, Y, Z divided by its semi-axes). This
    is exact for spheres and round cylinders and within about 0.1 mm of the true distance for the
    tracker's nearly round, slightly tapering phalanges (semi-axes 1.1 : 1; a dense surface
    sampling in the tests); the union's distance is the smallest of the three.
    """
    T = np.asarray(poses, dtype=float)
    q = np.asarray(points, dtype=float)
    if (T.ndim != 3 or T.shape[1:] != (4, 4) or q.shape[-1:] != (3,) or q.ndim not in (2, 3)
            or (q.ndim == 3 and len(q) != len(T))):
        raise InvalidInputError(f"poses must be (M, 4, 4) and points (P, 3) or (M, P, 3), not {T.shape}, {q.shape}")
    seg = np.broadcast_to(np.asarray(segments), (len(T),)).astype(np.int64)
    if np.any(seg < 1) or np.any(seg >= N_SEGMENTS) or not np.all(shapes.has_model[seg]):
        raise InvalidInputError(f"segment(s) {np.unique(seg).tolist()} include one without a primitive "
                                f"(phalanges are 1..15)")
    # single precision from here: the offsets from the segment are centimetres (float32 resolves
    # them to about 10 nm), and half the memory traffic of float64 is most of the gain (the
    # tracker's data-to-model term measures 960 samples against 64 points per level)
    f32 = np.float32
    rx, rz, c = (a[seg][:, None].astype(f32) for a in (shapes.radius_x, shapes.radius_z, shapes.cap))
    y0, y1, taper = (a[seg][:, None].astype(f32) for a in (shapes.y0, shapes.y1, shapes.taper))
    # points in every pose's segment frame, R^T (q - t): (M, P, 3); the difference in double
    # precision (both are half a metre from the camera)
    offset = (q if q.ndim == 3 else q[None]) - T[:, None, :3, 3]
    local = np.matmul(offset.astype(f32), T[:, :3, :3].astype(f32))
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    radial = np.hypot(x, z)
    rho = np.hypot(x / rx, z / rz)                        # the unit-space radius at y0's cross-section
    tiny = f32(1e-9)
    smallest = np.minimum(np.minimum(rx, rz), c)

    def from_centre(offset_y, scale):
        # (n - 1) times the part's radius along the point's direction, |q - c| / n (its
        # smallest semi-axis at the centre itself)
        n = np.sqrt((rho / scale) ** 2 + (offset_y / (scale * c)) ** 2)
        along = np.where(n > tiny, np.hypot(radial, offset_y) / np.maximum(n, tiny), scale * smallest)
        return (n - 1.0) * along

    best = np.minimum(from_centre(y - y0, f32(1.0)), from_centre(y - y1, taper))
    span = y1 - y0
    level = 1.0 + (taper - 1.0) * (y - y0) / np.where(span > 0, span, f32(1.0))   # the cone's factor at y
    along = np.where(rho > tiny, radial / np.maximum(rho, tiny), np.minimum(rx, rz))
    cone = (rho - level) * along
    return np.where((y >= y0) & (y <= y1) & (span > 0), np.minimum(best, cone), best)

__all__ = ["BREADTH_TO_DEPTH", "PHALANX_SEGMENTS", "TrackerShapes", "finger_profile", "tracker_shapes", "render_patches",
           "render_sparse",
           "patch_windows", "render_full", "surface_distance"]
