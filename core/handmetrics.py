"""Error measures of hand tracking (thesis 4.4.1) and the gap statistics of 4.4.2.

* The error of a segment is the mean distance of its two end points from
  those of the ground truth; the frame error is the mean over all 16
  segments (thesis 4.4.1, figure 4.10: range 0.24-2.77 mm, mean 1.04, median
  0.92 on the 160-frame fist sequence).
* A segment's end points are its proximal keypoint (its frame's origin) and
  its distal keypoint. A tracked segment is an independent rigid body, so its
  distal end is its own origin plus its length along +Y, not its child's
  origin; ground truth (a closed chain) has both in its keypoints. The palm
  runs from the wrist to middle_mcp (hand-model.md).
* Two neighbouring fingers overlap where the axes of a phalanx of each come
  closer than ``FINGER_OVERLAP_SHARE`` of the two phalanges' radii summed: one
  finger lies inside the other, which a hand cannot do. A tracked finger that
  has lost its data (hidden behind its neighbour) tends to settle in the
  neighbour's data, where it explains the skin as well as the neighbour does
  (``finger_overlaps``; the tracker warns of it).
* The gap between adjacent segments (4.4.2: "there may be a small gap between
  segments due to our soft constraints"; mean 1.0042 mm over the thesis's
  three real sequences) is the distance between a child's origin and its
  parent's attachment point for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anatomy import Anatomy
from .errors import InvalidInputError
from .handmodel import FINGER_SEGMENTS, FINGERS, N_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_PARENT

#: the thesis's frame errors on the fist sequence (4.4.1), millimetres
THESIS_FIST_MM = {"mean": 1.04, "median": 0.92, "min": 0.24, "max": 2.77}
#: the thesis's mean gap between adjacent segments (4.4.2), millimetres
THESIS_GAP_MM = 1.0042


def segment_endpoints(segment_poses: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(..., 16, 4, 4) segment poses, (16,) metres -> (..., 16, 2, 3) proximal and distal end points."""
    poses = np.asarray(segment_poses, dtype=float)
    if poses.shape[-3:] != (N_SEGMENTS, 4, 4):
        raise InvalidInputError(f"segment poses must be (..., 16, 4, 4), not {poses.shape}")
    origin = poses[..., :3, 3]
    distal = origin + poses[..., :3, 1] * np.asarray(lengths, dtype=float)[:, None]
    return np.stack([origin, distal], axis=-2)


def keypoint_endpoints(keypoints: np.ndarray) -> np.ndarray:
    """(..., 21, 3) keypoints of a closed chain -> (..., 16, 2, 3) segment end points."""
    kp = np.asarray(keypoints, dtype=float)
    if kp.shape[-2:] != (21, 3):
        raise InvalidInputError(f"keypoints must be (..., 21, 3), not {kp.shape}")
    return kp[..., SEGMENT_KEYPOINTS, :]


def segment_errors(estimated_endpoints: np.ndarray, true_endpoints: np.ndarray) -> np.ndarray:
    """(..., 16, 2, 3) and (..., 16, 2, 3) -> (..., 16) metres: mean distance of the two end points."""
    return np.linalg.norm(np.asarray(estimated_endpoints) - np.asarray(true_endpoints), axis=-1).mean(axis=-1)


def frame_errors(estimated_endpoints: np.ndarray, true_endpoints: np.ndarray) -> np.ndarray:
    """(F, 16, 2, 3) twice -> (F,) metres: the thesis's frame error (mean over the 16 segments)."""
    return segment_errors(estimated_endpoints, true_endpoints).mean(axis=-1)


def adjacency_gaps(anatomy: Anatomy, segment_poses: np.ndarray) -> np.ndarray:
    """(..., 16, 4, 4) -> (..., 15) metres: gap of segment s (1..15) from its parent's attachment point."""
    poses = np.asarray(segment_poses, dtype=float)
    attach = anatomy.rest_local[1:, :3, 3]                        # (15, 3) in the parents' frames
    parents = poses[..., SEGMENT_PARENT[1:], :, :]               # (..., 15, 4, 4)
    expected = np.einsum("...ij,...j->...i", parents[..., :3, :3], attach) + parents[..., :3, 3]
    return np.linalg.norm(poses[..., 1:, :3, 3] - expected, axis=-1)


