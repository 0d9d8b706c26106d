"""Local proposals of the segment trackers (thesis 4.3 and 4.3.4).

Every segment's local tracker draws pose samples from a proposal: uniform
kernels around a few centres, each of the six parameters uniform within its
own half-range ("we can bend our fingers faster than we can spread them").
Per frame the tracker runs several hierarchy levels (thesis: 10): the first
samples a large region around the prediction, every later one places kernels
at the S' = 5 best samples of the previous level (:func:`best_samples`) and
shrinks them (:func:`level_scale`). Between frames, each segment's pose is
predicted at constant velocity (:func:`predict_constant_velocity`), and the
global hand motion of an ICP can be applied to all segments
(:func:`apply_global_motion`).

Poses are (..., 4, 4) segment-to-camera transforms in metres.

Our choices beyond the thesis text:

* Perturbations act in the centre's own segment frame: rotation
  R = R_centre Rx(d_flex) Rz(d_abd) Ry(d_twist) (the joint-angle order of
  hand-model.md, so the half-ranges read as flexion, abduction and twist of
  the segment), translation t = t_centre + R_centre d_t. A local frame lets
  the ranges follow the anatomy (along the bone, across it, palmar) whatever
  the camera's viewpoint.
* Each centre is kept as the first of its samples, so the best pose of a
  level is never lost by resampling.
* The shrinking schedule is geometric, a factor ``shrink`` (0.75) per level,
  so the last of the thesis's 10 levels samples at 7.5 % of the first level's
  ranges (of the tracker's 15, at 1.8 %); the thesis says only "first large,
  then smaller".
* The default half-ranges (:data:`DEFAULT_RANGES`, for the default 187 mm
  hand; :func:`default_ranges` scales their translations to an anatomy) are
  our first guess for a 30 Hz capture after the prediction, to be tuned on
  recordings. The four fingers' proximal phalanges turn as far as the other
  phalanges but move their origins (the knuckles, which move with the palm)
  less (:data:`PROXIMAL_RANGES`, measured).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anatomy import DEFAULT_HAND_LENGTH
from .errors import InvalidInputError
from .handmodel import FINGER_SEGMENTS, N_SEGMENTS, ROOT_SEGMENTS, SEGMENT_NAMES
from .transforms import invert_transform, joint_rotation

#: thesis 4.3.4: hierarchy levels per frame and kernels kept between levels (S')
DEFAULT_LEVELS = 10
DEFAULT_KEEP = 5
#: kernel size factor from one level to the next (ours; the thesis says only "shrinking")
DEFAULT_SHRINK = 0.75


@dataclass(frozen=True)
class SamplingRanges:
    """Half-ranges of one segment's uniform proposal kernel.

    translation : (x, y, z) metres, along the centre's segment axes
        (y along the bone, z palmar, x = y cross z)
    rotation : (flex, abd, twist) radians, about the centre's X, Z and Y
    """

    translation: tuple = (0.01, 0.01, 0.01)
    rotation: tuple = (0.2, 0.2, 0.2)

    def __post_init__(self):
        t = np.asarray(self.translation, dtype=float)
        r = np.asarray(self.rotation, dtype=float)
        if t.shape != (3,) or r.shape != (3,):
            raise InvalidInputError(f"sampling ranges need 3 translations and 3 rotations, not "
                                    f"{t.shape} and {r.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(r)) and np.all(t >= 0)
                and np.all(r >= 0)):
            raise InvalidInputError(f"sampling half-ranges must be finite and >= 0: "
                                    f"translation {t.tolist()}, rotation {r.tolist()}")
        object.__setattr__(self, "translation", tuple(float(v) for v in t))
        object.__setattr__(self, "rotation", tuple(float(v) for v in r))

    def scaled(self, factor: float) -> "SamplingRanges":
        """The same kernel with every half-range times ``factor`` (>= 0)."""
        if not np.isfinite(factor) or factor < 0:
            raise InvalidInputError(f"sampling range scale must be >= 0, not {factor}")
        return SamplingRanges(tuple(v * factor for v in self.translation),
                              tuple(v * factor for v in self.rotation))


# Defaults, first hierarchy level of a frame (deviations from the prediction).
# The palm carries the whole hand: the wrist flexes and the forearm turns the
# palm about its long axis (twist) faster than the wrist deviates sideways.
# Finger phalanges flex fast (an MCP sweeps 90 degrees in a few frames of a
# grasp) and spread little; a phalanx's origin moves mostly palmar (its z)
# when its parent flexes, little along its own bone. The thumb's TM joint
# moves in two directions alike and turns more about the bone than a finger.
PALM_RANGES = SamplingRanges(translation=(0.015, 0.015, 0.015),
                             rotation=tuple(np.radians((15.0, 10.0, 15.0))))
FINGER_RANGES = SamplingRanges(translation=(0.008, 0.006, 0.015),
                               rotation=tuple(np.radians((25.0, 8.0, 5.0))))
THUMB_RANGES = SamplingRanges(translation=(0.012, 0.008, 0.012),
                              rotation=tuple(np.radians((20.0, 20.0, 10.0))))
#: a finger's proximal phalanx turns about its knuckle, and the knuckle (its origin, the MCP)
#: moves with the palm, whose motion the ICP and the palm's own samples carry: its proposal turns
#: it as far as a finger's other phalanges but moves its origin at PROXIMAL_TRANSLATION of theirs.
#: With the full translations the proximal phalanges slid to fit their data and pulled the palm
#: along through the proximity constraints: on occlusion level 0, where the palm stays put, it
#: drifted 2.5 mm and 2-4 degrees while the fingers spread. Measured, mean frame error at 320x240
#: (docs/tracking.md, "The palm's drift"): occlusion levels 0-4 1.73 / 1.65 / 2.01 / 2.54 / 4.72 ->
#: 1.19 / 1.20 / 1.96 / 1.71 / 3.75 mm; fist, seeds 0-5, mean 2.78 -> 2.69; phone / camera
#: 4.92 (seeds 0-2) / 6.84 -> 4.34 / 5.18; cup 7.51 -> 8.07. 0.15 lost the phone, 0.5 the fist
PROXIMAL_TRANSLATION = 0.3
PROXIMAL_RANGES = SamplingRanges(translation=tuple(PROXIMAL_TRANSLATION * v for v in FINGER_RANGES.translation),
                                 rotation=FINGER_RANGES.rotation)

#: default first-level kernel per segment, in SEGMENT_NAMES order
DEFAULT_RANGES = tuple(
    PALM_RANGES if s == 0 else THUMB_RANGES if s in FINGER_SEGMENTS[0]
    else PROXIMAL_RANGES if s in ROOT_SEGMENTS[1:] else FINGER_RANGES
    for s in range(N_SEGMENTS))


def _check_poses(poses, what: str, count: int | None = None) -> np.ndarray:
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or (count is not None and len(poses) != count):
        want = f"({count}, 4, 4)" if count is not None else "(N, 4, 4)"
        raise InvalidInputError(f"{what} must be {want}, not {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InvalidInputError(f"{what} contain NaN or infinite values")
    return poses


def sample_around(centres: np.ndarray, ranges: SamplingRanges, n: int,
                  rng: np.random.Generator, keep_centres: bool = True) -> np.ndarray:
    """n pose samples from uniform kernels at K centres (thesis 4.3, 4.3.4).

    centres : (K, 4, 4) segment-to-camera poses, metres (e.g. from best_samples,
        best first); ranges : the kernel's half-ranges; n >= K samples in all
    rng : numpy Generator (the caller seeds it)
    keep_centres : the first sample of every kernel is its centre, unperturbed

    Returns (n, 4, 4), grouped by centre: centre k's n // K samples (one more
    for the first n % K centres) follow those of centre k - 1. Each
    perturbation is uniform in [-half, half] per parameter: rotation
    R_c Rx(d_flex) Rz(d_abd) Ry(d_twist), translation t_c + R_c (dx, dy, dz).
    """
    centres = _check_poses(centres, "sampling centres")
    return sample_segments(centres[None], [ranges], n, rng, keep_centres=keep_centres)[0]


def sample_segments(centres: np.ndarray, ranges, n: int, rng: np.random.Generator, scale: float = 1.0,
                    keep_centres: bool = True) -> np.ndarray:
    """``sample_around`` for S segments at once, each its own kernels (the tracker's level).

    centres : (S, K, 4, 4) every segment's K centres, metres; ranges : S SamplingRanges, each
    scaled by ``scale`` (``level_scale``). Returns (S, n, 4, 4). The random numbers are drawn
    in the order of S calls of ``sample_around`` (segment by segment), so the samples are the
    same as theirs.
    """
    centres = np.asarray(centres, dtype=float)
    if centres.ndim != 4 or centres.shape[2:] != (4, 4):
        raise InvalidInputError(f"sampling centres must be (S, K, 4, 4), not {centres.shape}")
    if not np.all(np.isfinite(centres)):
        raise InvalidInputError("sampling centres contain NaN or infinite values")
    n_seg, k = centres.shape[:2]
    if len(ranges) != n_seg:
        raise InvalidInputError(f"need one sampling range per segment: {len(ranges)} ranges, {n_seg} segments")
    if not isinstance(n, (int, np.integer)) or k == 0 or n < k:
        raise InvalidInputError(f"need at least one sample per centre: n={n!r}, {k} centres")
    if not np.isfinite(scale) or scale < 0:
        raise InvalidInputError(f"sampling range scale must be >= 0, not {scale}")
    counts = np.full(k, n // k)
    counts[: n % k] += 1
    owner = np.repeat(np.arange(k), counts)
    half_r = np.array([r.rotation for r in ranges]) * scale                        # (S, 3)
    half_t = np.array([r.translation for r in ranges]) * scale
    draws = rng.uniform(-1.0, 1.0, (n_seg, 2, n, 3))
    d_rot = draws[:, 0] * half_r[:, None]
    d_t = draws[:, 1] * half_t[:, None]
    if keep_centres:
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        d_rot[:, first] = 0.0
        d_t[:, first] = 0.0
    c = centres[:, owner]                                                           # (S, n, 4, 4)
    out = np.empty((n_seg, n, 4, 4))
    out[..., :3, :3] = c[..., :3, :3] @ joint_rotation(d_rot)
    out[..., :3, 3] = (c[..., :3, :3] @ d_t[..., None])[..., 0] + c[..., :3, 3]
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return out


def best_samples(log_weights: np.ndarray, poses: np.ndarray, k: int = DEFAULT_KEEP,
                 return_indices: bool = False):
    """The k highest-weighted samples, best first (thesis 4.3.4: S' = 5).

    log_weights : (N,) log posterior weights (e.g. a belief of belief_propagation; -inf allowed)
    poses : (N, 4, 4) the samples
    Returns (min(k, N), 4, 4) poses, and their (min(k, N),) indices with
    ``return_indices``. Ties keep the lower index first.
    """
    w = np.asarray(log_weights, dtype=float)
    poses = _check_poses(poses, "samples")
    if w.shape != (len(poses),):
        raise InvalidInputError(f"need one weight per sample: {w.shape} weights, {len(poses)} poses")
    if np.any(np.isnan(w)):
        raise InvalidInputError("sample weights hold NaN")
    if not isinstance(k, (int, np.integer)) or k < 1:
        raise InvalidInputError(f"number of kept samples must be >= 1, not {k!r}")
    order = np.argsort(-w, kind="stable")[:k]
    return (poses[order], order) if return_indices else poses[order]


def level_scale(level: int, levels: int = DEFAULT_LEVELS, shrink: float = DEFAULT_SHRINK) -> float:
    """Kernel size of hierarchy ``level`` (0-based) relative to the first: shrink ** level.

    Geometric: every level shrinks the kernels by the same factor, so the
    last of 10 levels samples at 0.75^9 = 0.075 of the first level's ranges
    (a 25-degree flexion range ends at about 2 degrees, a 15 mm shift at
    about 1 mm, near the range data's accuracy). ``levels`` only validates
    ``level``.
    """
    if not isinstance(levels, (int, np.integer)) or levels < 1:
        raise InvalidInputError(f"number of hierarchy levels must be >= 1, not {levels!r}")
    if not isinstance(level, (int, np.integer)) or not 0 <= level < levels:
        raise InvalidInputError(f"hierarchy level must be 0..{levels - 1}, not {level!r}")
    if not (np.isfinite(shrink) and 0 < shrink <= 1):
        raise InvalidInputError(f"kernel shrink factor per level must be in (0, 1], not {shrink}")
    return float(shrink ** level)


def _step_angle(rotation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (...,) rotation angle, radians."""
    cos = (np.trace(rotation, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def predict_constant_velocity(previous: np.ndarray, current: np.ndarray, damping: float = 1.0,
                              max_step_angle: float | None = None,
                              max_step: float | None = None) -> np.ndarray:
    """Per-segment constant-velocity prediction of the next pose (thesis 4.3.4).

    previous, current : (S, 4, 4) segment poses of the last two frames (S = 16
        for a hand, any S works), segment-to-camera, metres
    damping : fraction of the last step applied again, in [0, 1]: 1 is the
        thesis's linear prediction current @ inv(previous) @ current (the
        same rigid step once more); smaller values scale the step's rotation
        angle (about its own axis) and its translation
    max_step_angle (radians), max_step (metres of the segment origin): a step
        larger than these is no plausible velocity (a corrected jump of the
        tracker) and is not extrapolated: that segment's prediction is its
        current pose, as in core.objecttracking. None: no limit.

    Returns (S, 4, 4).
    """
    previous = _check_poses(previous, "previous segment poses")
    current = _check_poses(current, "current segment poses", len(previous))
    if not (np.isfinite(damping) and 0.0 <= damping <= 1.0):
        raise InvalidInputError(f"velocity damping must be in [0, 1], not {damping}")
    from scipy.spatial.transform import Rotation

    # the step in each segment's own frame: current = previous @ step
    step = invert_transform(previous) @ current
    angle = _step_angle(step[:, :3, :3])
    # the step's rotation goes through a rotation vector also at damping 1: that projects it back
    # onto a rotation. Composed as it is, rounding grows geometrically from frame to frame (the
    # step is taken again on its own result): at the thesis's constant velocity (1) a track of
    # 30 frames had rotations 1e-6 off orthonormal, and later poses overflowed. The result is
    # projected too, so that rounding in ``current`` is not handed on either
    rotvec = Rotation.from_matrix(step[:, :3, :3]).as_rotvec() * damping
    step[:, :3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    step[:, :3, 3] *= damping
    predicted = current @ step
    predicted[:, :3, :3] = Rotation.from_matrix(predicted[:, :3, :3]).as_matrix()
    hold = np.zeros(len(current), dtype=bool)
    if max_step_angle is not None:
        hold |= angle > max_step_angle
    if max_step is not None:
        hold |= np.linalg.norm(current[:, :3, 3] - previous[:, :3, 3], axis=-1) > max_step
    predicted[hold] = current[hold]
    return predicted


def halfway_poses(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """(S, 4, 4): the poses halfway between two sets of poses (S, 4, 4), each segment's rigid
    step from ``first`` to ``second`` taken half (half the rotation angle about its own axis,
    half the translation, in the segment's own frame): the middle of a frame's two neighbours,
    the prediction of a second pass (``HandTrackSettings.passes``)."""
    first = _check_poses(first, "first segment poses")
    second = _check_poses(second, "second segment poses", len(first))
    from scipy.spatial.transform import Rotation

    step = invert_transform(first) @ second
    step[:, :3, :3] = Rotation.from_rotvec(Rotation.from_matrix(step[:, :3, :3]).as_rotvec() / 2).as_matrix()
    step[:, :3, 3] /= 2
    middle = first @ step
    middle[:, :3, :3] = Rotation.from_matrix(middle[:, :3, :3]).as_matrix()
    return middle


def apply_global_motion(motion: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Move segment poses rigidly by a camera-frame motion (e.g. the hand's ICP).

    motion : (4, 4) rigid transform in the camera frame (old camera-frame
        point -> new), metres
    poses : (..., 4, 4) segment-to-camera poses
    Returns (..., 4, 4): motion @ poses.
    """
    motion = np.asarray(motion, dtype=float)
    if motion.shape != (4, 4) or not np.all(np.isfinite(motion)):
        raise InvalidInputError(f"global motion must be a finite (4, 4) transform, not {motion.shape}")
    r = motion[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise InvalidInputError("global motion is not a rigid transform (its rotation part is not "
                                "orthonormal with determinant +1)")
    poses = np.asarray(poses, dtype=float)
    if poses.shape[-2:] != (4, 4):
        raise InvalidInputError(f"segment poses must be (..., 4, 4), not {poses.shape}")
    return motion @ poses


def default_ranges(anatomy=None) -> list:
    """The 16 first-level kernels (SEGMENT_NAMES order) for a hand.

    anatomy : a core.anatomy.Anatomy or None (the default 187 mm hand). Its
    translations scale with the hand's length (a small hand's joints travel
    less for the same angles); rotations do not depend on size.
    """
    factor = 1.0
    if anatomy is not None:
        factor = anatomy.hand_length / DEFAULT_HAND_LENGTH
    return [SamplingRanges(tuple(v * factor for v in r.translation), r.rotation) for r in DEFAULT_RANGES]


def segment_ranges(scale: float = 1.0, ranges=DEFAULT_RANGES) -> tuple:
    """The 16 per-segment kernels times ``scale`` (e.g. level_scale(level))."""
    if len(ranges) != N_SEGMENTS:
        raise InvalidInputError(f"need ranges for {N_SEGMENTS} segments ({', '.join(SEGMENT_NAMES)}), "
                                f"got {len(ranges)}")
    return tuple(r.scaled(scale) for r in ranges)
