"""Grasp synthesis in the unified belief propagation framework (thesis 5.5, eqs. 5.5-5.8).

The hand is the tree-shaped Markov random field of chapter 4 (``core.handbp``):
16 segments, each a set of 6D pose samples, tied by the anatomical
compatibilities psi of eqs. 4.5-4.7. For synthesis, a segment sample's
local potential is phi_s(x_s) = exp(-sum_f V_f(x_s)) with

* V2(x_s) = -log p_prior(x_s | O, H) (eq. 5.2, ``HandPrior.log_density``);
* V3(x_s), contact attraction (eq. 5.7, the distal phalanges; here every
  phalanx that touched the object in the prior, see below): the negative
  log of a 3D kernel sum over the prior's (warped) contact points of that
  segment (``HandPrior.contact_log_density``);
* V4(x_s) = d_inter^2 / sigma_inter^2 (eq. 5.8 without its constant Z), the
  intersection of the segment with the object.

The palm has no contact term (it has V2 and V4). The data term of tracking
(chapter 4) is absent: synthesis has no observation.

Synthesis (thesis 5.5, "Synthesis and Tracking"): "For initialization, we
consider all warped samples and choose one sample for each hand segment by
belief propagation", then "local sampling and belief propagation several
times", the anatomical constraints enforced as during tracking. Here:

0. Repeated prior samples are merged (:func:`compact_prior`: the same
   densities, fewer kernels; ground truth repeats the held pose in every
   firmly held frame, 388 rows of seven sequences are seven hands).
1. The candidates of every segment are the prior's samples (whole observed
   hands, rows of ``HandPrior.samples``), subsampled to
   ``GraspSettings.init_samples`` rows by weight when there are more (weighted
   draw without replacement, seeded). log phi = -(V2 + V3 + V4), log psi =
   ``core.handbp.hand_log_compatibilities`` (sigma_prox 5 mm, sigma 10 degrees,
   chapter 4's values); sum-product gives the beliefs, max-product one
   configuration.
2. ``levels`` rounds of local sampling: uniform kernels
   (``core.handsampling.sample_around``, the tracker's default half-ranges for
   this hand times ``range_scale``, shrunk by ``level_scale`` each round) at the
   S' = ``keep`` samples of highest belief of every segment, plus
   ``hand_samples`` whole-hand proposals (:func:`hand_proposals`: the best
   configuration's joint angles perturbed, so a finger can move as a whole,
   which independent per-segment kernels rarely propose together); the best
   configuration so far is kept as one candidate of every round, so the
   jointly most probable configuration never gets worse; sum-product for the
   next round's kernels, max-product for the configuration. The proximity
   sigma shrinks geometrically from ``sigma_prox`` (5 mm, the thesis's) in the
   first round to ``final_sigma_prox`` (1 mm) in the last: the result must be
   one hand, and with 5 mm to the end its joints kept gaps of up to 4 mm that
   snapping (below) turned into penetrations.
3. Snapping to a rig: the belief propagation result is 16 independent rigid
   bodies held together only by the soft proximity term, so neighbouring
   segments have small gaps (reported as ``GraspResult.gaps``). A rig needs
   joint angles: ``core.kinematics.inverse_kinematics`` gives them (every
   relative orientation kept), ``forward_kinematics`` with zero root offsets
   builds the closed hand, and the palm is moved by the weighted
   least-squares rigid motion (``core.transforms.rigid_fit``) that brings the
   closed hand's 21 keypoints closest to the belief propagation result's (the
   fingertips of the contact segments weighted 4x), which spreads the closed
   chains' drift over the hand instead of piling it up at the fingertips.
   ``GraspResult.snap_shift`` is how far each segment's origin moved.
4. ``refine_rounds`` rounds of coordinate descent on the closed hand
   (:func:`refine_closed_hand`; ours, the thesis stops at belief
   propagation): the palm, then each finger's joints, resampled around the
   current hand and kept where they lower the closed hand's energy
   (:func:`closed_hand_energy`: the same V2 + V3 + V4 and angle terms). It
   repairs what snapping breaks and never raises the energy. It runs twice: from the snapped
   belief propagation result and from the prior's row (an observed hand, closed) of lowest
   energy, and the lower result wins (:func:`_best_observed`; ours): belief propagation picks
   every segment's sample on its own, and a mix of rows from different demonstrations can be
   worse than one of them. Measured (benchmarks/bench_grasp.py): the cure of figure 5.17 (six
   two-finger and one one-finger demonstrations, the tiny handle) went from 0 to 3 valid seeds
   of 3, the result's energy on seed 0 from +220 to -309 nats (the one-finger row alone: -274).
   The closed-hand energy also keeps fingers from sharing space (:func:`finger_overlap`). Measured on the
   benchmark's cases (seeds 0-2): the cup_tiny grasps' penetration 2.6-4.4 mm
   without it, 0.3-2.8 mm with it; the transfers' within 0.15 mm either way.
5. ``closing_rounds`` rounds of contact closing (ours): the winner of step 4 refined by the
   same coordinate descent (kernels from ``refine_scale`` again) with one more term,
   (gap_s / ``contact_closing``)^2 for every segment of :func:`closing_segments`, gap_s the
   distance from the segment's swept spheres to the nearest of its warped contact points
   (:func:`contact_gap`). Why: eq. 5.7 exists because "finger tips in contact with the
   original mesh do not always touch the mesh after warping", but its kernel (sigma_c 3-4.5 mm
   here, the contacts' nearest-neighbour heuristic) evaluated at a point fixed in the segment
   (the anchor, below) lets a phalanx hover: moving its anchor 3 mm off costs about half a nat, against V4's
   16 nats for 2 mm of penetration. The anchor is also a poor stand-in for the skin: the mean
   of a contact patch that wraps around a phalanx lies inside it (index_pp of the cup_medium
   prior: 7 mm inside the skin). The gap is measured from the skin the metrics measure, to
   contact points that lie on the target's surface (warped without extrapolation, 5.5), and
   ``contact_closing`` = 1 mm weighs it against V4's 0.5 mm. It acts only on the segments that
   touched the object in every training sequence (``contact_presence`` 1): where the
   demonstrations disagree (the one-finger sequence among two-finger ones, figure 5.17) the
   choice stays with V2 and the mixture V3. Closing from the start of the refinement instead
   (both starts) left the refinement in minima with the index's proximal phalanx 2.1-3.2 mm
   inside the big handle; as a last stage from the winner it does not (benchmarks/bench_grasp.py,
   seeds 0-2, before -> after): cup_big -> cup_medium worst touched segment 1.43-2.37 ->
   0.60-0.73 mm, penetration 0.46-0.63 -> 0.56-0.67 mm; cup_medium -> cup_big 3.21-3.47 ->
   1.20-1.37 mm, penetration 0.93-1.96 -> 0.86-1.41 mm; violation at most 7.3 degrees; the cure
   of figure 5.17 stays valid on 3 of 3 seeds (penetration 0.34-0.48 -> 0.74-1.15 mm). The
   stage costs about 0.3 s of CPU; a cheaper :func:`finger_overlap` (only pairs of points of
   different fingers, and once per rigid move of the whole hand, which keeps it) wins it back.
   8 rounds, not 4 (2026-12-25): once the training grips kept their fingers apart, the medium
   cup's index middle phalanx touched its handle too, and after 4 rounds it still hovered
   1.5-2.25 mm over the big handle it was transferred to (the goal: 2 mm); after 8, 1.07-1.70
   mm, the other direction 0.49-0.68 (was 0.72-1.16).

Choices the thesis leaves open (with reasons):

* d_min of eq. 5.8. The thesis takes the smallest distance of a sample to
  all mesh vertices (Hessian normal form, on the GPU). Here every segment is
  a swept sphere (a tapered capsule): points along its axis (+Y of its
  frame, from its origin to its end, about every 2.5 mm) each with the
  radius of the synthetic hand at that point (``core.handmesh``'s shape:
  half the segment's thickness at its proximal end, half the next segment's
  at the distal end, 0.44 of the thickness at the fingertip, whose sphere
  ends at the tip keypoint); the palm is a plate, points on a grid over the
  polygon of the wrist, thumb_cmc and the four MCPs (as in core.handmesh)
  with radius 0.45 of the palm's thickness. d_min is each point's signed
  distance to the object's surface (``ObjectSurface.signed_distance``,
  negative inside, so a point past the surface counts fully), and
  d_inter = max(0, max_k (r_k - d_k)): the depth by which the swept sphere
  enters the object. The thesis's d is "the diameter of the respective hand
  segment"; a distance from the segment's axis must be compared with a
  radius (with the diameter a finger could never touch the object without
  penalty), so d is the radius here.
* sigma_inter. The thesis sets 0.5 without a unit. In metres it would be
  meaningless, in centimetres (5 mm) a 2 mm penetration would cost only 0.16
  nats, less than one proximity sigma; we read it as 0.5 mm: a 1 mm
  penetration costs 4 nats, 2 mm 16 nats, which keeps the synthesized
  grasps within the 2 mm the issue allows.
* The contact point of a distal phalanx sample (eq. 5.7's x_s is a 6D pose,
  the kernel is over 3D points): the pose applied to
  ``HandPrior.contact_anchor[segment]``, the mean observed contact point in
  the segment's own frame.
* V3 applies to every phalanx with contacts in the prior
  (``GraspSettings.contact_segments``, default all 15 phalanges), not only to
  the distal phalanges of thesis 5.5 (``DISTAL_NAMES`` restores that). A cup
  handle rests on the proximal phalanges too; with V3 on the distal ones
  only, the index's proximal phalanx of a cup_medium prior transferred to
  cup_big hovered 2.0-2.6 mm off the handle (seeds 0-2), with V3 on all
  0.2-0.4 mm, penetration and violation unchanged (benchmarks/bench_grasp.py's
  cases). With the contact-closing stage (which acts on the same segments),
  distal only leaves index_ip 2.6-4.0 mm off the big handle, all 1.2-1.4 mm.
  A segment without contacts in the prior has V3 = 0; the palm
  collects none.
* The local sampling's kernels are the hand tracker's defaults
  (``core.handsampling.default_ranges`` for the anatomy) times
  ``range_scale`` = 0.5: a warped prior already places every segment within
  millimetres, the tracker's first-level ranges are sized for a frame's
  motion at 30 Hz.

* ``contact_weight`` (default 1, the thesis's plain sum) scales V3; 10
  pulls the distal phalanges 1-2 mm closer to their contacts on a
  transferred prior but doubles the penetration; kept at 1.

Speed: per round 16 x (samples + hand_samples + 1) potentials and 15
compatibility matrices of that size, then the refinement; signed distances
are exact only near the object (a 4 mm distance grid, built once per
surface, bounds the rest). 1.2-1.5 s of CPU with the defaults on the
benchmark's transfers (1.4 s before the contact-closing stage and the cheaper
finger_overlap); the wall-clock time depends on the load of this shared 2-core
machine (``benchmarks/bench_grasp.py``).

Known limits (measured, see the benchmark and docs/grasp.md):

* On the tiny handle a two-finger prior penetrates 6 mm on two seeds of three; on the third it
  keeps 1.4 mm with two fingers 5 mm inside each other (the thesis's "strong self-intersection
  of two fingers", figure 5.16): the benchmark's flag rule counts that self-intersection.
* The contact-closing stage makes contacts tighter at some cost in penetration (the cure's grew
  from under 0.5 mm to about 1 mm, still valid).
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field

import numpy as np

from .anatomy import Anatomy
from .errors import InvalidInputError
from .handmodel import (
    FINGER_SEGMENTS, JOINT_HAS_DOF, N_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_NAMES, SEGMENT_PARENT, TIP_KEYPOINTS,
)
from .kinematics import HandPose, forward_kinematics, inverse_kinematics, keypoints_from_segments

#: the distal phalanges, whose samples are attracted by contacts (thesis 5.5, eq. 5.7)
DISTAL_NAMES = tuple(SEGMENT_NAMES[s] for s in FINGER_SEGMENTS[:, 2])
#: the default contact segments: every phalanx (see the module docstring)
PHALANX_NAMES = tuple(SEGMENT_NAMES[1:])
#: thesis 5.5 "sigma_inter ... set to 0.5", read as millimetres (see the module docstring), metres
SIGMA_INTER = 0.0005
#: spacing of the intersection test points along a segment's axis and over the palm, metres
AXIS_SPACING = 0.0025
#: the skinned hand's radii (core.handmesh): distal tip 0.88 x half the thickness, the palm
#: slab's half thickness 0.45 x the palm's thickness
TIP_RADIUS_FACTOR = 0.44
PALM_HALF_FACTOR = 0.45


@dataclass(frozen=True)
class GraspSettings:
    """Parameters of grasp synthesis (metres, radians; thesis values where it gives them).

    samples : pose samples per segment in every local-sampling round (N)
    hand_samples : whole-hand samples per round (joint-space perturbations of the best
        configuration, :func:`hand_proposals`), added to every segment's candidates
    init_samples : at most this many prior rows (whole observed hands) are the
        initialisation's candidates; more are subsampled by weight
    levels : rounds of local sampling and belief propagation after the initialisation
    keep : S', the samples of highest belief per segment that carry kernels (thesis 5)
    shrink : kernel size factor from one round to the next (core.handsampling.level_scale)
    range_scale : factor on the tracker's default kernel half-ranges for this hand
    sigma_inter : eq. 5.8's sigma_inter, metres (thesis "0.5", read as 0.5 mm)
    sigma_prox : proximity constraint, metres (thesis 4.3.3: 5 mm), of the initialisation and
        the first round
    final_sigma_prox : the proximity constraint of the last round, metres; the rounds between
        shrink it geometrically (see the module docstring)
    sigma_angle : angle constraints, radians (thesis 4.3.3: 10 degrees)
    contact_segments : names of the segments with a contact term V3 (default every phalanx;
        DISTAL_NAMES for the thesis's distal phalanges only)
    contact_weight : factor on V3 (1: the thesis's plain sum of the terms)
    refine_rounds : rounds of coordinate descent on the closed hand after snapping
        (:func:`refine_closed_hand`)
    refine_scale : the refinement's first kernel size, relative to the per-segment ranges
    finger_overlap : the closed-hand refinement keeps the fingers from sharing space
        (:func:`finger_overlap`; ours, the thesis has no finger-finger term)
    contact_closing : metres, the width of the contact-closing term (gap / contact_closing)^2 of
        the last stage (module docstring, step 5); 0 switches it off
    closing_rounds : rounds of that stage (0: none)
    seed : the random generator's seed (results are reproducible)
    """

    samples: int = 64
    hand_samples: int = 32
    init_samples: int = 256
    levels: int = 10
    keep: int = 5
    shrink: float = 0.75
    range_scale: float = 0.5
    sigma_inter: float = SIGMA_INTER
    sigma_prox: float = 0.005
    final_sigma_prox: float = 0.001
    sigma_angle: float = float(np.radians(10.0))
    contact_segments: tuple = PHALANX_NAMES
    contact_weight: float = 1.0
    refine_rounds: int = 6
    refine_scale: float = 0.3
    finger_overlap: bool = True
    contact_closing: float = 0.001
    closing_rounds: int = 8
    seed: int = 0

    def __post_init__(self):
        for name in ("samples", "init_samples", "keep"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise InvalidInputError(f"grasp setting {name} must be a whole number >= 1, not {value!r}")
        if (not isinstance(self.hand_samples, (int, np.integer)) or isinstance(self.hand_samples, bool)
                or self.hand_samples < 0):
            raise InvalidInputError(f"grasp setting hand_samples must be a whole number >= 0, "
                                    f"not {self.hand_samples!r}")
        for name in ("refine_rounds", "closing_rounds"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 0:
                raise InvalidInputError(f"grasp setting {name} must be a whole number >= 0, not {value!r}")
        if not isinstance(self.levels, (int, np.integer)) or isinstance(self.levels, bool) or self.levels < 0:
            raise InvalidInputError(f"grasp setting levels must be a whole number >= 0, not {self.levels!r}")
        if self.keep > self.samples:
            raise InvalidInputError(f"grasp setting keep ({self.keep}) cannot exceed samples ({self.samples})")
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) or self.seed < 0:
            raise InvalidInputError(f"grasp setting seed must be a whole number >= 0, not {self.seed!r}")
        if not (isinstance(self.contact_closing, (int, float, np.floating)) and np.isfinite(self.contact_closing)
                and self.contact_closing >= 0):
            raise InvalidInputError(f"grasp setting contact_closing must be a number of metres >= 0 "
                                    f"(0 switches the contact-closing term off), not {self.contact_closing!r}")
        for name in ("sigma_inter", "sigma_prox", "final_sigma_prox", "sigma_angle", "range_scale",
                     "contact_weight", "refine_scale"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and np.isfinite(value) and value > 0):
                raise InvalidInputError(f"grasp setting {name} must be a positive number, not {value!r}")
        if not (isinstance(self.shrink, (int, float, np.floating)) and 0 < self.shrink <= 1):
            raise InvalidInputError(f"grasp setting shrink must lie in (0, 1], not {self.shrink!r}")
        names = (self.contact_segments,) if isinstance(self.contact_segments, str) else self.contact_segments
        unknown = [n for n in names if n not in SEGMENT_NAMES]
        if unknown:
            raise InvalidInputError(f"grasp setting contact_segments: unknown segment names "
                                    f"{', '.join(map(str, unknown))}; use names of {', '.join(SEGMENT_NAMES)}")
        object.__setattr__(self, "contact_segments", tuple(names))


@dataclass
class GraspResult:
    """A synthesized grasp, in the target object's frame (metres, radians).

    segment_poses : (16, 4, 4) segment -> object, the closed hand of ``pose``
    pose : HandPose (palm -> object, (15, 3) joint angles, zero root offsets)
    keypoints : (21, 3) metres, hand-model.md order
    metrics : core.graspmetrics.grasp_metrics of the closed hand (shared/spec/grasp.md keys)
    bp_segment_poses : (16, 4, 4) the belief propagation result (16 independent bodies)
    gaps : (15,) metres, the BP result's joint gaps (parent's attachment point to the
        child's origin), per segment 1..15
    snap_shift : (16,) metres, how far each segment's origin moved from the BP result to the
        closed hand
    energies : {"prior", "contact", "intersection": (16,)} V2, V3, V4 of the BP result's
        segments, and "log_max": its unnormalised log probability
    contact_segments : names of the segments that had contacts in the prior
    seconds : wall-clock time of the synthesis
    """

    segment_poses: np.ndarray
    pose: HandPose
    keypoints: np.ndarray
    metrics: dict
    bp_segment_poses: np.ndarray | None = None
    gaps: np.ndarray | None = None
    snap_shift: np.ndarray | None = None
    energies: dict = field(default_factory=dict)
    contact_segments: list = field(default_factory=list)
    seconds: float = 0.0


# -----------------------------------------------------------------------------------
# the hand's volume as swept spheres

_VOLUME_CACHE: dict = {}


def _polygon_grid(polygon: np.ndarray, spacing: float) -> np.ndarray:
    """(K, 2) points of a regular grid inside a convex polygon (any vertex order), vertices included."""
    from scipy.spatial import ConvexHull, Delaunay

    hull = polygon[ConvexHull(polygon).vertices]
    lo, hi = hull.min(axis=0), hull.max(axis=0)
    xs = np.arange(lo[0], hi[0] + spacing, spacing)
    ys = np.arange(lo[1], hi[1] + spacing, spacing)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    inside = Delaunay(hull).find_simplex(grid) >= 0
    # the boundary too, so the plate reaches the polygon's edges
    edges = []
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        n = max(int(np.ceil(np.linalg.norm(b - a) / spacing)), 1)
        edges.append(a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a))
    return np.concatenate([grid[inside]] + edges)


def hand_volume(anatomy: Anatomy) -> list:
    """The hand as swept spheres: 16 pairs (points (K_s, 3) in segment s's frame, radii (K_s,)), metres.

    Phalanges: points along +Y from the origin to the end of the segment's capsule (the full
    length, or for a distal phalanx its length minus the tip radius, so that the last sphere
    ends at the tip keypoint), radius tapering from half the segment's thickness to half the
    next segment's (the distal tip: TIP_RADIUS_FACTOR x its thickness), as core.handmesh's
    skinned hand. The palm: a grid over the polygon of the wrist (widened as core.handmesh's
    slab), thumb_cmc and the four MCPs in the palm frame's z = 0 plane, radius
    PALM_HALF_FACTOR x the palm's thickness.
    """
    key = (anatomy.rest_keypoints.tobytes(), anatomy.thickness.tobytes(), anatomy.side)
    if key in _VOLUME_CACHE:
        return _VOLUME_CACHE[key]
    th = anatomy.thickness
    lengths = anatomy.segment_lengths
    out = [None] * N_SEGMENTS
    for f in range(5):
        for k in range(3):
            s = int(FINGER_SEGMENTS[f, k])
            r0 = 0.5 * th[s]
            r1 = 0.5 * th[FINGER_SEGMENTS[f, k + 1]] if k < 2 else TIP_RADIUS_FACTOR * th[s]
            end = max(lengths[s] - r1, 0.0) if k == 2 else lengths[s]
            n = max(int(np.ceil(end / AXIS_SPACING)) + 1, 2)
            t = np.linspace(0.0, 1.0, n)
            points = np.zeros((n, 3))
            points[:, 1] = t * end
            out[s] = (points, r0 + (r1 - r0) * t)
    # the palm plate, in the palm's frame (the rest keypoints are palm-frame coordinates)
    kp = anatomy.rest_keypoints
    hl = anatomy.hand_length
    sign = 1.0 if anatomy.side == "right" else -1.0
    corners = np.array([kp[0, :2] + np.array([-0.085 * sign, -0.03]) * hl,
                        kp[0, :2] + np.array([0.070 * sign, -0.03]) * hl,
                        kp[1, :2], kp[5, :2], kp[9, :2], kp[13, :2], kp[17, :2]])
    radius = PALM_HALF_FACTOR * th[0]
    grid = _polygon_grid(corners, max(AXIS_SPACING, 0.5 * radius))
    palm_points = np.zeros((len(grid), 3))
    palm_points[:, :2] = grid
    out[0] = (palm_points, np.full(len(grid), radius))
    if len(_VOLUME_CACHE) > 32:
        _VOLUME_CACHE.clear()
    _VOLUME_CACHE[key] = out
    return out


def _check_segment(segment) -> int:
    if not (isinstance(segment, (int, np.integer)) and not isinstance(segment, bool)
            and 0 <= segment < N_SEGMENTS):
        raise InvalidInputError(f"segment must be an index 0..{N_SEGMENTS - 1} "
                                f"({', '.join(SEGMENT_NAMES)}), not {segment!r}")
    return int(segment)


def _check_poses(poses, what: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise InvalidInputError(f"{what} must be (N, 4, 4) segment -> object transforms, not {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InvalidInputError(f"{what} contain NaN or infinite values")
    return poses


# -----------------------------------------------------------------------------------
# the energies (thesis 5.5)

def prior_energy(prior, segment: int, poses: np.ndarray) -> np.ndarray:
    """V2 = -log p_prior (eq. 5.2) of (N, 4, 4) segment -> object poses: (N,) float, nats."""
    segment = _check_segment(segment)
    poses = _check_poses(poses, f"poses of {SEGMENT_NAMES[segment]}")
    return -np.asarray(prior.log_density(segment, poses), dtype=float)


def has_contacts(prior, segment: int) -> bool:
    """Whether ``segment`` touched the object in the prior (contacts and a finite anchor)."""
    contacts = prior.contacts[segment]
    return len(contacts) > 0 and bool(np.all(np.isfinite(prior.contact_anchor[segment])))


def contact_points(prior, segment: int, poses: np.ndarray) -> np.ndarray:
    """(N, 3) object frame, metres: the contact point of every sample, its pose applied to
    ``prior.contact_anchor[segment]`` (the mean observed contact point in the segment's frame)."""
    anchor = np.asarray(prior.contact_anchor[segment], dtype=float)
    return poses[:, :3, :3] @ anchor + poses[:, :3, 3]


def contact_energy(prior, segment: int, poses: np.ndarray) -> np.ndarray:
    """V3 (eq. 5.7) of (N, 4, 4) segment -> object poses: (N,) float, nats.

    -log of the prior's 3D kernel sum over the segment's (warped) contact points, evaluated
    at each sample's contact point (:func:`contact_points`); zeros for a segment without
    contacts in the prior.
    """
    segment = _check_segment(segment)
    poses = _check_poses(poses, f"poses of {SEGMENT_NAMES[segment]}")
    if not has_contacts(prior, segment):
        return np.zeros(len(poses))
    return -np.asarray(prior.contact_log_density(segment, contact_points(prior, segment, poses)), dtype=float)


_GRIDS = weakref.WeakKeyDictionary()


class _DistanceGrid:
    """A coarse signed-distance grid of an object, to skip exact queries far from its surface.

    The signed distance is 1-Lipschitz and a point lies within g * sqrt(3) / 2 of its nearest
    node of a grid of spacing g, so the node's value minus that is a lower bound of the point's
    distance: a point whose bound exceeds its radius cannot touch the object; points beyond the
    grid (MARGIN outside the object's bounding box) are farther than MARGIN.
    """

    SPACING = 0.004
    MARGIN = 0.03

    def __init__(self, surface):
        bounds = getattr(surface, "bounds", None)
        if bounds is None:
            v = np.asarray(surface.vertices, dtype=float)
            bounds = np.stack([v.min(axis=0), v.max(axis=0)])
        self.lo = np.asarray(bounds[0], dtype=float) - self.MARGIN
        hi = np.asarray(bounds[1], dtype=float) + self.MARGIN
        self.shape = tuple(int(n) for n in np.ceil((hi - self.lo) / self.SPACING).astype(int) + 1)
        axes = [self.lo[i] + self.SPACING * np.arange(self.shape[i]) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        self.values = np.asarray(surface.signed_distance(grid), dtype=float).reshape(self.shape)
        self.slack = 0.5 * self.SPACING * np.sqrt(3.0)   # the farthest a point lies from its nearest node
        self._flat = (self.values - self.slack).ravel()

    def lower_bound(self, points: np.ndarray) -> np.ndarray:
        """(N,) metres, at most each point's signed distance (MARGIN for points beyond the grid).

        The value at the nearest grid node minus that node's distance bound g sqrt(3) / 2 (the
        distance is 1-Lipschitz): a tighter bound than the trilinear interpolation's minus g sqrt(3),
        and an index lookup instead of scipy's map_coordinates (measured 10 times faster on the
        phone's 260 000 hand points)."""
        # the nearest node of every point of the whole lattice: inside the grid, its value less
        # the slack; outside (it lies beyond the grid's MARGIN), MARGIN
        q = (np.asarray(points, float) - self.lo) * (1.0 / self.SPACING)
        q += 0.5
        node = q.astype(np.intp)            # floor(q + 0.5) where q + 0.5 >= 0
        i, j, k = node[:, 0], node[:, 1], node[:, 2]
        inside = ((q[:, 0] >= 0) & (i < self.shape[0]) & (q[:, 1] >= 0) & (j < self.shape[1])
                  & (q[:, 2] >= 0) & (k < self.shape[2]))
        flat = np.where(inside, (i * self.shape[1] + j) * self.shape[2] + k, 0)
        return np.where(inside, self._flat[flat], self.MARGIN)


def signed_distance_lower_bound(surface, points: np.ndarray) -> np.ndarray | None:
    """(N,) metres, at most each point's signed distance to ``surface`` (negative inside), from
    the surface's coarse grid (:class:`_DistanceGrid`, built on first use and kept while the
    surface lives); None for a surface that cannot be weakly referenced (no grid)."""
    try:
        grid = _GRIDS.get(surface)
        if grid is None:
            grid = _GRIDS[surface] = _DistanceGrid(surface)
    except TypeError:
        return None
    return grid.lower_bound(points)


def _culled_signed_distance(surface, points: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Signed distances where they can matter: exact for points whose distance may be below
    their radius, a lower bound above the radius elsewhere (penetration there is zero either way)."""
    bound = signed_distance_lower_bound(surface, points)
    if bound is None:   # no culling
        return np.asarray(surface.signed_distance(points), dtype=float)
    near = np.flatnonzero(bound < radii)
    if len(near) and hasattr(surface, "unsigned_distance"):
        # a positive bound proves the point outside, where the signed distance is the unsigned
        # one: no inside test (ray parity over each of the object's shells, most of the query's
        # time: the phone has 14)
        outside = bound[near] > 0.0
        if outside.any():
            bound[near[outside]] = np.asarray(surface.unsigned_distance(points[near[outside]]), dtype=float)
        near = near[~outside]
    if len(near):
        bound[near] = np.asarray(surface.signed_distance(points[near]), dtype=float)
    return bound


def penetration_depth(surface, anatomy: Anatomy, segment: int, poses: np.ndarray) -> np.ndarray:
    """d_inter of eq. 5.8: (N,) metres by which each sample's swept spheres enter the object.

    surface : core.graspmetrics.ObjectSurface (signed distance, negative inside)
    poses : (N, 4, 4) segment -> object, metres
    d_inter = max(0, max_k (r_k - d_k)), d_k the signed distance of the k-th axis point of
    :func:`hand_volume` and r_k its radius.
    """
    segment = _check_segment(segment)
    poses = _check_poses(poses, f"poses of {SEGMENT_NAMES[segment]}")
    return penetration_depths(surface, anatomy, {segment: poses})[segment]


def penetration_depths(surface, anatomy: Anatomy, poses_by_segment: dict) -> dict:
    """d_inter of many segments at once: {segment: (N_s, 4, 4)} -> {segment: (N_s,) metres}.

    One signed-distance query for all the segments' axis points (the query's set-up is most of
    its cost for a few thousand points).
    """
    volume = hand_volume(anatomy)
    chunks, shapes = [], []
    for s, poses in poses_by_segment.items():
        points, _ = volume[s]
        world = np.einsum("nij,kj->nki", poses[:, :3, :3], points) + poses[:, None, :3, 3]
        chunks.append(world.reshape(-1, 3))
        shapes.append((s, len(poses), len(points)))
    d_all = _culled_signed_distance(surface, np.concatenate(chunks),
                                    np.concatenate([np.tile(volume[s][1], n) for s, n, _ in shapes]))
    out, start = {}, 0
    for s, n, k in shapes:
        d = d_all[start:start + n * k].reshape(n, k)
        start += n * k
        out[s] = np.maximum(np.max(volume[s][1][None, :] - d, axis=1), 0.0)
    return out


def closing_segments(prior, settings: "GraspSettings") -> list:
    """Indices of the segments the contact-closing term acts on: the phalanges of
    ``settings.contact_segments`` that touched the object in every training sequence
    (contacts in the prior and ``contact_presence`` 1); empty when ``settings.contact_closing``
    is 0. See the module docstring."""
    if settings.contact_closing <= 0:
        return []
    presence = getattr(prior, "contact_presence", None)
    out = []
    for s in range(1, N_SEGMENTS):
        if SEGMENT_NAMES[s] not in settings.contact_segments or not has_contacts(prior, s):
            continue
        if presence is not None and float(presence[s]) < 1.0 - 1e-9:
            continue
        out.append(s)
    return out


def contact_trees(prior, segments) -> dict:
    """{segment: scipy.spatial.cKDTree} over each segment's (warped) contact points, object frame."""
    from scipy.spatial import cKDTree

    return {int(s): cKDTree(np.asarray(prior.contacts[s], dtype=float)) for s in segments}


def contact_gap(tree, anatomy: Anatomy, segment: int, poses: np.ndarray, cap: float = 0.01) -> np.ndarray:
    """(N,) metres: the gap between each sample's swept spheres (:func:`hand_volume`) and the
    nearest of the segment's contact points, max(0, min_k (|c_k - p_k| - r_k)) with c_k the
    contact point nearest the k-th axis point p_k and r_k its radius; at most ``cap``.

    tree : cKDTree of the segment's contact points (:func:`contact_trees`), object frame
    poses : (N, 4, 4) segment -> object, metres
    """
    points, radii = hand_volume(anatomy)[segment]
    world = np.einsum("nij,kj->nki", poses[:, :3, :3], points) + poses[:, None, :3, 3]
    d, _ = tree.query(world.reshape(-1, 3), distance_upper_bound=cap + float(radii.max()))
    d = np.minimum(d.reshape(len(poses), len(points)), cap + float(radii.max()))
    return np.clip(np.min(d - radii[None, :], axis=1), 0.0, cap)


def intersection_energy(surface, anatomy: Anatomy, segment: int, poses: np.ndarray,
                        sigma_inter: float = SIGMA_INTER) -> np.ndarray:
    """V4 = d_inter^2 / sigma_inter^2 (eq. 5.8, its constant Z dropped): (N,) float, nats.

    sigma_inter : metres (thesis "0.5", read as 0.5 mm; see the module docstring)
    """
    if not (np.isfinite(sigma_inter) and sigma_inter > 0):
        raise InvalidInputError(f"sigma_inter must be a positive number of metres, not {sigma_inter!r}")
    d = penetration_depth(surface, anatomy, segment, poses)
    return (d / sigma_inter) ** 2


def hand_energies(prior, surface, anatomy: Anatomy, candidates, settings: "GraspSettings",
                  only=None) -> list:
    """(V2, V3, V4) of every segment's samples: 16 triples of (N_s,) arrays, nats.

    candidates : 16 arrays (N_s, 4, 4) segment -> object. V3 is zero unless the segment is one
    of ``settings.contact_segments`` with contacts in the prior. V4 is zero with ``surface``
    None (no closed mesh). only : segment indices to evaluate (the others' entries are None);
    default all.
    """
    segments = range(N_SEGMENTS) if only is None else sorted(only)
    poses = [_check_poses(candidates[s], f"poses of {SEGMENT_NAMES[s]}") for s in range(N_SEGMENTS)]
    if surface is not None:
        depth = penetration_depths(surface, anatomy, {s: poses[s] for s in segments})
    out = [None] * N_SEGMENTS
    for s in segments:
        v2 = prior_energy(prior, s, poses[s])
        if SEGMENT_NAMES[s] in settings.contact_segments:
            v3 = settings.contact_weight * contact_energy(prior, s, poses[s])
        else:
            v3 = np.zeros(len(poses[s]))
        v4 = (depth[s] / settings.sigma_inter) ** 2 if surface is not None else np.zeros(len(poses[s]))
        out[s] = (v2, v3, v4)
    return out


# -----------------------------------------------------------------------------------
# synthesis

def _same_anatomy(a: Anatomy | None, b: Anatomy) -> bool:
    return (a is not None and a.side == b.side
            and np.allclose(a.rest_keypoints, b.rest_keypoints, atol=1e-9)
            and np.allclose(a.thickness, b.thickness, atol=1e-9))


def compact_prior(prior, decimals: int = 6):
    """The same densities with repeated samples merged: a HandPrior (or the prior itself).

    Rows of ``prior.samples`` whose 16 poses agree to ``decimals`` decimals (metres and
    rotation-matrix entries; 6: a micrometre) become one row with their weights summed, and
    repeated contact points of a segment one point with their weights summed, so
    ``log_density`` and ``contact_log_density`` are unchanged (up to the rounding) while
    costing less. Ground-truth training data repeats the held pose in every firmly held frame
    (56 rows of a sequence are a handful of distinct hands); tracked data rarely merges.
    """
    import dataclasses

    samples = np.asarray(prior.samples, dtype=float)
    key = np.round(samples.reshape(len(samples), -1), decimals)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    changes = {}
    if len(first) < len(samples):
        order = np.argsort(first)                       # keep the rows' original order
        remap = np.empty_like(order)
        remap[order] = np.arange(len(order))
        weights = np.bincount(remap[inverse], np.asarray(prior.weights, dtype=float), minlength=len(first))
        changes.update(samples=samples[first[order]], weights=weights,
                       sequence_index=np.asarray(prior.sequence_index)[first[order]])
    contacts, contact_weights, merged = [], [], False
    for c, w in zip(prior.contacts, prior.contact_weights):
        if len(c) == 0:
            contacts.append(c)
            contact_weights.append(w)
            continue
        _, first_c, inv_c = np.unique(np.round(c, decimals + 2), axis=0, return_index=True, return_inverse=True)
        inv_c = inv_c.reshape(-1)
        merged |= len(first_c) < len(c)
        contacts.append(c[first_c])
        contact_weights.append(np.bincount(inv_c, np.asarray(w, dtype=float), minlength=len(first_c)))
    if merged:
        changes.update(contacts=tuple(contacts), contact_weights=tuple(contact_weights))
    if not changes or not dataclasses.is_dataclass(prior):
        return prior
    return dataclasses.replace(prior, **changes)


def _initial_rows(prior, count: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of at most ``count`` prior rows, drawn by weight without replacement (sorted)."""
    weights = np.asarray(prior.weights, dtype=float)
    m = len(weights)
    if m <= count:
        return np.arange(m)
    positive = np.flatnonzero(weights > 0)
    if len(positive) <= count:
        return positive
    p = weights[positive] / weights[positive].sum()
    return np.sort(rng.choice(positive, size=count, replace=False, p=p))


def joint_gaps(anatomy: Anatomy, segment_poses: np.ndarray) -> np.ndarray:
    """(15,) metres: for segments 1..15, the distance from the parent's attachment point of
    the child (its rest origin in the parent's frame) to the child's origin."""
    poses = np.asarray(segment_poses, dtype=float)
    rest = anatomy.rest_local
    parents = poses[SEGMENT_PARENT[1:]]
    attach = np.einsum("nij,nj->ni", parents[:, :3, :3], rest[1:, :3, 3]) + parents[:, :3, 3]
    return np.linalg.norm(poses[1:, :3, 3] - attach, axis=1)


def snap_to_hand(anatomy: Anatomy, segment_poses: np.ndarray, tip_segments=()) -> HandPose:
    """The closed hand (joint angles, zero root offsets) nearest to 16 independent segment poses.

    segment_poses : (16, 4, 4) segment -> object; tip_segments : names of distal segments
    whose fingertip keypoints weigh 4x in the palm's rigid fit. Returns the HandPose (palm ->
    object); see the module docstring.
    """
    poses = np.asarray(segment_poses, dtype=float)
    from .transforms import rigid_fit

    ik = inverse_kinematics(anatomy, poses)
    # the rig's state space (thesis 6.3.1): hinge joints have no abduction (hand-model.md), so
    # what the independent bodies' relative rotation has of it is dropped, as the grasp file's
    # joint angles (named DoFs only) would drop it anyway
    closed = HandPose(ik.palm, np.where(JOINT_HAS_DOF, ik.angles, 0.0))
    target = keypoints_from_segments(anatomy, poses)
    current = keypoints_from_segments(anatomy, forward_kinematics(anatomy, closed))
    weights = np.ones(len(target))
    for name in tip_segments:
        s = SEGMENT_NAMES.index(name)
        finger = int(np.flatnonzero(FINGER_SEGMENTS[:, 2] == s)[0]) if s in FINGER_SEGMENTS[:, 2] else None
        if finger is not None:
            weights[TIP_KEYPOINTS[finger]] = 4.0
        else:
            weights[SEGMENT_KEYPOINTS[s]] = 4.0
    motion = rigid_fit(current, target, weights)
    return HandPose(motion @ closed.palm, closed.angles)


def hand_proposals(anatomy: Anatomy, config: np.ndarray, ranges, scale: float, count: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(count, 16, 4, 4) whole-hand samples around a configuration, in joint space.

    config : (16, 4, 4) segment -> object (the best configuration so far); ranges : the 16
    per-segment kernels (core.handsampling.SamplingRanges), scaled by ``scale``. Every
    proposal is the configuration's joint angles (inverse kinematics, root offsets kept)
    with every joint's (flex, abd, twist) moved uniformly within its segment's rotation
    half-ranges; every fourth proposal also moves the palm within the palm's kernel (the
    others keep it, so fingers of different proposals stay compatible with one palm). The
    per-segment kernels of the thesis move one segment at a time; these move whole fingers.
    """
    from .transforms import joint_rotation

    if count == 0:
        return np.zeros((0, N_SEGMENTS, 4, 4))
    base = inverse_kinematics(anatomy, config)
    half = np.array([r.rotation for r in ranges[1:]]) * scale                  # (15, 3)
    angles = base.angles[None] + rng.uniform(-1.0, 1.0, (count, N_SEGMENTS - 1, 3)) * half
    palm = np.broadcast_to(base.palm, (count, 4, 4)).copy()
    moved = np.arange(count) % 4 == 0
    k = int(moved.sum())
    d_rot = rng.uniform(-1.0, 1.0, (k, 3)) * np.asarray(ranges[0].rotation) * scale
    d_t = rng.uniform(-1.0, 1.0, (k, 3)) * np.asarray(ranges[0].translation) * scale
    palm[moved, :3, :3] = base.palm[:3, :3] @ joint_rotation(d_rot)
    palm[moved, :3, 3] = base.palm[:3, 3] + d_t @ base.palm[:3, :3].T
    offsets = np.broadcast_to(base.root_offsets, (count, 5, 3))
    return forward_kinematics(anatomy, HandPose(palm, angles, offsets))


#: the segments whose swept spheres must not enter another finger's (the middle and distal
#: phalanges and the thumb's two distal segments: the proximal phalanges touch at the knuckles)
OVERLAP_SEGMENTS = (2, 3, 5, 6, 8, 9, 11, 12, 14, 15)


def finger_overlap(anatomy: Anatomy, segment_poses: np.ndarray, chain=None) -> np.ndarray:
    """(K,) metres: the deepest overlap between the swept spheres (:func:`hand_volume`) of two
    different fingers, over OVERLAP_SEGMENTS; with ``chain`` (a finger's three segment indices)
    only the overlaps of that finger with the others. 0 where no two fingers overlap.

    segment_poses : (K, 16, 4, 4) segment -> object (any common frame), metres
    """
    from .handmodel import FINGER_SEGMENTS as FINGERS

    volume = hand_volume(anatomy)
    finger_of = {int(s): f for f, c in enumerate(FINGERS) for s in c}
    pts, rad, fin = [], [], []
    for s in OVERLAP_SEGMENTS:
        local, radii = volume[s]
        T = segment_poses[:, s]
        pts.append(np.einsum("kij,pj->kpi", T[:, :3, :3], local) + T[:, None, :3, 3])
        rad.append(radii)
        fin.append(np.full(len(radii), finger_of[s]))
    pts, rad, fin = np.concatenate(pts, axis=1), np.concatenate(rad), np.concatenate(fin)
    if chain is None:           # every pair of points of two different fingers, once
        i, j = np.nonzero(np.triu(fin[:, None] != fin[None, :]))
    else:                       # the chain's points against the other fingers'
        i, j = np.nonzero((fin[:, None] == finger_of[int(list(chain)[0])]) & (fin[None, :] != fin[:, None]))
    diff = pts[:, i] - pts[:, j]                                                   # (K, M, 3)
    d = np.sqrt(np.einsum("kmi,kmi->km", diff, diff))
    depth = (rad[i] + rad[j])[None, :] - d
    return np.maximum(depth.max(axis=1), 0.0) if len(i) else np.zeros(len(segment_poses))


def closed_hand_energy(prior, surface, anatomy: Anatomy, segment_poses: np.ndarray, angles: np.ndarray,
                       settings: "GraspSettings", segments=None, closing=None, overlap=None) -> np.ndarray:
    """The energy of closed hands: sum over segments of V2 + V3 + V4 plus the angle terms of the
    compatibilities (sum of (excess / sigma_angle)^2 over the joints' DoFs; the proximity term
    of a closed hand is zero), plus (overlap / sigma_inter)^2 with ``finger_overlap``: on the
    closed hand, unlike in the tree of belief propagation, two fingers can be kept from sharing
    space (the thesis leaves it out of its tree, 4.3.3). (K,) nats.

    segment_poses : (K, 16, 4, 4) segment -> object; angles : (K, 15, 3) radians
    segments : the segment indices to count (default all 16); the angle terms of their joints
    closing : {segment: cKDTree of its contact points} (:func:`contact_trees`): adds the
        contact-closing term (gap / contact_closing)^2 of :func:`contact_gap` for those segments
    overlap : (K,) metres, the hands' finger_overlap when the caller knows it (the whole hand moved
        rigidly keeps it), else it is computed
    """
    from .kinematics import limit_excess

    segments = list(range(N_SEGMENTS)) if segments is None else list(segments)
    k = len(segment_poses)
    candidates = [segment_poses[:, s] if s in segments else segment_poses[:1, s] for s in range(N_SEGMENTS)]
    parts = hand_energies(prior, surface, anatomy, candidates, settings, only=segments)
    total_v = np.zeros(k)
    for s in segments:
        total_v += parts[s][0] + parts[s][1] + parts[s][2]
    joints = [s - 1 for s in segments if s > 0]
    excess = limit_excess(angles, anatomy.side)[:, joints]
    total_v += np.sum((excess / settings.sigma_angle) ** 2, axis=(1, 2))
    if closing and settings.contact_closing > 0:
        for s in segments:
            if s in closing:
                total_v += (contact_gap(closing[s], anatomy, s, segment_poses[:, s]) / settings.contact_closing) ** 2
    if settings.finger_overlap:
        fingers = [s for s in segments if s > 0]
        chain = None if len(segments) == N_SEGMENTS or not fingers else fingers
        if chain is None or any(s in OVERLAP_SEGMENTS for s in chain):
            if overlap is None or chain is not None:
                overlap = finger_overlap(anatomy, segment_poses, chain)
            total_v += (np.asarray(overlap, dtype=float) / settings.sigma_inter) ** 2
    total_v[~np.isfinite(total_v)] = np.inf
    return total_v


def refine_closed_hand(prior, surface, anatomy: Anatomy, pose: HandPose, settings: "GraspSettings",
                       ranges, rng: np.random.Generator, closing=None):
    """Coordinate descent on the closed hand; a generator yielding (HandPose, energy) per round.

    Round r (kernel scale ``refine_scale * shrink^r`` of the per-segment ranges): the palm's
    pose is moved (the whole hand rigidly, joint angles kept) within the palm's kernel,
    ``samples / 2`` proposals, the best kept if better; then every finger's three joints are
    moved within their segments' rotation kernels, ``samples / 2`` proposals per finger, each
    finger's best kept if it lowers that finger's energy (with the palm fixed the fingers'
    energies are independent: this is max-product on the closed hand's tree). The energy is
    :func:`closed_hand_energy`. The snapped belief propagation result is the start, so the
    result is never worse than it in this energy.
    """
    from .handmodel import FINGER_SEGMENTS as FINGERS
    from .transforms import joint_rotation

    n = max(settings.samples // 2, 2)
    current = HandPose(pose.palm.copy(), pose.angles.copy())
    poses = forward_kinematics(anatomy, current)[None]
    energy = closed_hand_energy(prior, surface, anatomy, poses, current.angles[None], settings, closing=closing)[0]
    for r in range(settings.refine_rounds):
        scale = settings.refine_scale * settings.shrink ** r
        # the palm (the whole hand rigidly)
        d_rot = rng.uniform(-1.0, 1.0, (n, 3)) * np.asarray(ranges[0].rotation) * scale
        d_t = rng.uniform(-1.0, 1.0, (n, 3)) * np.asarray(ranges[0].translation) * scale
        palms = np.broadcast_to(current.palm, (n, 4, 4)).copy()
        palms[:, :3, :3] = current.palm[:3, :3] @ joint_rotation(d_rot)
        palms[:, :3, 3] = current.palm[:3, 3] + d_t @ current.palm[:3, :3].T
        angles = np.broadcast_to(current.angles, (n,) + current.angles.shape).copy()
        trial = forward_kinematics(anatomy, HandPose(palms, angles))
        # a rigid motion of the whole hand keeps the fingers' overlap: computed once
        same = np.full(n, finger_overlap(anatomy, trial[:1])[0]) if settings.finger_overlap else None
        values = closed_hand_energy(prior, surface, anatomy, trial, angles, settings, closing=closing,
                                    overlap=same)
        best = int(np.argmin(values))
        if values[best] < energy:
            current, energy = HandPose(palms[best], current.angles.copy()), float(values[best])
        # every finger on its own (the palm fixed)
        for chain in FINGERS:
            joints = chain - 1
            angles = np.broadcast_to(current.angles, (n,) + current.angles.shape).copy()
            half = np.array([ranges[s].rotation for s in chain]) * scale            # (3, 3)
            angles[:, joints] += rng.uniform(-1.0, 1.0, (n, 3, 3)) * half * JOINT_HAS_DOF[joints]
            angles[0] = current.angles                                                # the current one
            trial = forward_kinematics(anatomy, HandPose(np.broadcast_to(current.palm, (n, 4, 4)), angles))
            values = closed_hand_energy(prior, surface, anatomy, trial, angles, settings, segments=chain,
                                        closing=closing)
            best = int(np.argmin(values))
            if best != 0 and values[best] < values[0]:
                energy += float(values[best] - values[0])
                current = HandPose(current.palm, angles[best].copy())
        yield current, energy
    if settings.refine_rounds == 0:
        yield current, energy


def iter_synthesize_grasp(prior, anatomy: Anatomy, surface, settings: GraspSettings | None = None):
    """Grasp synthesis as a job: a generator yielding (step, total, label), returning a GraspResult.

    prior : core.prior.HandPrior, warped to the target object (its samples in the target's
        frame); retargeted to ``anatomy`` (if it is not, it is retargeted here)
    anatomy : the hand to grasp with
    surface : core.graspmetrics.ObjectSurface of the target mesh (object frame, metres)
    settings : GraspSettings (default values when None)
    """
    from .handbp import belief_propagation, hand_log_compatibilities, max_product
    from .handsampling import best_samples, default_ranges, level_scale, sample_around

    settings = settings or GraspSettings()
    if not isinstance(anatomy, Anatomy):
        raise InvalidInputError(f"anatomy must be a core.anatomy.Anatomy, not {type(anatomy).__name__}")
    began = time.perf_counter()
    total = settings.levels + settings.refine_rounds + settings.closing_rounds + 3
    yield 0, total, "preparing the prior"
    if not _same_anatomy(getattr(prior, "anatomy", None), anatomy):
        prior = prior.retargeted(anatomy)
    prior = compact_prior(prior)
    samples = np.asarray(prior.samples, dtype=float)
    if samples.ndim != 4 or samples.shape[1:] != (N_SEGMENTS, 4, 4) or len(samples) == 0:
        raise InvalidInputError(f"the prior has no usable samples: shape {samples.shape}, expected "
                                f"(M, 16, 4, 4) with M >= 1; build it from at least one firm grasp")
    rng = np.random.default_rng(int(settings.seed))
    touched = [SEGMENT_NAMES[s] for s in range(N_SEGMENTS) if has_contacts(prior, s)]

    def potentials(candidates, sigma_prox):
        log_phi = []
        parts = hand_energies(prior, surface, anatomy, candidates, settings)
        for v2, v3, v4 in parts:
            total_v = v2 + v3 + v4
            total_v[~np.isfinite(total_v)] = np.inf   # an impossible sample
            log_phi.append(-total_v)
        log_psi = hand_log_compatibilities(anatomy, candidates, sigma_prox, settings.sigma_angle)
        return log_phi, log_psi, parts

    # 1. initialisation over the warped samples
    rows = _initial_rows(prior, settings.init_samples, rng)
    candidates = [samples[rows, s] for s in range(N_SEGMENTS)]
    log_phi, log_psi, parts = potentials(candidates, settings.sigma_prox)
    belief = belief_propagation(log_phi, log_psi)
    best, log_max = max_product(log_phi, log_psi)
    config = np.stack([candidates[s][best[s]] for s in range(N_SEGMENTS)])
    config_parts = [tuple(p[best[s]] for p in parts[s]) for s, p in enumerate(parts)]
    yield 1, total, f"initialised from {len(rows)} warped samples, log p {log_max:.1f}"

    # 2. rounds of local sampling and belief propagation
    ranges = [r.scaled(settings.range_scale) for r in default_ranges(anatomy)]
    for level in range(settings.levels):
        scale = level_scale(level, settings.levels, settings.shrink)
        kernels = [best_samples(belief[s], candidates[s], settings.keep) for s in range(N_SEGMENTS)]
        hands = hand_proposals(anatomy, config, ranges, scale, settings.hand_samples, rng)
        candidates = []
        for s in range(N_SEGMENTS):
            drawn = sample_around(kernels[s], ranges[s].scaled(scale), settings.samples, rng)
            # the best so far stays a candidate
            candidates.append(np.concatenate([drawn, hands[:, s], config[s][None]]))
        progress_fraction = level / (settings.levels - 1) if settings.levels > 1 else 1.0
        sigma_prox = settings.sigma_prox * (settings.final_sigma_prox / settings.sigma_prox) ** progress_fraction
        log_phi, log_psi, parts = potentials(candidates, sigma_prox)
        belief = belief_propagation(log_phi, log_psi)
        best, log_max = max_product(log_phi, log_psi)
        config = np.stack([candidates[s][best[s]] for s in range(N_SEGMENTS)])
        config_parts = [tuple(p[best[s]] for p in parts[s]) for s, p in enumerate(parts)]
        yield 2 + level, total, f"round {level + 1} of {settings.levels}, log p {log_max:.1f}"

    # 3. the closed hand, refined as a whole, and its metrics. Two starts: the snapped belief
    # propagation result, and the observed hand (a prior row, closed) of lowest closed-hand
    # energy; the refined one of lower energy wins. Belief propagation picks each segment's
    # sample, and mixing rows of different demonstrations can be worse than any one of them
    # (the one-finger grasp of a tiny handle among two-finger demonstrations, figure 5.17)
    pose = snap_to_hand(anatomy, config, tip_segments=[n for n in touched if n in settings.contact_segments])
    starts = [pose]
    observed = _best_observed(prior, surface, anatomy, settings, rng)
    if observed is not None:
        starts.append(observed)
    best_value = np.inf
    for k, start in enumerate(starts):
        value, refined = np.inf, start
        for step, (refined, value) in enumerate(refine_closed_hand(prior, surface, anatomy, start, settings,
                                                                   ranges, rng)):
            yield 2 + settings.levels + step, total, \
                f"closed-hand refinement {step + 1} of {settings.refine_rounds} (start {k + 1} of " \
                f"{len(starts)}), energy {value:.1f}"
        if value < best_value:
            best_value, pose = value, refined
    # 4. contact closing (ours): the winner refined once more with the contact-closing term
    closing = contact_trees(prior, closing_segments(prior, settings))
    if closing and settings.closing_rounds > 0:
        import dataclasses

        closing_settings = dataclasses.replace(settings, refine_rounds=settings.closing_rounds)
        for step, (pose, value) in enumerate(refine_closed_hand(prior, surface, anatomy, pose, closing_settings,
                                                                ranges, rng, closing)):
            yield 2 + settings.levels + settings.refine_rounds + step, total, \
                f"contact closing {step + 1} of {settings.closing_rounds}, energy {value:.1f}"
    segment_poses = forward_kinematics(anatomy, pose)
    keypoints = keypoints_from_segments(anatomy, segment_poses)
    from .graspmetrics import grasp_metrics

    metrics = grasp_metrics(anatomy, segment_poses, surface, contact_segments=list(touched))
    energies = {name: np.array([config_parts[s][i] for s in range(N_SEGMENTS)], dtype=float)
                for i, name in enumerate(("prior", "contact", "intersection"))}
    energies["log_max"] = float(log_max)
    result = GraspResult(
        segment_poses=segment_poses, pose=pose, keypoints=keypoints, metrics=metrics,
        bp_segment_poses=config, gaps=joint_gaps(anatomy, config),
        snap_shift=np.linalg.norm(segment_poses[:, :3, 3] - config[:, :3, 3], axis=1),
        energies=energies, contact_segments=touched, seconds=time.perf_counter() - began)
    yield total, total, "grasp synthesized"
    return result


def _best_observed(prior, surface, anatomy: Anatomy, settings: "GraspSettings", rng) -> HandPose | None:
    """The prior's row (an observed hand, closed by inverse and forward kinematics) of lowest
    :func:`closed_hand_energy`; at most ``init_samples`` rows, drawn by weight when there are more."""
    from .kinematics import inverse_kinematics

    rows = np.arange(len(prior.samples))
    if len(rows) > settings.init_samples:
        w = np.asarray(prior.weights, dtype=float)
        rows = rng.choice(rows, size=settings.init_samples, replace=False, p=w / w.sum())
    observed = inverse_kinematics(anatomy, np.asarray(prior.samples, dtype=float)[rows])
    observed = HandPose(observed.palm, np.where(JOINT_HAS_DOF, observed.angles, 0.0))
    hands = forward_kinematics(anatomy, observed)
    energy = closed_hand_energy(prior, surface, anatomy, hands, observed.angles, settings)
    if not np.any(np.isfinite(energy)):
        return None
    best = int(np.argmin(energy))
    return HandPose(observed.palm[best].copy(), observed.angles[best].copy())


def synthesize_grasp(prior, anatomy: Anatomy, surface, settings: GraspSettings | None = None,
                     progress=None) -> GraspResult:
    """Synthesize one grasp of the target object (thesis 5.5); see :func:`iter_synthesize_grasp`.

    progress : optional callable(step, total, label) called after every round
    """
    from .jobs import run_with

    return run_with(iter_synthesize_grasp(prior, anatomy, surface, settings), progress)