def errors_against_recording(anatomy: Anatomy, frames, segments, truth_path):
    """Frame errors of tracked segment poses against the keypoints a recording carries for the
    same frames (a synthetic capture's ground truth): (frames (G,), errors (G,) metres) over the
    frames where the recording has keypoints; None when it has them on at most one of the tracked
    frames (a real recording carries only the first frame's, to start from).

    frames : (F,) recording frame indices; segments : (F, 16, 4, 4) segment -> camera poses.
    """
    from .recording import open_recording

    frames = np.asarray(frames, int)
    segments = np.asarray(segments, float).reshape(len(frames), N_SEGMENTS, 4, 4)
    kept, est, true = [], [], []
    with open_recording(truth_path) as truth:
        if not truth.channels.get("/hand/keypoints"):
            return None
        for f, poses in zip(frames, segments):
            if not 0 <= f < truth.frame_count:
                continue
            keypoints = truth.frame(int(f)).hand_keypoints
            if keypoints is None:
                continue
            kept.append(int(f))
            est.append(segment_endpoints(poses, anatomy.segment_lengths))
            true.append(keypoint_endpoints(keypoints))
    if len(kept) < 2:
        return None
    return np.array(kept), segment_errors(np.array(est), np.array(true)).mean(axis=1)


@dataclass
class ErrorSummary:
    """mean, median, min, max of per-frame errors, metres; frames: how many were compared."""

    mean: float
    median: float
    min: float
    max: float
    frames: int

    @classmethod
    def of(cls, errors: np.ndarray) -> "ErrorSummary":
        e = np.asarray(errors, dtype=float)
        e = e[np.isfinite(e)]
        if e.size == 0:
            raise InvalidInputError("no frame to summarise: the error curve is empty")
        return cls(float(e.mean()), float(np.median(e)), float(e.min()), float(e.max()), int(e.size))

    def millimetres(self) -> dict:
        return {"mean": 1e3 * self.mean, "median": 1e3 * self.median, "min": 1e3 * self.min,
                "max": 1e3 * self.max}


def plot_frame_errors(errors_m: np.ndarray, path, title: str = "Tracking error",
                      frames: np.ndarray | None = None, reference_mm: dict | None = None) -> None:
    """Write the per-frame error curve as a PNG like thesis figure 4.10 (matplotlib, Agg).

    errors_m : (F,) metres; frames : (F,) frame numbers (default 0..F-1);
    reference_mm : {"mean": .., "median": ..} drawn as dashed lines (e.g. the thesis's).
    Written to a temporary file beside ``path`` and renamed.
    """
    from .plots import check_png_path, pyplot, save_png

    check_png_path(path)
    plt = pyplot()
    e = 1e3 * np.asarray(errors_m, dtype=float)
    x = np.arange(len(e)) if frames is None else np.asarray(frames)
    fig, ax = plt.subplots(figsize=(7.0, 3.2), dpi=100)
    ax.plot(x, e, color="tab:blue", lw=1.4, label="this tracker")
    finite = e[np.isfinite(e)]
    if finite.size:
        ax.axhline(np.mean(finite), color="tab:blue", ls=":", lw=1,
                   label=f"mean {np.mean(finite):.2f} mm, median {np.median(finite):.2f} mm")
    for key, colour in (("mean", "tab:red"), ("median", "tab:orange")):
        if reference_mm and key in reference_mm:
            ax.axhline(reference_mm[key], color=colour, ls="--", lw=1,
                       label=f"thesis {key} {reference_mm[key]:.2f} mm")
    ax.set_xlabel("frame")
    ax.set_ylabel("frame error (mm)")
    ax.set_title(title)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    save_png(fig, path)


def box_plot(groups: dict, path, title: str, ylabel: str = "frame error (mm)") -> None:
    """Box plot of several error curves (metres), e.g. occlusion levels 0-6 like thesis figure 4.12:
    median, quartiles (box) and the whole range (whiskers)."""
    from .plots import check_png_path, pyplot, save_png

    check_png_path(path)
    plt = pyplot()
    names = list(groups)
    data = [1e3 * np.asarray(groups[n], dtype=float) for n in names]
    fig, ax = plt.subplots(figsize=(7.0, 3.2), dpi=100)
    ax.boxplot(data, whis=(0, 100), medianprops={"color": "red"})
    ax.set_xticks(range(1, len(names) + 1), [str(n) for n in names])
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    save_png(fig, path)


#: neighbouring fingers overlap where two of their phalanges' axes come closer than this share of
#: the two radii (half thicknesses) summed. Fingers pressed together keep their axes about one
#: finger's breadth apart (the synthetic captures' ground truth: at least 0.66 of the sum, the
#: medium cup held, the phone's default grip aside at 0.36; 0.85 in the fist); a finger tracked into its neighbour's data comes within 0.1-0.25 of it
#: (the cup sample's little finger in the ring finger's, 1.5-4 mm)
FINGER_OVERLAP_SHARE = 0.5
#: the neighbouring finger pairs that ``finger_overlaps`` checks (indices into FINGERS)
NEIGHBOUR_FINGERS = ((1, 2), (2, 3), (3, 4))


def segment_distances(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """(..., 3) end points of line segments a and b (any broadcastable shapes) -> (...) their
    closest distance, in the points' units (the closest points clamped to both segments)."""
    a0, a1, b0, b1 = (np.asarray(x, dtype=float) for x in (a0, a1, b0, b1))
    u, v, w = a1 - a0, b1 - b0, a0 - b0
    uu, vv, uv = (u * u).sum(-1), (v * v).sum(-1), (u * v).sum(-1)
    uw, vw = (u * w).sum(-1), (v * w).sum(-1)
    tiny = 1e-18
    den = uu * vv - uv * uv
    # the infinite lines' closest parameters, clamped; parallel segments (den ~ 0) start at s = 0
    s = np.where(den > tiny * np.maximum(uu * vv, tiny), (uv * vw - vv * uw) / np.maximum(den, tiny), 0.0)
    s = np.clip(s, 0.0, 1.0)
    t = np.where(vv > tiny, (uv * s + vw) / np.maximum(vv, tiny), 0.0)
    t = np.clip(t, 0.0, 1.0)
    # t clamped: s again for that t (then clamped once more), the standard segment-segment scheme
    s = np.where(uu > tiny, np.clip((uv * t - uw) / np.maximum(uu, tiny), 0.0, 1.0), 0.0)
    gap = (a0 + s[..., None] * u) - (b0 + t[..., None] * v)
    return np.linalg.norm(gap, axis=-1)


def _clearance_pairs() -> np.ndarray:
    pairs = []
    for fa, fb in NEIGHBOUR_FINGERS:
        pairs += [(a, b) for a in FINGER_SEGMENTS[fa] for b in FINGER_SEGMENTS[fb]]
    thumb_phalanges = FINGER_SEGMENTS[0][1:]          # thumb_pp, thumb_dp (thumb_mc lies in the palm)
    pairs += [(a, b) for a in thumb_phalanges for b in FINGER_SEGMENTS[1:].ravel()]
    return np.array(pairs, dtype=int)


#: (P, 2) segment pairs of two digits that can touch but not pass into each other: every
#: phalanx of a finger against every phalanx of its neighbour (``NEIGHBOUR_FINGERS``, the
#: first 27 rows), then the thumb's two phalanges against every finger phalanx
CLEARANCE_PAIRS = _clearance_pairs()


def clearance_shares(anatomy: Anatomy, segment_poses: np.ndarray, pairs: np.ndarray = CLEARANCE_PAIRS) -> np.ndarray:
    """(..., 16, 4, 4) segment poses -> (..., P): for each segment pair (P, 2) of ``pairs``, the
    closest distance of the two phalanges' axes (joint to far end, ``segment_distances``) over
    the two radii (half the anatomy's thickness) summed. Two capsules of those radii touch at 1;
    below it they are pressed into each other, below about 0.5 one lies inside the other."""
    poses = np.asarray(segment_poses, dtype=float)
    pairs = np.asarray(pairs, dtype=int)
    ends = segment_endpoints(poses, anatomy.segment_lengths)            # (..., 16, 2, 3)
    a, b = ends[..., pairs[:, 0], :, :], ends[..., pairs[:, 1], :, :]   # (..., P, 2, 3)
    d = segment_distances(a[..., 0, :], a[..., 1, :], b[..., 0, :], b[..., 1, :])
    radius = 0.5 * np.asarray(anatomy.thickness, dtype=float)
    return d / (radius[pairs[:, 0]] + radius[pairs[:, 1]])


def finger_overlaps(anatomy: Anatomy, segment_poses: np.ndarray, share: float = FINGER_OVERLAP_SHARE) -> np.ndarray:
    """(F, 16, 4, 4) (or (16, 4, 4)) segment poses -> (F, 3) bool (or (3,)): whether each pair of
    neighbouring fingers (``NEIGHBOUR_FINGERS``: index-middle, middle-ring, ring-little) overlaps
    in that frame: some phalanx of one has its axis (joint to far end) closer to some phalanx of the
    other's than ``share`` times their radii (half the anatomy's thickness) summed
    (``clearance_shares``).

    ``core.grasp.finger_overlap`` measures something else, for grasp synthesis: how deep any two
    fingers' swept spheres meet, thumb included. A thumb pressed onto the curled fingers meets
    them 17 mm deep in the fist's script, and fingers pressed together meet a few millimetres
    deep. This asks only whether a finger lies inside its neighbour."""
    poses = np.asarray(segment_poses, dtype=float)
    single = poses.ndim == 3
    poses = poses[None] if single else poses
    if poses.ndim != 4 or poses.shape[1:] != (N_SEGMENTS, 4, 4):
        raise InvalidInputError(f"segment poses must be (F, 16, 4, 4), not {poses.shape}")
    if not (np.isfinite(share) and share > 0):
        raise InvalidInputError(f"the overlap share must be a positive number, not {share!r}")
    neighbours = CLEARANCE_PAIRS[:9 * len(NEIGHBOUR_FINGERS)]
    shares = clearance_shares(anatomy, poses, neighbours).reshape(len(poses), len(NEIGHBOUR_FINGERS), 9)
    out = (shares < share).any(axis=2)
    return out[0] if single else out


def overlap_warnings(anatomy: Anatomy, segment_poses: np.ndarray, frames, min_frames: int = 3) -> list[str]:
    """Warnings (str) for the neighbouring fingers that overlap (``finger_overlaps``) in at least
    ``min_frames`` of the frames (F,) of ``segment_poses`` (F, 16, 4, 4), naming the frames."""
    frames = np.asarray(frames)
    overlaps = finger_overlaps(anatomy, segment_poses)
    out = []
    for k, (fa, fb) in enumerate(NEIGHBOUR_FINGERS):
        hit = frames[overlaps[:, k]]
        if len(hit) < min_frames:
            continue
        out.append(f"the {FINGERS[fa]} and {FINGERS[fb]} fingers lie inside each other in {len(hit)} of "
                   f"{len(frames)} frames ({frame_ranges(hit)}), which a hand cannot do: usually one of them "
                   f"lost its data behind the other and took the other's; check those frames, correct the "
                   f"hand at the first of them and track on from there, or track with a hand pose prior")
    return out


def frame_ranges(frames, most: int = 4) -> str:
    """Sorted frame numbers -> "frames 9-20, 30, 41-179" (at most ``most`` runs, then "...")."""
    frames = np.asarray(sorted(int(f) for f in frames))
    if len(frames) == 0:
        return "no frames"
    breaks = np.flatnonzero(np.diff(frames) > 1)
    starts = np.concatenate([[frames[0]], frames[breaks + 1]])
    ends = np.concatenate([frames[breaks], [frames[-1]]])
    runs = [f"{a}" if a == b else f"{a}-{b}" for a, b in zip(starts, ends)]
    text = ", ".join(runs[:most]) + (", ..." if len(runs) > most else "")
    return ("frame " if len(frames) == 1 else "frames ") + text


__all__ = ["THESIS_FIST_MM", "THESIS_GAP_MM", "segment_endpoints", "keypoint_endpoints",
           "segment_errors", "frame_errors", "adjacency_gaps", "ErrorSummary", "plot_frame_errors",
           "box_plot", "FINGER_OVERLAP_SHARE", "NEIGHBOUR_FINGERS", "segment_distances", "CLEARANCE_PAIRS",
           "clearance_shares", "finger_overlaps", "overlap_warnings", "frame_ranges"]
