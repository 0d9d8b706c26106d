"""Occlusion-robust hand tracking in range data (thesis chapter 4, sections 4.2-4.3).

Sixteen local 6-DoF trackers, one per hand segment, each a set of N weighted
pose samples, are tied by a tree-shaped Markov random field:

* **Local proposals** (4.3): each segment draws N samples around its kernels,
  every pose parameter uniformly within its own range (``core.handsampling``;
  fingers bend faster than they spread).
* **Observation** (4.3.1): each phalanx's own primitives (``core.handpatches``,
  not the skinned mesh that made a synthetic capture) are rendered by analytic
  ray casting into a depth patch around the predicted position and compared
  with the data through the extended distance transform of the skin pixels
  (``core.observation``: d_u of equation 4.1, the mean over model pixels,
  L = exp(-alpha (d/sigma_obs)^2) of 4.3). The palm has no observation model.
* **Occlusion** (4.3.2): self-occluded pixels (data 10 mm closer than the
  model) and object-occluded pixels (non-skin data closer than the model) are
  left out of the mean; alpha, the unoccluded fraction of the segment at its
  *predicted* pose, flattens the likelihood of occluded segments.
* **Constraints** (4.3.3): the compatibility psi = p_prox p_ang of every edge
  of the hand tree (sigma_prox 5 mm; flexion, abduction, twist against the
  soft ranges of hand-model.md, sigma 10 degrees), combined with the
  likelihoods by exact two-pass belief propagation (``core.handbp``); the
  beliefs are each segment's posterior.
* **Hierarchy** (4.3.4): several levels per frame (10 in the thesis) of
  sample, observe, infer; the S' = 5 best samples of each segment carry
  uniform kernels, shrinking level by level, into the next level.
* **Dynamics** (4.3.4): between frames a constant-velocity prediction of the
  segments, then ICP for the large global motion: the skin points of the
  last frame against this frame's (data to data), then this frame's skin
  points against the hand's visible model points (data to model): the
  phalanges' primitives and the palm's surface as the first frame showed it
  (``palm_template``).
* **Initialisation** (4.2.2): the 21 keypoints of the first frame (the
  recording's /hand/keypoints, or a JSON file) fit the anatomy (``core.fitting``,
  Hamilton & Dunsmuir rectification) and the first pose.

The output of a frame is the jointly most probable configuration of the last
level (max-product). Results are written per shared/spec/recording.md
(/hand/segments, /hand/keypoints, /hand/joints) plus /hand/tracking (gaps and
occlusion per segment) and the anatomy as the attachment "hand_anatomy.json".

Our choices where the thesis says little, each measured on ``fist`` at 320x240
(160 frames, first frame's ground-truth keypoints; frame error mean, the
default sensor model / the "clean" sensor; before these choices 16.7 and
18.7 mm (seeds 0 and 1) / 9.0 mm, with them 14.3 and 15.1 / 3.5 mm. At
640x480 they help without the artefacts (clean 6.2 -> 4.9 mm) but not with
them (13.9 and 12.4 -> 15.5 and 14.7 mm): there the artefacts decide. The
samples: cup 10.4 -> 7.4 mm, phone 10.6 -> 11.1 mm, camera 7.3 -> 7.8 mm):

* The constant velocity is predicted along the hand tree: every child's pose
  in its parent's frame (its joint motion, including the small joint gaps
  the soft constraints allow) moves on at ``velocity`` (0.75) of its last
  step, composed from the palm down. A curling finger keeps curling about its
  joints instead of extrapolating each phalanx's camera-frame motion on its
  own. The palm itself is not extrapolated: its motion is the ICP's (below);
  extrapolating it carries the tracker's own corrections on as velocity (the
  palm has no observation, so those are frequent). ``prediction="segment"``
  restores the per-segment prediction of the thesis's wording.
* The global ICP runs in two steps. Data to data (the last frame's hand
  skin points onto this frame's, the registration of scans of thesis 3.3)
  measures the hand's motion without the model; data to model (this frame's
  skin points onto the visible primitives and a palm plate) then anchors the
  hand on the data. Data to model alone moves even a hand at its true pose
  (model and skin differ; about 1.5 degrees); data to data alone drifts over
  long sequences (fist, 160 frames: 28-31 mm, measured with other choices
  then under test).

* Skin is the colour segmentation alone, pixels without depth removed after it
  (``frame_skin(color_first=True)``), and the palm's proposal is half its default range
  (``palm_range_scale``): fist at 320x240, 160 frames, 17.6 -> 8.5 mm, at 640x480 9.8 -> 7.9 mm;
  the error of 40 frames now falls with N (32 / 64 / 128: 9.4 / 8.1 / 7.7 mm, before 5.9 /
  10.1 / 11.3); occlusion level 3 7.9 -> 8.3 mm (docs/tracking.md, "Why more samples hurt").

What did not help (the same measurements): a point-to-plane data-to-model ICP
(it restores a hand slid along its fingers but converges 3-8 mm and 2-7
degrees off the true pose); excluding model pixels at grazing angles; growing
the skin mask by depth continuity; treating missing depth inside the hand as
occlusion; thinner fingertip primitives; a plane fit of the palm's skin for
the palm's prediction; full velocity (diverges); 20 levels of 32 samples or a
slower shrink; a wider or narrower dynamic prior; proposals that move the
phalanges only 2 mm along their bone instead of 6-8 mm (the likelihood ignores
unexplained data, so a distal phalanx retracted into its middle phalanx's skin
is not penalised, and its mean d_u even drops, the capsule's tip being fuller
than the synthetic finger's): better on fist, 14 and 19 mm instead of 8 mm on
the cup sample.

* A data-to-model term (``coverage_weight``, ours): the thesis's likelihood
  ignores unexplained data (4.3.1), so a finger can leave its data for a
  neighbour's or fold onto the palm's skin at no cost (seen on the spread
  fist's opening: the middle finger slid onto the index finger's data, the
  index folded onto the palm). Every level, each skin point of the hand is
  given to the segment of the nearest point of the current estimate's visible
  surface, and each phalanx's samples pay for the mean distance of its points
  from their surface: the two directions of a chamfer distance, the thesis's
  and its mirror. On the fist's frame 4, the middle finger moved onto the
  index finger's data scores -1.35 against -0.65 at the truth in the thesis's
  term, and -17.8 against -0.2 in this one. Two details, each measured:
  points go only to the *visible* surface (where neither another phalanx nor
  the data hide it, 4.3.2): nearest in 3D, a finger hidden behind others (the
  cup sample's hand seen from its side) took its neighbours' points (cup
  16.4 mm, little finger lost); and the proximal phalanges are measured from
  their joints (the observation's primitives start in the palm's flesh,
  ``core.handpatches.PROXIMAL_START``; their caps there pulled the phalanges
  toward the knuckles' skin: one frame from a perfect past, cup 2.06 against
  1.82 mm without the term; from the joints 1.82). Dropping those points
  instead lost the occlusion sequence (level 4: 31 mm). Fist at 320x240, 160
  frames, seeds 0 / 1 / 2: 10.34 / 4.86 / 4.93 -> 2.67 / 3.41 / 2.76 mm;
  occlusion levels 3 / 4 (seed 0): 4.17 / 15.60 -> 2.68 / 9.20 mm; samples
  phone 8.17 -> 6.22, camera 6.93 -> 6.50, but cup 4.73 -> 7.28 mm (its
  little finger, curled under the handle and hidden, is lost: 9.6 -> 24 mm at
  its middle phalanx; the other fingers gain, middle_dp 4.6 -> 2.5 mm).
  Weight 2 (1: fist 3.48 / 3.70 / 3.55 mm; 4: 2.98 / 4.00 / 3.23 and
  occlusion level 4 21 mm). Not kept: scaling the term by alpha; the same
  term for the palm against its template (one frame from a perfect past:
  palm 2.2 -> 2.3 mm, ten times stronger 3.2 mm: the palm's skin is not
  rigid, the knuckles' changes as the fingers curl); a 5 mm cap per point
  (fist 3.82, cup 9.08 mm).

* A phalanx at least half hidden by an object keeps its predicted joint
  rotation (``hold``): its samples are its parent's, carried by the predicted
  joint transform, and each goes only with the parent sample it came from.
  The thesis's soft ranges alone let the fingers behind an object curl frame
  by frame (docs/tracking.md, "Hidden phalanges").
- The knuckles' band (the skin between the knuckles and the proximal
  phalanges' primitives, which moves with the fingers) leaves the
  data-to-model ICP while an object hides most of the fingers and the palm is
  seen (``knuckle_release``): with the fingers' data ending at the occluder it
  slid the palm along them.

What remains: with the default sensor model the closure of ``fist`` (frames
16-25) and its openings (50-59, 130-149) still lose the distal phalanges for
a while: the structured-light artefacts leave their true pixels 0-30 % skin,
50-77 % without depth. Occlusion level 4 (two thirds of every finger hidden)
is still 2.0 mm off at 320x240 and 1.6 mm at 640x480 (level 0: 1.0 and 0.9):
only a stub of each proximal phalanx is seen, and the hidden phalanges follow
its direction's error. One frame
tracked from the true poses of the two before (320x240, every 8th frame, the
palm template from frame 0) is 1.05 mm off on average: a single frame is
near the thesis's 1.04 mm, the sequence's error accumulates: the palm slides
up to 3-4 mm along the fingers while they curl or open, and 2-3 mm across the
hand in the closed fist, whose distal phalanges sit in a second optimum that
the likelihood prefers. docs/tracking.md has the measurements, including an
articulated ICP that was tried and not kept.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .anatomy import Anatomy
from .errors import InvalidInputError
from .handmodel import (
    ATTACHMENT_KEYPOINTS, N_SEGMENTS, ROOT_SEGMENTS, SEGMENT_NAMES, SEGMENT_PARENT, angles_to_dict,
)
from .kinematics import forward_kinematics, inverse_kinematics, keypoints_from_segments
from .threads import check_thread_count

#: the segments with an observation model (all phalanges; the palm has none, thesis 4.3.1)
PHALANGES = np.arange(1, N_SEGMENTS)
#: the four fingers' twelve phalanges (index_pp ... little_dp)
FINGER_PHALANGES = np.arange(4, N_SEGMENTS)
#: the five fingertips' keypoints (hand-model.md order: thumb_tip, index_tip, ..., little_tip)
FINGERTIP_KEYPOINTS = np.array([4, 8, 12, 16, 20])
#: a phalanx given fewer skin points than this has no data-to-model term in that level
MIN_COVERAGE_POINTS = 5
#: at most about this many of a phalanx's skin points enter its data-to-model term (evenly strided)
MAX_COVERAGE_POINTS = 64
#: the ICP's and the data-to-model term's skin points of a frame: at most about this many (a
#: pixel grid thins them, ``HandTracker._hand_data``)
MAX_HAND_POINTS = 3000
#: the reach of the data-to-model ICP's overhang pairs (``HandTrackSettings.icp_overhang``), metres
OVERHANG_DISTANCE = 0.004
#: the broadness factors ``HandTrackSettings.fit_broadness`` chooses among (side-to-side radius /
#: the anatomy's front-to-back one; ``core.handpatches.BREADTH_TO_DEPTH`` is the default, 1.1)
BROADNESS_CHOICES = np.round(np.arange(0.80, 1.2001, 0.05), 2)
#: the fit of the broadness scores the phalanges at least this share of which is seen ...
BROADNESS_SEEN = 0.5
#: ... when at least this many are (else the default ratio stays) ...
BROADNESS_MIN_SEEN = 5
#: ... and when a parabola follows their scores over the choices to within this share of the
#: scores' range (root mean square)
BROADNESS_MAX_RESIDUAL = 0.15
#: the hold (``HandTrackSettings.hold``) acts on a phalanx at least this share of which an
#: object hides at its prediction. Misclassified skin and the structured-light spill of fast
#: fingers count as small object occlusions too: held from every share on (with the soft hold
#: factor measured first), the fist's curling fingers were held back (640x480, seeds 0 / 1: 2.93 /
#: 3.07 -> 3.93 / 3.47 mm); from half on, 3.01 mm (seed 0)
HOLD_SHARE = 0.5
#: the knuckles' band of the data-to-model ICP (``HandTrackSettings.knuckle_release``): from this
#: far (metres) before the knuckles' line to the start of the proximal phalanges' primitives
KNUCKLE_BAND_BELOW = 0.010
#: the band is left out of the fit while an object hides at least this mean share of the four
#: fingers' twelve phalanges at the last frame's prediction ...
KNUCKLE_RELEASE_HIDDEN = 0.5
#: ... and at least this share of the palm template's points outside the band has a skin point
#: within KNUCKLE_SEEN_DISTANCE at the prediction (the palm itself holds the fit)
KNUCKLE_RELEASE_PALM_SEEN = 0.9
KNUCKLE_SEEN_DISTANCE = 0.005


@dataclass(frozen=True)
class HandTrackSettings:
    """The tracker's parameters (units: metres, radians; thesis values where it gives them).

    samples : N, samples per segment and level
    levels : hierarchy levels per frame (thesis 10; 15 here: the kernels end at 0.75^14 = 1.8 % of
        the first level's ranges instead of 7.5 %. Measured against 10, mean frame error, mm,
        320x240: fist seeds 0-2 2.73 / 2.60 / 2.54 -> 2.53 / 2.49 / 2.54, fist 640x480 3.08 ->
        2.95, occlusion levels 0-3 1.19 / 1.20 / 1.96 / 1.71 -> 1.00 / 1.05 / 1.77 / 1.59, level
        4 seeds 0-2 3.75 / 4.38 / 3.28 -> 3.06 / 3.11 / 3.28, cup 7.97 -> 7.56, phone 4.55 -> 3.64,
        camera 5.18 -> 5.66; about 1.5 times the time. 20 levels, or 15 shrinking by 0.83 to end
        where 10 did: occlusion level 0 slid to 1.70-1.72 mm; docs/tracking.md)
    keep : S', the best samples that carry kernels into the next level (thesis 5)
    shrink : kernel size factor from one level to the next
    sigma_obs : the observation's accuracy (thesis: a user parameter), metres
    sigma_prox : proximity constraint, metres (thesis 5 mm)
    sigma_angle : angle constraints, radians (thesis 10 degrees)
    self_occlusion : data this much closer than the model is self-occlusion (thesis 10 mm)
    thickness_scale, broadness_scale : the primitives' size against the anatomy (4.2.2);
        broadness_scale None: ``fit_broadness`` chooses it, or the default ratio
    fit_broadness : with broadness_scale None, choose the primitives' side-to-side radius from the
        first frame's data at the initial pose (thesis 4.2.2: the model's broadness adapts to the
        hand; ``HandTracker.fit_broadness``): the peak of a parabola through the scores (eq. 4.3
        plus the data-to-model term of the phalanges at least ``BROADNESS_SEEN`` seen) over
        ``BROADNESS_CHOICES`` (0.80-1.20 times the anatomy's thickness). With fewer than
        ``BROADNESS_MIN_SEEN`` such phalanges (a hand seen from its side, behind an object), or
        scores without one smooth optimum, the default ratio (1.1) stays. Off by default: the
        synthetic hand's fingers, cut apart where they touch, are narrower than anthropometry's
        1.1, and its first frames choose 0.98-1.06; tracked with that, occlusion at 640x480 came
        out better at every level (levels 0-4 0.84 / 0.82 / 0.91 / 0.87 / 1.39 mm against 0.90 /
        0.89 / 1.02 / 1.18 / 1.59), but the phone 5.20 against 3.64 mm and the 320x240 fist
        2.61 / 2.34 / 2.85 against 2.53 / 2.49 / 2.54 (docs/tracking.md, "The primitives'
        broadness")
    tapered : the phalanges' primitives narrow toward the tip (``core.handpatches.finger_profile``;
        the ruled surfaces of thesis figure 4.3a); False: capsules of constant cross-section.
        Measured on the default fist at 640x480 (160 frames): mean frame error 7.91 -> 6.82 mm;
        one frame tracked from the true poses of the two before (every 8th frame): 1.88 -> 1.56 mm
    range_scale : scales every segment's proposal ranges (core.handsampling defaults)
    palm_range_scale : a further factor on the palm's proposal ranges (core.handsampling's
        PALM_RANGES, 15 mm and 10-15 degrees). The palm has no observation model (4.3.1): its
        samples are weighed only by the constraints to its children and the dynamic prior, so
        wide palm proposals let the fingers' likelihoods, which all prefer phalanges slid a few
        millimetres toward the palm (a capsule's tip is fuller than the skin's tapered one),
        drag the whole hand along its fingers; the ICP (4.3.4) is the palm's measurement of its
        motion. Measured on the default fist at 320x240, 160 frames, mean frame error for the
        sampling seeds 0 / 1 / 2: 1.0: 17.6 / 18.1 / 15.3 mm, 0.3: 11.5 / 11.6 / 12.4 mm; 0.3
        lets a start 6 mm beside the hand drift (3.9 mm after 6 frames), 0.5 (with the colour
        segmented first, ``frame_skin``): 8.5 / 6.3 mm (docs/tracking.md has the whole table)
    stride : pixel stride of the patches (2 halves the work at 640x480)
    velocity : share of the last frame's joint motion the prediction carries on (1 = constant velocity)
    prediction : "chain" (every segment's motion relative to its parent; the palm's from the ICP)
        or "segment" (every segment's own camera-frame motion at ``velocity``, then the ICP)
    icp : predict the global motion by ICP (4.3.4): data to data, then data to model
    icp_data : include the data-to-data step
    icp_overhang : the data-to-model step also pulls the model back where it spills over the
        skin's silhouette (``HandTracker._icp``'s ``overhang``; ours, in the spirit of the 2D
        silhouette term of Tagliasacchi et al. 2015): each iteration pairs every visible model
        point that projects off the skin (and that no data hide, 4.3.2) with its nearest data
        point within ``OVERHANG_DISTANCE``. Matched only data to model, an open hand's points all
        find model points straight below them: a 3 mm shift across or along the hand stayed
        2.99 / 3.15 mm after the ICP (fist 640x480, frame 80), with these pairs 0.58 / 1.09 mm.
        Off by default: over the benchmark's sequences it holds the open hands' palms (no slide
        on occlusion levels 0-2 in nine runs), but a closing finger that lags its data spills
        too and the rigid fit moves the whole hand for it (the phone lost a finger, 9.76 mm with
        ``fit_broadness``; docs/tracking.md, "The ICP against the silhouette")
    palm_template : the data-to-model step's palm is the skin seen on the palm at the first
        frame (at the initial pose, leaving out what the phalanges cover: a thumb over the
        palm), not the plate of ``palm_plate`` (see ``palm_template``).
        The plate, flat at half the palm's thickness, is not the palm a camera sees (thenar,
        hypothenar, the palm's curve): at the true poses of the default fist at 640x480 the ICP
        moved the palm 2.99 mm and 2.0 degrees off them on average (every 8th frame), with the
        template 0.93 mm and 0.65 degrees. Tracking, mean frame error: fist 640x480 6.82 -> 4.70
        mm, occlusion levels 3 / 4 (320x240) 8.3 / 14.6 -> 6.1 / 8.2 mm, camera sample (seeds
        0-2) 7.33 -> 6.86 mm
    data_icp_margin : metres; the data-to-data step uses the skin points of the palm only, from
        the wrist to this far beyond the knuckles (None: every hand point). Measured (clean
        640x480 fist, 40 frames): 6.7 -> 3.6 mm; the cup sample, 80 frames: 7.8 -> 6.6 mm
    icp_distance : ICP correspondence distance, metres
    max_distance : cap on a model pixel's distance d_u, metres, or None for the thesis's plain
        mean. The synthetic captures' structured-light artefacts on fast finger motion (thesis
        figure 3.2) and the silhouettes, where a model pixel lies over skin far behind it, give
        single pixels tens of millimetres that pull a sample off a finger; 10 mm, the
        self-occlusion threshold (about a finger's diameter), bounds them
    motion_sigma : (translation m, rotation rad) of the dynamic prior: every sample's weight has a
        Gaussian factor in its distance from the segment's prediction. The thesis samples around
        the prediction (4.3.4) but weighs samples by likelihood and constraints only; without this
        factor a segment without evidence (fully occluded, no skin in the frame) takes any sample
        its neighbours allow and wanders, where p(x_t | x_t-1) keeps it at its prediction
    skin_theta : theta_skin of the skin colour segmentation (thesis 3.2). ``hoi skin-roc`` puts
        the hands of the synthetic captures (rendered, lit Monk tones) at p(skin|c) 0.2-0.35, under
        the detector's default 0.5; at 0.15 they are found while blue, green and grey objects stay
        non-skin (their p(skin|c) is below 0.02, 0.02 and 0.17 at 5 % false positives)
    prior_weight : with a hand pose prior (thesis 5.5, ``hoi track --prior``), the factor of its
        term V2 = -log p_prior(x_s) in every segment's log phi (1: the thesis's eq. 5.5)
    contact_terms : with a prior, phi also carries eq. 5.5's other two factors: the contact
        attraction V3 (eq. 5.7) of the distal phalanges (the thesis's "V3 of the distal
        phalanges"; ``core.grasp.contact_energy``) and the intersection term V4 (eq. 5.8, every
        segment, sigma_inter ``core.grasp.SIGMA_INTER``; needs the prior's mesh closed, else it
        is left out with a warning). The thesis tracks "with the additional term of the pose
        prior" (5.5) and names V3 and V4 for synthesis; its contact points, warped by the mesh
        warp itself, are what stays accurate across objects, where the warped samples lie off
        by the warp's extrapolation. bench_trackprior's cross-cup prior, occluded middle_dp mean
        / max at level 1: 7.4 / 8.7 mm with V2 alone, 3.9 / 5.1 mm with V2-V4 (docs/tracking.md)
    prior_min_sigma : metres; while tracking, the prior's 6D kernels (``core.prior``'s sigma) are at
        least this wide. The thesis built its tracking priors from tracked frames, where its kernel
        heuristic (10 x the largest nearest-neighbour gap) gives 16-28 mm on ours (the cup sample,
        ``core.prior``'s docstring); a prior from one ground-truth sequence has no spread and gets
        ``core.prior.MIN_SIGMA``, 5 mm, as narrow as the proximity constraint (sigma_prox), and its
        mode then overrules the tracked neighbours of a hidden phalanx: across persons and cups
        the mode lies 5-9 mm from the tracked hand's. ``hoi grasp`` keeps the prior's own kernels
        (there the prior is the only evidence of the hand's shape; 15 mm cost a transfer 2.3 mm at
        a contact). bench_trackprior, cross-cup prior, occluded middle_dp mean / max at level 1,
        seeds 0 / 1 / 2: 4.2 / 5.7 mm (seed 0) with 5 mm kernels, with 15 mm 1.6 / 2.6, 2.0 / 3.4,
        2.0 / 3.9 mm (docs/tracking.md, "The prior's kernels while tracking")
    prior_samples : N on the frames where a prior acts (its gate, ``prior_gate``), instead of
        ``samples``. A hidden phalanx's belief there is the product of the prior's 6D kernel and
        the 5 mm proximity constraint to its seen parent, a small part of its proposal; of 64
        uniform samples few fall in it, and which do changes the frame's estimate by millimetres
        from one sampling seed to the next. bench_trackprior, cross-cup prior, occluded
        middle_dp max at level 1 on sampling seeds 0-4: 2.6 / 3.4 / 3.9 / 3.7 / 4.1 mm with 64,
        2.9 / 2.5 / 2.9 / 3.0 / 2.6 mm with 128 (without the prior, 128: 11.1 / 12.7 / 12.6 / 14.9 /
        14.1 mm, lost). Not for every frame: without a prior, 128 cost occlusion level 0 1.00 -> 1.15
        mm and level 4 2.00 -> 2.41, and lost the phone sample (3.90 -> 10.07 mm); about 1.5 times
        the time a frame (docs/tracking.md, "More samples where the prior acts")
    prior_gate : metres; the prior acts on a frame only while a fingertip of the predicted hand
        lies within this distance of the object's mesh (the prior's, on the object's pose): the
        prior describes the hand holding the object (its frames are the firmly held ones, 5.3) and
        would drag an approaching or leaving hand onto the grasp. (A gate on the palm's distance
        to the prior's palms fails across objects and persons: the scripted palms of one person on
        the big and the medium cup lie 27 mm apart.)
    coverage_weight : factor of the data-to-model term (ours; 0: the thesis's likelihood alone).
        The thesis's likelihood (4.3.1) ignores data no model pixel lies on, so a finger can leave
        its data for a neighbour's, or fold onto the palm's skin, at no cost. Per level every skin
        point of the hand is given to the segment of the nearest point of the current estimate's
        visible surface (the prediction, then each segment's best sample of the last level; the
        phalanges where neither another phalanx nor the data hide them, 4.3.2, the palm by its ICP
        surface), and the samples of a phalanx pay -w (dbar / sigma_obs)^2 with dbar the mean
        distance of its points from the sample's surface (``core.handpatches.surface_distance``
        on the primitives drawn from the joints, each distance capped at ``max_distance``)
    coverage_radius : metres; skin points farther than this from every segment of the estimate
        belong to none (the forearm, another hand)
    hold : a phalanx an object hides at least ``HOLD_SHARE`` of at its prediction (object occlusion,
        4.3.2) keeps its predicted joint rotation (ours): its samples are its parent's samples
        carried by the predicted joint transform (parents first, so a hidden chain moves as one with
        its first seen phalanx), and in psi each goes only with the parent sample it came from. The
        thesis hallucinates a hidden finger from the anatomical constraints alone (4.4.1). Those
        leave it free inside its soft ranges: behind an object it curled frame by frame (the
        spreading hand with two thirds of every finger hidden: distal phalanges 20-28 mm off), and
        the half-seen stub of a proximal phalanx (at 320x240 a 5 degree turn moves its seen end by
        under a pixel) steered its hidden children off. Occlusion levels 1-4 at 320x240, mean over
        the sampling seeds 0-2: 1.56 / 2.35 / 4.12 / 8.66 mm without, 1.46 / 1.94 / 2.02 / 4.70 mm
        with it. Self-occlusion does not count: the fist's curling fingers, hidden behind their
        neighbours, move (a soft version weighted by all occlusion: fist 640x480 2.93 -> 3.33 mm).
        Not while a prior acts (``prior_gate``): its V2 is the hidden phalanges' evidence (thesis
        5.6.1; bench_trackprior's cross-cup prior with V2 alone, occluded middle_dp mean at levels 1
        / 2 / 3: 7.4 / 7.9 / 8.6 mm free, 7.5 / 11.2 / 10.4 held). The versions measured on the way
        are in docs/tracking.md
    knuckle_release : leave the knuckles' band (``KNUCKLE_BAND_BELOW`` before the knuckles' line to
        the proximal primitives' start) out of the data-to-model ICP while an object hides most of
        the fingers and the palm is seen (ours; ``KNUCKLE_RELEASE_HIDDEN``,
        ``KNUCKLE_RELEASE_PALM_SEEN``). The skin there moves with the fingers, and neither the rigid
        palm template nor a primitive describes it; while the fingers' own data hold the hand
        along its length that does not matter, but with their data ending at an occluder the band
        drags the palm along the fingers (occlusion level 4: palm 1.6-1.9 mm off against 0.6-0.7
        without the band). Gated, because a hand gripping an object can show the camera little
        but its knuckles (the phone: band left out always, 9.3 mm; the gate never opens there).
        Measured, mean frame error, mm: occlusion level 4 at 320x240, seeds 0 / 1 / 2, 3.06 /
        3.11 / 3.28 -> 2.00 / 2.09 / 1.97; level 3 1.59 -> 1.49; at 640x480 level 4, seeds 0 / 1 /
        2, 3.43 / 3.49 / 3.19 -> 1.59 / 1.53 / 1.56; the fist, levels 0-2, the cup, phone and
        camera samples unchanged (the gate stays shut there). docs/tracking.md
    passes : 1, or 2 for a second pass back over the frames (ours; offline tracking can look
        ahead). The first pass predicts every frame from the two before (``velocity``); the second
        goes from the last frame back to the first, and its prediction of a frame is the middle
        (``core.handsampling.halfway_poses``: along the hand tree, the palm as a whole) of its own
        estimate of the frame after and the first pass's estimate of the frame before; the ICP
        and the levels then run as usual. Extrapolating the last step carries its noise on
        amplified and lags a closing hand; the middle of the two neighbours does neither. The
        result is the second pass's. Measured, 320x240, mean frame error,
        mm (docs/tracking.md): fist seeds 0 / 1 / 2 2.53 / 2.49 / 2.54 -> 2.17 / 2.08 / 2.15,
        occlusion level 0 1.00 -> 0.95, cup / phone / camera 7.56 / 3.64 / 5.66 -> 7.36 / 3.57 /
        5.65; but occlusion level 4 (seeds 0-2) 3.06 / 3.11 / 3.28 -> 3.30 / 3.43 / 3.54: the
        second pass starts where the first ended, and a palm that slid along its hidden fingers
        stays slid. Measured again 2026-12-24 with the knuckles' release (``knuckle_release``),
        that slide gone: the second pass gains on all ten sequences (level 4 2.00 / 2.09 / 1.97 ->
        1.77 / 1.88 / 1.74), and with ``backward_levels`` 7 it keeps that gain in about 1.5 times
        one pass's time (all 15 levels: twice). 1 stays the default: on the benchmark's run of that
        day (a slow phase of the machine) two passes took 0.62 s a frame at 320x240 against one
        pass's 0.40, over the issue's 0.5 s; with the faster level of 2026-12-25 0.43 s against
        0.33, within it by less than the machine's speed drifts in a day
    backward_levels : how many levels the second pass runs a frame (at most ``levels``): the last
        ones of the schedule (the kernels start at ``shrink`` ** (levels - backward_levels) of the first
        level's ranges; ours). Its prediction, the middle of two estimates, is nearer than the
        first pass's extrapolation. Measured, 320x240, mean frame error, mm (ten sequences,
        docs/tracking.md "A shorter second pass"): all 15: fist 2.17 / 2.08 / 2.15, level 4 1.77 /
        1.88 / 1.74, cup / phone / camera 7.36 / 3.57 / 5.65; the last 7: 2.21 / 2.14 / 2.21, 1.76 /
        1.89 / 1.75, 7.49 / 3.59 / 5.68; the last 4: 2.29 / 2.22 / 2.27, 1.77 / 1.92 / 1.76, 7.61 /
        3.63 / 5.72
    smooth_frames : the standard deviation, in frames, of a Gaussian smoothing of the output over
        time (ours; 0: none). Each segment's pose becomes the weighted mean of its poses on the
        frames around it (``core.transforms.smooth_poses``: origins averaged, rotations by their
        quaternions), once every frame is tracked; the tracking itself, and so its prediction
        from the last two frames, runs on the poses as estimated. Offline tracking can look at
        the frames after a frame as well; what a frame's sampling leaves (the best of a finite set of samples, on a likelihood
        that moves little for a millimetre) differs from frame to frame, the motion does not.
        One frame (33 ms at 30 fps) takes out that jitter and keeps a fist's closing, which
        takes 33 frames. Measured on the tracks of the default settings, mean / median frame
        error, mm (docs/tracking.md, "The output smoothed over time"): fist 640x480 2.34 / 2.02
        -> 2.20 / 1.92, 320x240 2.45 / 1.93 -> 2.29 / 1.87, occlusion levels 0-4 at 320x240
        1.00 / 1.03 / 1.77 / 1.49 / 2.00 -> 0.95 / 0.97 / 1.71 / 1.44 / 1.93, cup / phone /
        camera 7.44 / 3.90 / 4.90 -> 7.40 / 3.85 / 4.87; 1.5 frames gained a little more on
        the means and lost some medians
    blas_threads : OpenBLAS threads while ``track_recording`` runs (``core.threads``; None: as the
        caller has them). The tracker's matrix products are small (16 x 64 samples), and on this
        2-core machine OpenBLAS's second thread mostly spins: 40 fist frames at 320x240, whole
        process (farm-bench, three paired runs, medians), this setting against None: 0.98 of the
        wall time and 0.53 of the CPU time (33.2 s CPU, 13.4 s of it system, with two threads).
        The other core stays free (Blender's interface, a second job); the errors are the same
    seed : the random generator's seed (results are reproducible)
    """

    samples: int = 64
    levels: int = 15
    keep: int = 5
    shrink: float = 0.75
    sigma_obs: float = 0.004
    sigma_prox: float = 0.005
    sigma_angle: float = float(np.radians(10.0))
    self_occlusion: float = 0.010
    thickness_scale: float = 1.0
    broadness_scale: float | None = None
    fit_broadness: bool = False
    tapered: bool = True
    range_scale: float = 1.0
    palm_range_scale: float = 0.5
    stride: int = 1
    velocity: float = 0.75
    prediction: str = "chain"
    icp: bool = True
    icp_data: bool = True
    icp_overhang: bool = False
    palm_template: bool = True
    data_icp_margin: float | None = 0.01
    icp_distance: float = 0.02
    region_margin: float = 0.04
    max_distance: float | None = 0.01
    motion_sigma: tuple = (0.01, float(np.radians(20.0)))
    skin_theta: float = 0.15
    prior_weight: float = 1.0
    prior_min_sigma: float = 0.015
    prior_samples: int = 128
    prior_gate: float = 0.02
    contact_terms: bool = True
    coverage_weight: float = 2.0
    coverage_radius: float = 0.02
    hold: bool = True
    knuckle_release: bool = True
    passes: int = 1
    backward_levels: int = 7
    smooth_frames: float = 1.0
    blas_threads: int | None = 1
    seed: int = 0

    def __post_init__(self):
        for name in ("samples", "prior_samples", "levels", "keep", "stride"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise InvalidInputError(f"tracker setting {name} must be a whole number >= 1, not {value!r}")
        if self.passes not in (1, 2) or isinstance(self.passes, bool):
            raise InvalidInputError(f"tracker setting passes must be 1 or 2 (a second pass back over the "
                                    f"frames), not {self.passes!r}")
        if (isinstance(self.backward_levels, bool) or not isinstance(self.backward_levels, (int, np.integer))
                or self.backward_levels < 1):
            raise InvalidInputError(f"tracker setting backward_levels must be a whole number >= 1, "
                                    f"not {self.backward_levels!r}")
        check_thread_count(self.blas_threads, "tracker setting blas_threads")
        for name in ("samples", "prior_samples"):
            if self.keep > getattr(self, name):
                raise InvalidInputError(f"tracker setting keep ({self.keep}) cannot exceed {name} "
                                        f"({getattr(self, name)})")
        if not 0.0 < self.skin_theta < 1.0:
            raise InvalidInputError(f"tracker setting skin_theta must lie between 0 and 1, not {self.skin_theta!r}")
        for name in ("shrink", "sigma_obs", "sigma_prox", "sigma_angle", "self_occlusion",
                     "thickness_scale", "range_scale", "palm_range_scale", "icp_distance", "region_margin", "prior_weight",
                     "prior_min_sigma", "prior_gate", "coverage_radius"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and np.isfinite(value) and value > 0):
                raise InvalidInputError(f"tracker setting {name} must be a positive number, not {value!r}")
        if self.broadness_scale is not None and not (
                isinstance(self.broadness_scale, (int, float, np.floating)) and not isinstance(self.broadness_scale, bool)
                and np.isfinite(self.broadness_scale) and self.broadness_scale > 0):
            raise InvalidInputError(f"tracker setting broadness_scale must be a positive number or None (the "
                                    f"default ratio, or fit_broadness), not {self.broadness_scale!r}")
        if (isinstance(self.smooth_frames, bool) or not isinstance(self.smooth_frames, (int, float, np.integer, np.floating))
                or not np.isfinite(self.smooth_frames) or self.smooth_frames < 0):
            raise InvalidInputError(f"tracker setting smooth_frames must be a number of frames >= 0 (0: no "
                                    f"smoothing of the output), not {self.smooth_frames!r}")
        if not (isinstance(self.coverage_weight, (int, float, np.floating)) and np.isfinite(self.coverage_weight)
                and self.coverage_weight >= 0):
            raise InvalidInputError(f"tracker setting coverage_weight must be a number >= 0, not {self.coverage_weight!r}")
        for name in ("hold", "contact_terms", "knuckle_release", "fit_broadness", "icp_overhang"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InvalidInputError(f"tracker setting {name} must be True or False, not {getattr(self, name)!r}")
        if not 0.0 <= self.velocity <= 1.0:
            raise InvalidInputError(f"tracker setting velocity must lie in 0..1, not {self.velocity!r}")
        if self.data_icp_margin is not None and not (np.isfinite(self.data_icp_margin)
                                                     and self.data_icp_margin >= 0):
            raise InvalidInputError(f"tracker setting data_icp_margin must be >= 0 metres or None, "
                                    f"not {self.data_icp_margin!r}")
        if self.prediction not in ("chain", "segment"):
            raise InvalidInputError(f"tracker setting prediction must be \"chain\" or \"segment\", "
                                    f"not {self.prediction!r}")


@dataclass
class HandTrackResult:
    """What tracking returns (frames tracked so far, in order).

    anatomy : the hand's anatomy fitted at initialisation
    frames : [int] recording frame indices; timestamps_ns : [int]
    segments : [(16, 4, 4)] segment-to-camera poses; occluded : [(16,)] occluded fractions
    seconds : [float] tracking time per frame
    prior_used : [bool] per frame, whether a hand pose prior acted on it (empty without one)
    broadness : the primitives' side-to-side radius / the anatomy's front-to-back one that the
        tracker used (``HandTrackSettings.fit_broadness``), or None for the default ratio
    """

    anatomy: Anatomy | None = None
    frames: list = field(default_factory=list)
    timestamps_ns: list = field(default_factory=list)
    segments: list = field(default_factory=list)
    occluded: list = field(default_factory=list)
    seconds: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    prior_used: list = field(default_factory=list)
    broadness: float | None = None

    def __len__(self) -> int:
        return len(self.frames)

    def segment_array(self) -> np.ndarray:
        """(F, 16, 4, 4) segment poses, camera frame."""
        return np.array(self.segments).reshape(-1, N_SEGMENTS, 4, 4)

    def keypoints(self) -> np.ndarray:
        """(F, 21, 3) keypoints, metres: segment origins and each fingertip at its phalanx's end."""
        return keypoints_from_segments(self.anatomy, self.segment_array())

    def angles(self) -> np.ndarray:
        """(F, 15, 3) joint angles (flex, abd, twist), radians, from the relative segment orientations."""
        return inverse_kinematics(self.anatomy, self.segment_array()).angles

    def gaps(self) -> np.ndarray:
        """(F, 15) metres, each segment's gap from its parent's attachment point."""
        from .handmetrics import adjacency_gaps
        return adjacency_gaps(self.anatomy, self.segment_array())


# ---------------------------------------------------------------------------
# initialisation

def read_init_keypoints(path) -> np.ndarray:
    """(21, 3) metres, camera frame, from a JSON file: a list of 21 [x, y, z], or
    {"keypoints": [...]}, in hand-model.md order."""
    from .cli_common import read_json

    data = read_json(str(path))
    if isinstance(data, dict):
        if "keypoints" not in data:
            raise InvalidInputError(f"{path}: expected a list of 21 [x, y, z] or an object with "
                                    f"\"keypoints\", found keys {sorted(data)[:6]}")
        data = data["keypoints"]
    try:
        keypoints = np.array(data, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{path}: the keypoints must be numbers, 21 rows of [x, y, z] in metres") from None
    if keypoints.shape != (21, 3):
        raise InvalidInputError(f"{path}: found keypoints of shape {keypoints.shape}; expected 21 rows of "
                                f"[x, y, z] in metres, camera frame, in the order of hand-model.md "
                                f"(wrist, thumb_cmc, ..., little_tip)")
    if not np.all(np.isfinite(keypoints)):
        raise InvalidInputError(f"{path}: the keypoints contain NaN or infinite values")
    return keypoints


def initial_state(keypoints: np.ndarray, side: str, source: str = "keypoints"):
    """(Anatomy, (16, 4, 4) segment poses) fitted to the first frame's 21 keypoints (thesis 4.2.2)."""
    from .fitting import fit_anatomy

    fit = fit_anatomy(keypoints, side=side, source=source)
    return fit.anatomy, forward_kinematics(fit.anatomy, fit.pose)


def motion_log_prior(samples: np.ndarray, predicted: np.ndarray, sigma: tuple) -> np.ndarray:
    """(16, N) log of the dynamic prior: -1/2 ((|dt| / sigma_t)^2 + (angle / sigma_r)^2).

    samples : (16, N, 4, 4); predicted : (16, 4, 4); sigma : (metres, radians)
    """
    dt = np.linalg.norm(samples[..., :3, 3] - predicted[:, None, :3, 3], axis=-1)
    cos = (np.einsum("sji,snji->sn", predicted[:, :3, :3], samples[..., :3, :3]) - 1.0) / 2.0
    angle = np.arccos(np.clip(cos, -1.0, 1.0))
    return -0.5 * ((dt / sigma[0]) ** 2 + (angle / sigma[1]) ** 2)


def palm_plate(anatomy: Anatomy, spacing: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """The palm as a plate for the global ICP: points (P, 3) and outward normals (P, 3) in the
    palm frame, on a ``spacing`` grid over the convex hull of wrist, trapezium and the four MCPs
    (hand-model.md), at +-thickness/2 along the palm's normal (+Z palmar, -Z dorsal)."""
    from scipy.spatial import Delaunay

    # the outline: half a finger's breadth beyond the index and little MCPs, the trapezium, and
    # at the wrist 0.73 of that hand breadth (wrist breadth / hand breadth of Greiner 1991's
    # survey, 63 / 86 mm), centred on the wrist keypoint
    kp = anatomy.rest_keypoints[:, :2]
    side = 0.5 * float(anatomy.thickness[[4, 13]].max())
    outward = np.sign(kp[5, 0] - kp[17, 0])              # from the little toward the index side
    index = kp[5] + [outward * side, 0.0]
    little = kp[17] - [outward * side, 0.0]
    half_wrist = 0.5 * 0.73 * abs(index[0] - little[0])
    corners = np.array([kp[0] + [outward * half_wrist, 0.0], kp[1], index, kp[9], kp[13], little,
                        kp[0] - [outward * half_wrist, 0.0]])
    low, high = corners.min(axis=0), corners.max(axis=0)
    gx, gy = np.meshgrid(np.arange(low[0], high[0] + spacing, spacing),
                         np.arange(low[1], high[1] + spacing, spacing))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    grid = grid[Delaunay(corners).find_simplex(grid) >= 0]
    half = 0.5 * float(anatomy.thickness[0])
    points = np.concatenate([np.c_[grid, np.full(len(grid), half)], np.c_[grid, np.full(len(grid), -half)]])
    normals = np.zeros_like(points)
    normals[: len(grid), 2], normals[len(grid):, 2] = 1.0, -1.0
    return points, normals


def palm_template(plate: tuple[np.ndarray, np.ndarray], skin_points: np.ndarray, palm_pose: np.ndarray,
                  thickness: float, least: int = 100, tolerance: float = 0.1
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """The palm's surface for the global ICP, taken from the data at a known pose.

    The camera-facing side of the plate (``palm_plate``) is replaced by the skin points seen
    over the plate's outline (within one palm thickness of its mid-plane), expressed in the palm
    frame: the palm as this camera saw it at the first frame, whose pose the initial keypoints
    give (thesis 4.2.2), the way an in-hand scan (thesis 3.4) models an object. The far side
    keeps the plate, for a hand that turns over, and so do the parts of the near side where no
    skin was seen (hidden by an object).

    The template keeps the initial pose's error along the palm's normal (the skin is where the
    data is, the frame where the keypoints put it): a start 4 mm off in depth stayed 4.9 mm off.
    So the template is refused when the skin over the palm lies, in the median, more than
    ``tolerance`` * thickness off the plate's face (the default fist at its true pose: 1.0 mm
    of a 30 mm palm; the same start 4 mm deeper: 5.0 mm) and the plate is kept.

    plate : (points (P, 3), outward normals (P, 3)) in the palm frame (``palm_plate``)
    skin_points : (Q, 3) camera-frame skin points of the frame; palm_pose : (4, 4) palm -> camera
    thickness : metres, the palm's thickness; least : fewer points over the palm than this
        (a palm hidden by an object, turned away) and there is no template
    Returns (points, normals) like ``plate``, or None.
    """
    from scipy.spatial import Delaunay, cKDTree

    points, normals = plate
    P = (np.asarray(skin_points, dtype=float) - palm_pose[:3, 3]) @ palm_pose[:3, :3]
    outline = Delaunay(points[:, :2])
    over = (outline.find_simplex(P[:, :2]) >= 0) & (np.abs(P[:, 2]) <= thickness)
    camera = -palm_pose[:3, :3].T @ palm_pose[:3, 3]           # the camera centre, palm frame
    side = 1.0 if camera[2] >= 0 else -1.0
    seen = P[over & (P[:, 2] * side > 0)]
    if len(seen) < least:
        return None
    face = np.abs(points[points[:, 2] * side > 0, 2]).mean()
    if abs(np.median(np.abs(seen[:, 2])) - face) > tolerance * thickness:
        return None
    # the plate stays where the palm was not seen (the far side; holes in the near one, e.g.
    # behind an object): the nearest seen point more than a plate spacing away in the plane
    spacing = float(np.min(np.diff(np.unique(np.round(points[:, 0], 9))))) if len(points) > 1 else 0.0
    gap, _ = cKDTree(seen[:, :2]).query(points[:, :2])
    keep = (points[:, 2] * side < 0) | (gap > spacing)
    seen_normals = np.zeros_like(seen)
    seen_normals[:, 2] = side
    return np.concatenate([seen, points[keep]]), np.concatenate([seen_normals, normals[keep]])


# ---------------------------------------------------------------------------
# the tracker

def _relative_to_parents(segments: np.ndarray) -> np.ndarray:
    """(15, 4, 4): every segment but the palm in its parent's frame, of (16, 4, 4) poses."""
    from .transforms import invert_transform

    return invert_transform(segments[SEGMENT_PARENT[1:]]) @ segments[1:]


def _down_the_tree(palm: np.ndarray, relative: np.ndarray) -> np.ndarray:
    """(16, 4, 4) poses from the palm's (4, 4) and the others' in their parents' frames (15, 4, 4)."""
    out = np.empty((N_SEGMENTS, 4, 4))
    out[0] = palm
    for i in range(1, N_SEGMENTS):          # parents come first in SEGMENT_NAMES order
        out[i] = out[SEGMENT_PARENT[i]] @ relative[i - 1]
    return out


class HandTracker:
    """Track one hand frame by frame (see the module docstring).

    anatomy : the tracked hand; initial_segments : (16, 4, 4) segment-to-camera poses
    K : (3, 3) intrinsics; image_shape : (H, W)
    prior : None, or a ``core.prior.HandPrior`` for this hand (``retargeted(anatomy)``) on the
        tracked object (warped to it if it was learned on another); ``step`` then needs the
        object's pose
    """

    def __init__(self, anatomy: Anatomy, initial_segments: np.ndarray, K: np.ndarray,
                 image_shape: tuple[int, int], settings: HandTrackSettings | None = None, prior=None):
        from .handsampling import default_ranges

        self.settings = settings or HandTrackSettings()
        self.anatomy = anatomy
        self.K = np.asarray(K, dtype=float)
        self.image_shape = tuple(image_shape)
        poses = np.asarray(initial_segments, dtype=float)
        if poses.shape != (N_SEGMENTS, 4, 4) or not np.all(np.isfinite(poses)):
            raise InvalidInputError(f"initial segment poses must be finite (16, 4, 4), not {poses.shape}")
        #: the primitives' side-to-side radius / the anatomy's front-to-back one (None: the
        #: default ratio); ``fit_broadness`` sets it on the first frame
        self.broadness = self.settings.broadness_scale
        self._fit_pending = self.settings.fit_broadness and self.settings.broadness_scale is None
        self._build_shapes(self.broadness)
        self.ranges = [r.scaled(self.settings.range_scale) for r in default_ranges(anatomy)]
        # the palm has no observation (4.3.1): its proposal stays close to the ICP's prediction
        self.ranges[0] = self.ranges[0].scaled(self.settings.palm_range_scale)
        self.rng = np.random.default_rng(self.settings.seed)
        self.current = poses.copy()     # the estimate of the last frame
        self.previous = None            # the frame before (for the velocity)
        self.palm_plate = palm_plate(anatomy)   # the palm's surface for the ICP (no observation)
        # x / z and y / z of every pixel's ray (pinhole, pixel centres at integer coordinates)
        rows, cols = np.mgrid[0:self.image_shape[0], 0:self.image_shape[1]].astype(float)
        self.ray_x = (cols - self.K[0, 2]) / self.K[0, 0]
        self.ray_y = (rows - self.K[1, 2]) / self.K[1, 1]
        self.last_data = None           # the last frame's hand skin points (data-to-data ICP)
        self.first = True
        self.fingers_behind_object = 0.0   # the last frame's (``knuckle_release``)
        # the kernels while tracking (``prior_min_sigma``): a ground-truth prior's floor is narrower
        self.prior = prior.widened(self.settings.prior_min_sigma) if prior is not None else None
        self.prior_used = []            # per step: whether the prior acted (the gate)
        self._prior_mesh = None         # KD-tree of the prior's object surface points (the gate)
        if prior is not None and len(prior.mesh_vertices) >= 4:
            from scipy.spatial import cKDTree

            from .prior import contact_candidates

            self._prior_mesh = cKDTree(contact_candidates(prior.mesh_vertices, prior.mesh_faces))
        self.warnings = []              # for the result: what the tracker had to leave out
        self._surface = None            # the prior's closed mesh for V4 (``contact_terms``)
        self._contact_settings = None   # the prior terms' settings: V3 on the distal phalanges (eq. 5.7)
        if prior is not None:
            from .grasp import DISTAL_NAMES, GraspSettings

            self._contact_settings = GraspSettings(contact_segments=DISTAL_NAMES if self.settings.contact_terms else ())
        if prior is not None and self.settings.contact_terms:
            from .graspmetrics import ObjectSurface

            try:
                self._surface = ObjectSurface(prior.mesh_vertices, prior.mesh_faces, what="the prior's object mesh")
            except InvalidInputError as exc:
                self.warnings.append(f"{exc}; tracking goes on without the intersection term V4")

    def _build_shapes(self, broadness: float | None) -> None:
        """The primitives for the observation and for the data-to-model term at ``broadness``."""
        from .handpatches import tracker_shapes

        s = self.settings
        self.shapes = tracker_shapes(self.anatomy, s.thickness_scale, broadness, tapered=s.tapered)
        # the data-to-model term measures the knuckles' skin against the proximal phalanges from
        # their joints on (the observation's primitives start in the palm's flesh, PROXIMAL_START,
        # and their caps there would pull a phalanx toward the palm to meet that skin)
        self.coverage_shapes = tracker_shapes(self.anatomy, s.thickness_scale, broadness, proximal_start={},
                                              tapered=s.tapered)

    def fit_broadness(self, observation, segments: np.ndarray) -> float | None:
        """Choose the primitives' broadness from one frame's data (``HandTrackSettings.fit_broadness``)
        with the hand at ``segments`` (16, 4, 4) (the initial pose). The phalanges seen at least
        ``BROADNESS_SEEN`` unoccluded there are scored (eq. 4.3 plus the data-to-model term, their
        sum) with the primitives at each factor of ``BROADNESS_CHOICES``; the vertex of the
        least-squares parabola through the scores is the choice. Sets the shapes and
        ``broadness`` and returns it; None, the shapes unchanged, when fewer than
        ``BROADNESS_MIN_SEEN`` phalanges are seen or the scores have no one smooth optimum
        inside the choices."""
        from .observation import segment_log_likelihood, unoccluded_fraction

        s = self.settings
        poses = np.asarray(segments, dtype=float)
        seen = unoccluded_fraction(self._scores(observation, PHALANGES, poses[PHALANGES])) >= BROADNESS_SEEN
        if int(seen.sum()) < BROADNESS_MIN_SEEN:
            return None
        points = self._hand_data(observation, poses[0])
        kept = self.shapes, self.coverage_shapes
        score = np.empty(len(BROADNESS_CHOICES))
        for k, broadness in enumerate(BROADNESS_CHOICES):
            self._build_shapes(float(broadness))
            scores = self._scores(observation, PHALANGES, poses[PHALANGES])
            log_phi = segment_log_likelihood(scores.dhat, scores.counted, unoccluded_fraction(scores), s.sigma_obs)
            if s.coverage_weight > 0:
                owner = self._owners(points, poses, observation)
                log_phi = log_phi + s.coverage_weight * self._coverage(points, owner, poses[:, None])[PHALANGES, 0]
            score[k] = float(log_phi[seen].sum())
        self.shapes, self.coverage_shapes = kept
        # one smooth optimum or none: a least-squares parabola through all the scores, used only
        # when it opens downward, peaks inside the choices and follows them (residual at most
        # BROADNESS_MAX_RESIDUAL of their range; a hand half hidden by an object can give
        # scores that jump from one choice to the next)
        curve = np.polyfit(BROADNESS_CHOICES, score, 2)
        residual = float(np.std(np.polyval(curve, BROADNESS_CHOICES) - score))
        if curve[0] >= 0 or residual > BROADNESS_MAX_RESIDUAL * float(np.ptp(score)):
            return None
        broadness = -curve[1] / (2.0 * curve[0])
        if not BROADNESS_CHOICES[0] <= broadness <= BROADNESS_CHOICES[-1]:
            return None
        self.broadness = round(broadness, 3)
        self._build_shapes(self.broadness)
        return self.broadness

    def resume(self, previous: np.ndarray, current: np.ndarray, depth: np.ndarray | None = None,
               skin: np.ndarray | None = None) -> None:
        """Go on from given poses of the last two frames (e.g. corrected ones, or a benchmark's
        ground truth): the next ``step`` predicts from them as if the tracker had found them.

        previous, current : (16, 4, 4) segment -> camera poses, metres, of the frames before the
            next one (their difference is the velocity of the prediction)
        depth, skin : (H, W) the last frame's depth (metres) and skin mask, for the next frame's
            data-to-data ICP; without them that step of the prediction is left out once
        The palm template (``palm_template``) stays the one of the tracker's first frame. A
        tracker that has not stepped yet makes it here, from ``depth`` and ``skin`` at
        ``current`` (the frame those poses belong to); without them its next step makes it from
        its own frame at ``current`` and predicts no motion.
        """
        poses = []
        for name, value in (("previous", previous), ("current", current)):
            value = np.asarray(value, dtype=float)
            if value.shape != (N_SEGMENTS, 4, 4):
                raise InvalidInputError(f"the {name} segment poses to resume from must be (16, 4, 4), not {value.shape}")
            if not np.all(np.isfinite(value)):
                raise InvalidInputError(f"the {name} segment poses to resume from hold NaN or infinite values")
            poses.append(value.copy())
        last_data = None
        if depth is not None and skin is not None:
            depth = np.asarray(depth, dtype=float)
            if depth.shape != self.image_shape or np.shape(skin) != self.image_shape:
                raise InvalidInputError(f"depth and skin to resume from must be {self.image_shape}, not "
                                        f"{depth.shape} and {np.shape(skin)}")
            observation = self.observe(depth, self._region(depth, skin, poses[1]))
            last_data = self._hand_data(observation, poses[1][0])
        # nothing changes until every input is accepted
        self.previous, self.current = poses
        self.last_data = last_data
        if self.first:
            if last_data is None:
                self.previous = None    # the first step makes the template and keeps ``current``
            else:
                if self._fit_pending:   # the primitives first: the template's pose is theirs
                    self._fit_pending = False
                    self.fit_broadness(observation, poses[1])
                self._make_template(last_data)
                self.first = False

    # -- dynamics ------------------------------------------------------------
    def predict(self, observation, beyond: np.ndarray | None = None) -> np.ndarray:
        """(16, 4, 4) prediction for the new frame: constant velocity, then global ICP.

        beyond : None, or (16, 4, 4) an earlier pass's estimate of the frame on the other side of
            the new one (``HandTrackSettings.passes``): the prediction is then the middle of it
            and the last estimate instead of the velocity's, before the ICP
        """
        from .handsampling import apply_global_motion, halfway_poses, predict_constant_velocity

        s = self.settings
        data = self._hand_data(observation, self.current[0])
        last, self.last_data = self.last_data, data
        if self.first:
            self._make_template(data)
            return self.current.copy()
        if beyond is not None:
            beyond = np.asarray(beyond, dtype=float)
            if beyond.shape != (N_SEGMENTS, 4, 4) or not np.all(np.isfinite(beyond)):
                raise InvalidInputError(f"the poses of the frame beyond must be finite (16, 4, 4), not {beyond.shape}")
            predicted = self._halfway_chain(beyond) if s.prediction == "chain" else halfway_poses(self.current, beyond)
        elif self.previous is None:
            predicted = self.current.copy()
        elif s.prediction == "chain":
            predicted = self._predict_chain()
        else:
            predicted = predict_constant_velocity(self.previous, self.current, s.velocity)
        if s.icp:
            if s.icp_data and last is not None:
                motion = self._data_motion(last, data)
                if motion is not None:
                    predicted = apply_global_motion(motion, predicted)
            motion = self._global_motion(predicted, observation)
            if motion is not None:
                predicted = apply_global_motion(motion, predicted)
        return predicted

    def _make_template(self, data: np.ndarray) -> None:
        """The palm's ICP surface from the hand's skin points ``data`` (P, 3) of the frame whose
        pose is ``current`` (``palm_template``; the plate stays where it is refused)."""
        if self.settings.icp and self.settings.palm_template:
            template = palm_template(self.palm_plate, self._off_the_fingers(data, self.current),
                                     self.current[0], float(self.anatomy.thickness[0]))
            if template is not None:
                self.palm_plate = template

    def _predict_chain(self) -> np.ndarray:
        """(16, 4, 4): the palm where it was (its motion comes from the ICP), every other
        segment's pose in its parent's frame carried on at ``velocity`` (damped constant
        velocity of the joint motion) and composed down the tree."""
        from .handsampling import predict_constant_velocity

        relative = predict_constant_velocity(_relative_to_parents(self.previous), _relative_to_parents(self.current),
                                             self.settings.velocity)
        return _down_the_tree(self.current[0], relative)

    def _halfway_chain(self, beyond: np.ndarray) -> np.ndarray:
        """(16, 4, 4): the middle of the last estimate and ``beyond`` (16, 4, 4) along the hand
        tree: the palm halfway between the two palms, every other segment at the halfway pose
        in its parent's frame (so that the middle of two bent fingers is bent, not cut short)."""
        from .handsampling import halfway_poses

        relative = halfway_poses(_relative_to_parents(self.current), _relative_to_parents(beyond))
        return _down_the_tree(halfway_poses(self.current[:1], beyond[:1])[0], relative)

    #: the first level of every frame's schedule (``level_scale``): 0, or the second pass's start
    first_level = 0

    def backward_tracker(self, depth: np.ndarray, skin: np.ndarray) -> "HandTracker":
        """A tracker for the second pass (``HandTrackSettings.passes``): it goes back over the
        frames from this one's last estimate, whose frame's ``depth`` (H, W) metres and ``skin``
        (H, W) bool these are, with this tracker's hand, settings, prior and palm template (made
        on the first frame, where the pose is best known). What depends only on those (the
        primitives, the proposal ranges, the pixel rays, the prior's mesh and surface) is shared,
        not built again; the sampling starts afresh from the settings' seed."""
        import copy

        back = copy.copy(self)
        back.rng = np.random.default_rng(self.settings.seed)
        back.prior_used, back.warnings = [], []
        # the middle of two neighbours is a nearer prediction than the velocity's: the second
        # pass samples only the finer end of the levels' schedule (``backward_levels``)
        back.first_level = max(0, self.settings.levels - self.settings.backward_levels)
        back.resume(self.current, self.current, depth, skin)
        return back

    @staticmethod
    def _hand_data(observation, palm_pose: np.ndarray) -> np.ndarray:
        """(P, 3) camera-frame skin points on the fingers' side of the wrist (the forearm would
        drag the hand along it), at most about ``MAX_HAND_POINTS``: above that, those of every
        k-th pixel row and column (the fits need no more).

        The grid thins the image alike in both directions, and it is the same grid in every
        frame. Taking every n-th point of the row-major list instead (as before 2026-12-24)
        keeps every row and thins only along it, and two frames' lists start their strides at
        different columns: at 640x480 the data-to-data step between two frames of a still hand
        erred by up to 1.5 mm across it (docs/tracking.md, "The ICP's data at 640x480")."""
        rows, cols = np.nonzero(observation.skin)
        data = np.asarray(observation.points[rows, cols], dtype=float)
        front = (data - palm_pose[:3, 3]) @ palm_pose[:3, 1] >= 0.0
        data, rows, cols = data[front], rows[front], cols[front]
        if len(data) > MAX_HAND_POINTS:
            k = int(np.ceil(np.sqrt(len(data) / MAX_HAND_POINTS)))
            data = data[(rows % k == 0) & (cols % k == 0)]
        return data

    def _data_motion(self, old: np.ndarray, new: np.ndarray):
        """(4, 4) camera-frame motion taking the last frame's skin points ``old`` (P, 3) onto
        this frame's ``new`` (Q, 3) by point-to-point ICP, or None with too little data.

        Only the palm's points take part (between the wrist and ``data_icp_margin`` beyond the
        knuckles, in the last estimate's palm frame): the global motion is the palm's, and the
        fingers' points move with the articulation, not rigidly. With all the hand's points a
        closing fist's fingers, their points sweeping toward the palm, dragged the rigid fit
        (and the hand) toward the wrist by up to 15 mm."""
        margin = self.settings.data_icp_margin
        if margin is not None:
            palm = self.current[0]
            top = float(np.min(self.anatomy.rest_keypoints[ATTACHMENT_KEYPOINTS[1:], 1])) + margin

            def palm_region(points):
                y = (points - palm[:3, 3]) @ palm[:3, 1]
                return points[(y >= 0.0) & (y <= top)]

            old, new = palm_region(old), palm_region(new)
        return self._icp(old, new, iterations=20)

    def _icp(self, source: np.ndarray, target: np.ndarray, iterations: int, left_out=None, overhang=None):
        """(4, 4) rigid motion of ``source`` (P, 3) onto ``target`` (Q, 3): point-to-point ICP
        (scipy's KD-tree on the target, Kabsch), pairs within ``icp_distance`` for 5 iterations,
        then half of it; None when either side or the pairs number under 30.

        left_out : None, or ((P,) bool, (Q,) bool): a pair with a flagged point on either side
            does not pull (its weight is 0), but its points stay in the search, so that a point
            does not pair with a farther one instead
        overhang : None, or the frame's observation: the target is the hand's model and the
            source its data. Each iteration also pairs every model point that, moved where the
            motion so far puts the model against the data, projects off the skin
            (``observation.skin``) and is not hidden by the data (4.3.2) with its nearest source
            point within ``OVERHANG_DISTANCE``: model to data, so a model that spills over the
            silhouette is pulled back
        """
        from scipy.spatial import cKDTree

        from .transforms import rigid_fit

        if len(source) < 30 or len(target) < 30:
            return None
        tree = cKDTree(target)
        total = np.eye(4)
        for iteration in range(iterations):
            moved = source @ total[:3, :3].T + total[:3, 3]
            limit = self.settings.icp_distance if iteration < 5 else 0.5 * self.settings.icp_distance
            distance, index = tree.query(moved, distance_upper_bound=limit)
            close = np.isfinite(distance)
            if close.sum() < 30:
                return None
            weights = None
            if left_out is not None:
                weights = np.where(left_out[0][close] | left_out[1][index[close]], 0.0, 1.0)
                if weights.sum() < 30:
                    return None
            paired_source, paired_target = moved[close], target[index[close]]
            if overhang is not None:
                extra = self._overhang_pairs(moved, target, total, overhang)
                if extra is not None:
                    paired_source = np.concatenate([paired_source, extra[0]])
                    paired_target = np.concatenate([paired_target, extra[1]])
                    if weights is not None:
                        weights = np.concatenate([weights, np.ones(len(extra[0]))])
            step = rigid_fit(paired_source, paired_target, weights)
            total = step @ total
            if np.linalg.norm(step[:3, 3]) < 1e-5 and iteration >= 5:
                break
        return total

    def _overhang_pairs(self, moved: np.ndarray, model: np.ndarray, total: np.ndarray, observation):
        """The model-to-data pairs of ``_icp``'s ``overhang``: (source points (n, 3), model points
        (n, 3)), or None. ``moved`` (P, 3) are the data moved by ``total`` (4, 4) onto the fixed
        ``model`` (R, 3); the model's place in the image is therefore ``total``'s inverse."""
        from scipy.spatial import cKDTree

        from .recording import CameraCalibration
        from .transforms import invert_transform

        back = invert_transform(total)
        placed = model @ back[:3, :3].T + back[:3, 3]
        height, width = self.image_shape
        u, v = np.round(CameraCalibration(self.K, width, height).project(placed)).T
        inside = (placed[:, 2] > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
        candidate = np.nonzero(inside)[0]
        if len(candidate) == 0:
            return None
        pixel = v[candidate].astype(np.int64) * width + u[candidate].astype(np.int64)
        off = ~observation.skin.ravel()[pixel]
        candidate, pixel = candidate[off], pixel[off]
        if len(candidate) == 0:
            return None
        candidate = candidate[~observation.occluded(pixel, placed[candidate, 2])]
        if len(candidate) == 0:
            return None
        distance, index = cKDTree(moved).query(model[candidate], distance_upper_bound=OVERHANG_DISTANCE)
        near = np.isfinite(distance)
        if not near.any():
            return None
        return moved[index[near]], model[candidate[near]]

    def _global_motion(self, predicted: np.ndarray, observation):
        """(4, 4) rigid correction of the predicted hand, or None when there is too little data.

        ICP (scipy's KD-tree, Kabsch) from the frame's skin points to the hand model's visible
        surface at the prediction: the phalanges' primitives and a palm plate. Matching data to
        model (not model to data) lets every observed part of the hand pull, also where the
        model has slid back from it: the likelihood ignores unexplained data (thesis 4.3.1), so
        nothing else stops a hand drifting along its fingers into the palm's skin. The data are
        moved onto the fixed model (one KD-tree) and the motion inverted: distances, and so the
        pairs, are the same as when moving the model.
        """
        from .transforms import invert_transform

        palm = predicted[0]
        template = self._palm_points(palm)
        phalanges = self._visible_model_points(predicted)
        model = np.concatenate([phalanges, template])
        data = self._hand_data(observation, palm)
        left_out = None
        released = self._released_knuckles(palm, template, data)
        if released is not None:        # pairs with a point in the band do not pull
            left_out = (self._in_knuckle_band(palm, data),
                        np.concatenate([np.zeros(len(phalanges), dtype=bool), released]))
        motion = self._icp(data, model, iterations=15, left_out=left_out,
                           overhang=observation if self.settings.icp_overhang else None)
        if motion is None:
            return None
        total = invert_transform(motion)
        # a large jump of the hand's points is more likely a wrong match than hand motion
        moved = model @ total[:3, :3].T + total[:3, 3]
        if np.max(np.linalg.norm(moved - model, axis=1)) > 2 * self.settings.icp_distance:
            return None
        return total

    def _in_knuckle_band(self, palm_pose: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(P,) bool: which camera-frame ``points`` (P, 3) lie in the knuckles' band of the palm at
        ``palm_pose``: along the hand from ``KNUCKLE_BAND_BELOW`` before the nearest finger's
        knuckle (across the hand) to where its proximal phalanx's primitive starts."""
        from .handpatches import PROXIMAL_START

        local = (points - palm_pose[:3, 3]) @ palm_pose[:3, :3]
        proximal = ROOT_SEGMENTS[1:]                         # index, middle, ring, little
        knuckles = self.anatomy.rest_keypoints[ATTACHMENT_KEYPOINTS[1:], :2]     # the four MCPs
        top = knuckles[:, 1] + np.array([PROXIMAL_START[s] for s in proximal]) * self.anatomy.segment_lengths[proximal]
        finger = np.argmin(np.abs(local[:, :1] - knuckles[None, :, 0]), axis=1)
        return (local[:, 1] > knuckles[finger, 1] - KNUCKLE_BAND_BELOW) & (local[:, 1] < top[finger])

    def _released_knuckles(self, palm_pose: np.ndarray, template: np.ndarray, data: np.ndarray):
        """(T,) bool: the palm template's points (T, 3) in the knuckles' band, when the band
        leaves this frame's data-to-model ICP (``HandTrackSettings.knuckle_release``: an object
        hid most of the fingers at the last frame's prediction and the template outside the band
        is seen in the skin points ``data`` (P, 3)); None when it stays."""
        if not self.settings.knuckle_release or self.fingers_behind_object < KNUCKLE_RELEASE_HIDDEN:
            return None
        in_band = self._in_knuckle_band(palm_pose, template)
        outside = template[~in_band]
        if len(outside) == 0 or len(data) == 0:
            return None
        from scipy.spatial import cKDTree

        distance, _ = cKDTree(data).query(outside, distance_upper_bound=KNUCKLE_SEEN_DISTANCE)
        return in_band if float(np.isfinite(distance).mean()) >= KNUCKLE_RELEASE_PALM_SEEN else None

    def _off_the_fingers(self, points: np.ndarray, segments: np.ndarray, margin_px: int = 1) -> np.ndarray:
        """The camera-frame points (P, 3) that no phalanx of the hand at ``segments`` covers in
        the image (grown by ``margin_px``): a finger or thumb curled over the palm is not the
        palm's surface."""
        from scipy.ndimage import binary_dilation

        from .handpatches import render_full
        from .recording import CameraCalibration

        covered = np.isfinite(render_full(self.shapes, segments, self.K, self.image_shape))
        if margin_px > 0:
            covered = binary_dilation(covered, iterations=margin_px)
        H, W = self.image_shape
        uv = CameraCalibration(self.K, W, H).project(points)
        with np.errstate(invalid="ignore"):
            u, v = np.round(uv).astype(np.int64).T
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        free = inside.copy()
        free[inside] = ~covered[v[inside], u[inside]]
        return points[free]

    def _front_pixels(self, segments: np.ndarray):
        """The phalanges' pixels the camera sees of the hand at ``segments`` (16, 4, 4), nearest
        hit per pixel (a z-buffer of ``render_sparse``): segment (n,) int, flat pixel index (n,)
        in row-major order, camera z (n,) float metres."""
        from .handpatches import render_sparse

        sample, pixel, depth = render_sparse(self.shapes, PHALANGES, segments[PHALANGES], self.K, self.image_shape)
        order = np.lexsort((depth, pixel))
        first = np.ones(len(order), dtype=bool)
        first[1:] = pixel[order][1:] != pixel[order][:-1]
        front = order[first]
        return PHALANGES[sample[front]], pixel[front], depth[front].astype(float)

    def _back_project(self, pixel: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(n, 3) camera-frame points of flat pixel indices (n,) at camera z (n,) metres."""
        v, u = np.divmod(pixel, self.image_shape[1])
        return np.stack([self.ray_x[v, u] * depth, self.ray_y[v, u] * depth, depth], axis=1)

    def _visible_model_points(self, segments: np.ndarray) -> np.ndarray:
        """(P, 3) camera-frame points of the phalanges' primitives seen from the camera."""
        _, pixel, depth = self._front_pixels(segments)
        return self._back_project(pixel, depth)

    def _palm_points(self, palm_pose: np.ndarray) -> np.ndarray:
        """(P, 3) camera-frame points of the palm plate's face toward the camera (for ICP only:
        the palm has no observation model, thesis 4.3.1)."""
        points, normals = self.palm_plate
        R, t = palm_pose[:3, :3], palm_pose[:3, 3]
        world = points @ R.T + t
        facing = np.einsum("ij,ij->i", normals @ R.T, -world) > 0
        return world[facing]

    # -- one frame -------------------------------------------------------------
    def observe(self, depth: np.ndarray, skin: np.ndarray):
        """The frame's observation (``core.observation.DepthObservation``)."""
        from .observation import DepthObservation

        return DepthObservation(depth, skin, self.K, self_occlusion_m=self.settings.self_occlusion,
                                max_distance_m=self.settings.max_distance)

    def step(self, depth: np.ndarray, skin: np.ndarray, object_pose: np.ndarray | None = None,
             beyond: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Track one frame: (16, 4, 4) segment poses, (16,) occluded fraction per segment.

        depth : (H, W) metres, NaN or 0 = no data; skin : (H, W) bool skin pixels
        object_pose : (4, 4) object -> camera, needed with a prior (thesis 5.5: phi carries
            V2 = -log p_prior and, with ``contact_terms``, V3 and V4 of every sample in the
            object's frame)
        beyond : None, or (16, 4, 4) an earlier pass's estimate of the frame on the other side
            (``predict``; the second pass of ``HandTrackSettings.passes``)
        """
        from .handbp import belief_propagation, max_product, stacked_log_compatibilities
        from .handsampling import best_samples, level_scale, sample_segments
        from .observation import object_occluded_fraction, segment_log_likelihood, unoccluded_fraction
        from .transforms import invert_transform

        s = self.settings
        skin = self._region(depth, skin, self.current)
        observation = self.observe(depth, skin)
        if self.first and self._fit_pending:
            self._fit_pending = False
            self.fit_broadness(observation, self.current)
        predicted = self.predict(observation, beyond)

        # alpha: the unoccluded fraction of every phalanx at its predicted pose (thesis 4.3.2)
        segments = PHALANGES
        scores = self._scores(observation, segments, predicted[segments])
        alpha = np.zeros(N_SEGMENTS)
        alpha[segments] = unoccluded_fraction(scores)
        # the share of each phalanx an object hides at its prediction (the hold, ``hold``)
        behind_object = np.zeros(N_SEGMENTS)
        behind_object[segments] = object_occluded_fraction(scores)
        # for the next frame's ICP (``knuckle_release``): how much of the fingers an object hides
        self.fingers_behind_object = float(behind_object[FINGER_PHALANGES].mean())

        to_object = self._prior_frame(predicted, object_pose)
        self.prior_used.append(to_object is not None)
        # the phalanges an object hides at least HOLD_SHARE of (the hold): they move with their
        # parent, carried by the predicted joint transform (see ``hold``). Not while a prior
        # acts: it is the hidden phalanges' evidence (thesis 5.6.1)
        held = [seg for seg in segments if s.hold and to_object is None and behind_object[seg] >= HOLD_SHARE]
        carried = {seg: invert_transform(predicted[SEGMENT_PARENT[seg]]) @ predicted[seg] for seg in held}
        # more samples where the prior acts (``prior_samples``): its kernel times the proximity
        # constraint is a small part of a hidden phalanx's proposal
        n = s.prior_samples if to_object is not None else s.samples
        other_sample = ~np.eye(n, dtype=bool)
        kernels = [predicted[i][None] for i in range(N_SEGMENTS)]
        hand_points = self._hand_data(observation, predicted[0]) if s.coverage_weight > 0 else None
        current = predicted             # the estimate the data points are assigned by
        for level in range(self.first_level, s.levels):
            scale = level_scale(level, s.levels, s.shrink)
            samples = sample_segments(np.stack(kernels), self.ranges, n, self.rng, scale)  # (16, N, 4, 4)
            # the prediction stays a candidate at every level: without evidence (occlusion, no
            # skin) the hand keeps it instead of the last survivor of the kernels
            samples[:, -1] = predicted
            for seg in held:            # parents first (tree order), so a held chain moves as one
                samples[seg] = samples[SEGMENT_PARENT[seg]] @ carried[seg]
            flat = samples[1:].reshape(-1, 4, 4)
            scores = self._scores(observation, np.repeat(segments, n), flat)
            log_phi = motion_log_prior(samples, predicted, s.motion_sigma)
            for j, seg in enumerate(segments):
                part = slice(j * n, (j + 1) * n)
                log_phi[seg] += segment_log_likelihood(scores.dhat[part], scores.counted[part],
                                                      alpha[seg], s.sigma_obs)
            if hand_points is not None:
                # the points go to the phalanges of the level's estimate at every level: kept from
                # level 9 on (a twentieth of the time) the fist lost 0.1 mm on each of three seeds
                owner = self._owners(hand_points, current, observation)
                log_phi += s.coverage_weight * self._coverage(hand_points, owner, samples)
            if to_object is not None:
                log_phi -= self._prior_energy(to_object @ samples)
            log_psi = stacked_log_compatibilities(self.anatomy, samples, s.sigma_prox, s.sigma_angle)
            for seg in held:            # a carried sample goes with the parent sample it came from
                log_psi[seg - 1][other_sample] = -np.inf
            belief = belief_propagation(log_phi, log_psi)
            if level + 1 < s.levels:
                kernels = [best_samples(belief[i], samples[i], s.keep) for i in range(N_SEGMENTS)]
                current = np.stack([k[0] for k in kernels])
        # the output: the jointly most probable configuration of the last level (max-product),
        # a coherent hand, rather than each segment's own most probable sample
        best, _ = max_product(log_phi, log_psi)
        estimate = samples[np.arange(N_SEGMENTS), best]

        self.previous, self.current, self.first = self.current, estimate, False
        return estimate, 1.0 - alpha

    def _owners(self, points: np.ndarray, segments: np.ndarray, observation) -> np.ndarray:
        """(P,) int: the segment (0-15) of the hand at ``segments`` (16, 4, 4) that each
        camera-frame point (P, 3) belongs to, -1 for none: the segment of the nearest point of
        the hand's *visible* surface (the phalanges' primitives where the camera sees them and
        the data (``observation``) do not hide them, 4.3.2; the palm's ICP surface facing the
        camera), within ``coverage_radius``. A phalanx hidden behind another (a hand seen from
        its side, a curled finger) or by an object owns no points: the nearest surface in 3D
        would give it its visible neighbours' points and pull it onto them."""
        from scipy.spatial import cKDTree

        labels, pixel, depth = self._front_pixels(segments)
        seen = ~observation.occluded(pixel, depth)
        visible = self._back_project(pixel[seen], depth[seen])
        labels = labels[seen]
        palm = self._palm_points(segments[0])
        surface = np.concatenate([visible, palm])
        labels = np.concatenate([labels, np.zeros(len(palm), dtype=labels.dtype)])
        owner = np.full(len(points), -1, dtype=np.int64)
        if len(surface) == 0 or len(points) == 0:
            return owner
        distance, index = cKDTree(surface).query(points, distance_upper_bound=self.settings.coverage_radius)
        found = np.isfinite(distance)
        owner[found] = labels[index[found]]
        return owner

    def _coverage(self, points: np.ndarray, owner: np.ndarray, samples: np.ndarray) -> np.ndarray:
        """(16, N) log factor of the data-to-model term (see ``coverage_weight``): each phalanx's
        samples (``samples`` (16, N, 4, 4)) against the skin points ``points`` (P, 3) that
        ``owner`` (P,) gives it (``_owners`` of the level's estimate); 0 for the palm and for a
        phalanx with fewer than ``MIN_COVERAGE_POINTS`` points (too little to say anything)."""
        from .handpatches import surface_distance

        out = np.zeros(samples.shape[:2])
        if len(points) == 0:
            return out
        # every phalanx's points, evenly strided to at most MAX_COVERAGE_POINTS (a mean needs no
        # more) and padded to one length, so that all samples are measured in one call
        chosen, own = [], []
        for seg in PHALANGES:
            mine = points[owner == seg]
            if len(mine) >= MIN_COVERAGE_POINTS:
                chosen.append(seg)
                own.append(mine[:: len(mine) // MAX_COVERAGE_POINTS + 1])
        if not chosen:
            return out
        width = max(len(o) for o in own)
        padded = np.zeros((len(own), width, 3))
        used = np.zeros((len(own), width), dtype=bool)
        for k, o in enumerate(own):
            padded[k, :len(o)], used[k, :len(o)] = o, True
        chosen = np.array(chosen)
        n = samples.shape[1]
        distance = surface_distance(self.coverage_shapes, np.repeat(chosen, n), samples[chosen].reshape(-1, 4, 4),
                                    np.repeat(padded, n, axis=0)).reshape(len(chosen), n, width)
        cap = self.settings.max_distance if self.settings.max_distance is not None else np.inf
        distance = np.where(used[:, None, :], np.minimum(np.abs(distance), cap), 0.0)
        mean = distance.sum(axis=2) / used.sum(axis=1)[:, None]
        out[chosen] = -(mean / self.settings.sigma_obs) ** 2
        return out

    def _prior_energy(self, samples: np.ndarray) -> np.ndarray:
        """(16, N) nats: eq. 5.5's prior terms of every sample, prior_weight * V2 (eq. 5.6) plus,
        with ``contact_terms``, V3 (eq. 5.7, distal phalanges) and V4 (eq. 5.8, the prior's mesh
        closed): ``core.grasp.hand_energies``, as in grasp synthesis.

        samples : (16, N, 4, 4) segment -> object, metres
        """
        from .grasp import hand_energies

        terms = hand_energies(self.prior, self._surface, self.anatomy, samples, self._contact_settings)
        return np.stack([self.settings.prior_weight * v2 + v3 + v4 for v2, v3, v4 in terms])

    def _prior_frame(self, predicted: np.ndarray, object_pose):
        """(4, 4) camera -> object when the prior acts on this frame (see ``prior_gate``), else None."""
        from .transforms import invert_transform

        if self.prior is None:
            return None
        if object_pose is None:
            raise InvalidInputError("tracking with a prior needs the object's pose in every frame")
        T = np.asarray(object_pose, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InvalidInputError(f"the object pose must be a finite (4, 4) transform, not {T.shape}")
        to_object = invert_transform(T)
        if self._prior_mesh is None:
            return to_object                  # a prior without a mesh acts on every frame
        tips = keypoints_from_segments(self.anatomy, to_object @ predicted)[FINGERTIP_KEYPOINTS]
        distance, _ = self._prior_mesh.query(tips)
        return to_object if distance.min() <= self.settings.prior_gate else None

    def _scores(self, observation, segments: np.ndarray, poses: np.ndarray):
        """PatchScores of (M,) samples: their model pixels (``render_sparse``, no dense patches)
        compared with the data (``DepthObservation.evaluate_sparse``)."""
        from .handpatches import render_sparse

        sample, pixel, depth = render_sparse(self.shapes, segments, poses, self.K, self.image_shape,
                                             stride=self.settings.stride)
        return observation.evaluate_sparse(sample, pixel, depth, len(segments))

    def _region(self, depth: np.ndarray, skin: np.ndarray, segments: np.ndarray) -> np.ndarray:
        """Skin pixels near the hand: inside the predicted hand's 3D box grown by ``region_margin``
        (skin-coloured things far from the hand are not the hand)."""
        points = keypoints_from_segments(self.anatomy, segments)
        low = points.min(axis=0) - self.settings.region_margin - self.anatomy.thickness.max()
        high = points.max(axis=0) + self.settings.region_margin + self.anatomy.thickness.max()
        z = np.asarray(depth, dtype=float)
        valid = np.isfinite(z) & (z > 0)
        zz = np.where(valid, z, 0.0)
        x, y = self.ray_x * zz, self.ray_y * zz
        inside = ((x >= low[0]) & (x <= high[0]) & (y >= low[1]) & (y <= high[1])
                  & (zz >= low[2]) & (zz <= high[2]))
        return np.asarray(skin, dtype=bool) & valid & inside


# ---------------------------------------------------------------------------
# recordings

def frame_skin(frame, theta: float = 0.15, color_first: bool = False) -> np.ndarray:
    """(H, W) bool skin pixels of a frame: the skin colour segmentation (thesis 3.2, threshold
    ``theta``) where the frame has colour, otherwise every pixel with depth (depth only); skin
    only where the depth is valid.

    color_first : (the tracker's choice) segment the colour on its own (the detector's median
        filter sees the colour image only) and remove the pixels without depth afterwards.
        Segmenting with the depth (``SkinDetector.segment(color, depth)``, the default here for
        the other callers) counts pixels without depth as non-skin inside the filter: where
        structured light fails on a fast finger (thesis figure 3.2; the default sensor model
        drops 50-77 % of a curling fingertip's pixels) the filter then also removes the finger's
        pixels that kept their depth, and they become non-skin points, object occluders (4.3.2)
        or distances to the palm's skin (eq. 4.1), instead of the finger they are. Measured on
        the default fist, frame 18 at 320x240: of the true distal phalanges' pixels 0 % were
        skin that way, 18-27 % (all with depth but 0-12 %) with the colour segmented first"""
    depth = np.asarray(frame.depth, dtype=float)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
    if frame.color is None:
        return valid
    from .scanning import skin_detector
    if color_first:
        return np.asarray(skin_detector(theta).segment(frame.color), dtype=bool) & valid
    return np.asarray(skin_detector(theta).segment(frame.color, depth), dtype=bool) & valid


def _object_poses_by_time(path) -> dict:
    """{timestamp_ns: (4, 4) object -> camera} of every frame of a recording that has /object/pose."""
    from .recording import open_recording

    with open_recording(path) as recording:
        return {f.timestamp_ns: f.object_pose for f in recording.iter_frames() if f.object_pose is not None}


@dataclass
class TrackResume:
    """Where ``track_recording`` goes on from instead of a frame's keypoints: the hand and its
    poses on the two frames before the first tracked one (a corrected track, a rig's keys).

    anatomy : the tracked hand (``core.anatomy.Anatomy``)
    previous : (16, 4, 4) segment -> camera poses, metres, of frame start - 2, or None (start 1,
        or no velocity wanted: the first prediction is then ``current``)
    current : (16, 4, 4) the same of frame start - 1
    """

    anatomy: Anatomy
    previous: np.ndarray | None
    current: np.ndarray

    def check(self, path, start: int) -> None:
        """Raise InvalidInputError unless these poses can start ``path`` (a recording) at ``start``."""
        if not isinstance(self.anatomy, Anatomy):
            raise InvalidInputError(f"the hand to resume with must be an Anatomy, not {type(self.anatomy).__name__}")
        if start < 1:
            raise InvalidInputError(f"{path}: resuming needs the frame before the first tracked one; frame "
                                    f"{start} has none (start at frame 1 or later)")
        given = [("current", self.current, start - 1)]
        if self.previous is not None:
            given.append(("previous", self.previous, start - 2))
        for name, value, frame in given:
            value = np.asarray(value, dtype=float)
            if value.shape != (N_SEGMENTS, 4, 4) or not np.all(np.isfinite(value)):
                raise InvalidInputError(f"{path}: the {name} segment poses to resume from (frame {frame}) "
                                        f"must be finite (16, 4, 4), not {value.shape}")


def read_resume(track_path, recording_path, start: int) -> TrackResume:
    """The :class:`TrackResume` of a tracking result (``hoi track``'s output, maybe corrected and
    written again) for tracking ``recording_path`` on from frame ``start``: its hand (the
    "hand_anatomy.json" attachment) and its /hand/segments on the recording's frames start - 2
    and start - 1, paired by timestamp (without frame start - 2 there is no velocity)."""
    from .recording import ANATOMY_ATTACHMENT, open_recording

    if start < 1:
        raise InvalidInputError(f"{track_path}: resuming needs the frame before the first tracked one; "
                                f"give --frames A:B with A >= 1")
    with open_recording(recording_path) as recording:
        if start >= recording.frame_count:
            raise InvalidInputError(f"{recording_path}: frame {start} to resume at does not exist; the "
                                    f"recording has frames 0-{recording.frame_count - 1}")
        stamps = [int(recording.timestamps_ns[i]) for i in (start - 2, start - 1) if i >= 0]
    wanted = {t: k for k, t in enumerate(stamps)}
    found = {}
    with open_recording(track_path) as track:
        data = track.attachment(ANATOMY_ATTACHMENT)
        if not data:
            raise InvalidInputError(f"{track_path}: has no {ANATOMY_ATTACHMENT} attachment, so not the hand "
                                    f"it tracked; resume from a result of hoi track")
        anatomy = Anatomy.from_json(data.decode(), source=f"{track_path}: {ANATOMY_ATTACHMENT}")
        with_hand = 0
        for frame in track.iter_frames():
            if frame.hand_segments is None:
                continue
            with_hand += 1
            k = wanted.get(int(frame.timestamp_ns))
            if k is not None:
                found[k] = np.asarray(frame.hand_segments, dtype=float)
    last = len(stamps) - 1
    if last not in found:
        span = f"its {with_hand} frames with a hand" if with_hand else "no frame with a hand"
        raise InvalidInputError(f"{track_path}: has no hand pose on frame {start - 1} of {recording_path} "
                                f"(the frame before {start}, paired by timestamp; it has {span}); track "
                                f"that frame first or resume where the track ends")
    previous = found.get(0) if last == 1 else None
    return TrackResume(anatomy, previous, found[last])


def _frame_depth(frame) -> np.ndarray:
    """(H, W) float64 metres of a recording frame, NaN where there is no data (inf too)."""
    depth = np.asarray(frame.depth, dtype=np.float64)
    bad = ~np.isfinite(depth)
    return np.where(bad, np.nan, depth) if bad.any() else depth


def track_recording(path, settings: HandTrackSettings | None = None, init_keypoints=None,
                    start: int = 0, stop: int | None = None, out_path=None,
                    sink: HandTrackResult | None = None, prior=None, object_path=None,
                    resume: TrackResume | None = None):
    """Track the hand of a recording; a generator yielding (step, total, label), returning a
    :class:`HandTrackResult`.

    init_keypoints : (21, 3) metres, camera frame, for frame ``start``; None: the recording's
        /hand/keypoints of that frame
    start, stop : the frames to track (stop exclusive; None = to the end)
    out_path : when given, the result is also written as a recording (:func:`write_track`)
    sink : a HandTrackResult to fill frame by frame (a caller that may cancel keeps the frames done)
    prior : None or a ``core.prior.HandPrior`` on the tracked object (thesis 5.5, 5.6.1; warp it
        first if it was learned on another object); it is retargeted to the fitted hand here
    object_path : where the object's poses come from with a prior: None = the recording's own
        /object/pose, else a recording (``hoi track-object``) paired by timestamp
    resume : None, or a :class:`TrackResume`: go on from given poses of the two frames before
        ``start`` (e.g. corrected ones) with their hand, instead of fitting keypoints of
        ``start`` (``HandTracker.resume``; the palm template is made from frame ``start`` - 1)

    Every step runs with ``settings.blas_threads`` BLAS threads (``core.threads.limited``).
    """
    from .threads import limited

    settings = settings or HandTrackSettings()
    return (yield from limited(_track_recording(path, settings, init_keypoints, start, stop, out_path, sink,
                                                prior, object_path, resume), settings.blas_threads))


def _track_recording(path, settings: HandTrackSettings, init_keypoints, start, stop, out_path, sink, prior,
                     object_path, resume):
    """The job of :func:`track_recording` (its arguments), run with ``settings.blas_threads``."""
    from .recording import open_recording

    if resume is not None and init_keypoints is not None:
        raise InvalidInputError("give the keypoints to start from or the poses to resume from, not both")
    result = sink if sink is not None else HandTrackResult()
    with open_recording(path) as recording:
        n = recording.frame_count
        if not (0 <= start < n):
            raise InvalidInputError(f"{path}: frame {start} to start from does not exist; the recording "
                                    f"has frames 0-{n - 1}")
        end = n if stop is None else min(int(stop), n)
        if end <= start:
            raise InvalidInputError(f"{path}: no frame to track in {start}:{stop}")
        first = recording.frame(start)
        second = settings.passes == 2 and end - start > 1       # the second pass (``passes``)
        total = 2 * (end - start) - 1 if second else end - start
        if resume is not None:
            resume.check(path, start)
        elif init_keypoints is None:
            if first.hand_keypoints is None:
                raise InvalidInputError(
                    f"{path}: frame {start} has no /hand/keypoints to initialise the tracker from; give "
                    f"the hand's 21 keypoints of that frame with --init KEYPOINTS.json (a list of 21 "
                    f"[x, y, z] in metres, camera frame, hand-model.md order: wrist, thumb_cmc, ..., "
                    f"little_tip)")
            init_keypoints = first.hand_keypoints
        # a first step before the fit and the first frame: a modal caller shows progress at once
        if resume is None:
            yield 0, total, f"initialising from frame {start}"
            anatomy, initial = initial_state(init_keypoints, recording.hand_side, source=f"{path} frame {start}")
        else:
            yield 0, total, f"resuming from frame {start - 1}"
            anatomy, initial = resume.anatomy, resume.current
        object_poses = None
        if prior is not None:
            prior = prior.retargeted(anatomy)
            if object_path is not None:
                object_poses = _object_poses_by_time(object_path)
        tracker = HandTracker(anatomy, initial, recording.calibration.K, recording.calibration.shape, settings,
                              prior=prior)
        if resume is not None:
            before = recording.frame(start - 1)
            previous = resume.current if resume.previous is None else resume.previous
            tracker.resume(previous, resume.current, _frame_depth(before),
                           frame_skin(before, settings.skin_theta, color_first=True))
        result.anatomy = anatomy
        result.warnings.extend(recording.warnings)
        result.warnings.extend(tracker.warnings)
        object_pose_of = {}             # frame index -> the object's pose, for the second pass
        for i, frame in enumerate(recording.iter_frames(start, end)):
            began = time.perf_counter()
            depth = _frame_depth(frame)
            object_pose = None
            if prior is not None:
                object_pose = frame.object_pose if object_poses is None else object_poses.get(frame.timestamp_ns)
                if object_pose is None:
                    source = path if object_path is None else object_path
                    raise InvalidInputError(
                        f"{source}: frame {frame.index} has no /object/pose; tracking with a prior needs the "
                        f"object's pose in every tracked frame: track it first (hoi track-object {path} "
                        f"--mesh MESH.ply -o OBJECT.mcap) and give --object OBJECT.mcap")
            poses, occluded = tracker.step(depth, frame_skin(frame, settings.skin_theta, color_first=True),
                                           object_pose)
            result.frames.append(frame.index)
            result.timestamps_ns.append(frame.timestamp_ns)
            result.segments.append(poses)
            result.occluded.append(occluded)
            result.seconds.append(time.perf_counter() - began)
            result.broadness = tracker.broadness
            if prior is not None:
                result.prior_used.append(tracker.prior_used[-1])
                object_pose_of[frame.index] = object_pose
            yield i + 1, total, f"frame {frame.index}"
        if second:
            yield from _second_pass(recording, tracker, result, settings, start, end, total,
                                    None if resume is None else resume.current, object_pose_of)
    smooth_track(result, settings.smooth_frames)
    if len(result):
        # a finger that lost its data behind its neighbour settles in the neighbour's: say where
        from .handmetrics import overlap_warnings

        result.warnings.extend(overlap_warnings(anatomy, result.segment_array(), result.frames))
    if out_path is not None:
        yield from write_track(path, out_path, result, start=start)
    return result


def smooth_track(result: HandTrackResult, sigma_frames: float) -> HandTrackResult:
    """Smooth ``result``'s segment poses over its frames in place (``HandTrackSettings.smooth_frames``;
    ``core.transforms.smooth_poses``) and return it. The frames must be consecutive, as one
    tracking job's are; a job stopped early (Esc in Blender) is smoothed over what it did."""
    from .transforms import smooth_poses

    if sigma_frames > 0 and len(result) > 1:
        result.segments = list(smooth_poses(result.segment_array(), float(sigma_frames)))
    return result


def _second_pass(recording, tracker: HandTracker, result: HandTrackResult, settings: HandTrackSettings,
                 start: int, end: int, total: int, before_start, object_pose_of: dict):
    """Track frames end-2 .. start again, backward, predicting each from the middle of its
    neighbours' estimates (``HandTrackSettings.passes``); the last frame keeps the first pass's
    estimate. ``result`` (the first pass's, frames start..end-1) takes the second pass's poses only
    once all are done, so a job stopped in between keeps the whole first pass. ``before_start``:
    the poses of frame start-1 when resumed, else None. A generator (progress)."""
    first_pass = list(result.segments)
    last = recording.frame(end - 1)
    back = tracker.backward_tracker(_frame_depth(last), frame_skin(last, settings.skin_theta, color_first=True))
    segments, occluded, seconds, used = {}, {}, {}, {}
    for done, index in enumerate(range(end - 2, start - 1, -1), start=1):
        began = time.perf_counter()
        frame = recording.frame(index)
        k = index - start
        beyond = first_pass[k - 1] if k > 0 else before_start
        segments[k], occluded[k] = back.step(_frame_depth(frame), frame_skin(frame, settings.skin_theta, color_first=True),
                                             object_pose_of.get(index), beyond=beyond)
        seconds[k] = time.perf_counter() - began
        if back.prior is not None:
            used[k] = back.prior_used[-1]
        yield end - start + done, total, f"frame {index} (second pass, backward)"
    for k, poses in segments.items():
        result.segments[k], result.occluded[k] = poses, occluded[k]
        result.seconds[k] += seconds[k]
        if k in used:
            result.prior_used[k] = used[k]


def write_track(in_path, out_path, result: HandTrackResult, start: int = 0, keep_color: bool = False):
    """Write a tracking result per shared/spec/recording.md: the input's calibration and depth,
    /hand/segments, /hand/keypoints, /hand/joints and /hand/tracking for every tracked frame, and
    the anatomy as the attachment "hand_anatomy.json". A generator (progress)."""
    from .recording import ANATOMY_ATTACHMENT, ANATOMY_MEDIA_TYPE, write_derived

    if len(result) == 0:
        raise InvalidInputError(f"{out_path}: no tracked frame to write")
    segments = result.segment_array()
    keypoints, angles, gaps = result.keypoints(), result.angles(), result.gaps()
    first = result.frames[0]

    def per_frame(i):
        stats = {f"gap_{SEGMENT_NAMES[s]}": float(gaps[i, s - 1]) for s in range(1, N_SEGMENTS)}
        stats.update({f"occluded_{SEGMENT_NAMES[s]}": float(result.occluded[i][s]) for s in PHALANGES})
        return dict(hand_segments=segments[i], hand_keypoints=keypoints[i],
                    hand_joints=angles_to_dict(angles[i]), hand_tracking=stats)

    anatomy_json = result.anatomy.to_json().encode()
    yield from write_derived(in_path, out_path, per_frame, len(result), start=first,
                             source=f"hoi track {in_path}", keep_color=keep_color,
                             attachments=[(ANATOMY_ATTACHMENT, ANATOMY_MEDIA_TYPE, anatomy_json)],
                             what="hand tracking")


# ---------------------------------------------------------------------------
# evaluation against ground truth (thesis 4.4.1)

@dataclass
class Evaluation:
    """frames (F,) recording frame numbers; errors (F,) metres (frame errors); segment_errors (F, 16);
    gaps (F, 15) metres, or None when the track has no anatomy."""

    frames: np.ndarray
    errors: np.ndarray
    segment_errors: np.ndarray
    gaps: np.ndarray | None


def evaluate_track(track_path, truth_path) -> Evaluation:
    """Frame errors of a tracking result against a ground-truth recording, frames paired by timestamp."""
    from .handmetrics import adjacency_gaps, keypoint_endpoints, segment_endpoints, segment_errors
    from .recording import ANATOMY_ATTACHMENT, open_recording

    with open_recording(truth_path) as truth:
        if not truth.channels.get("/hand/keypoints"):
            raise InvalidInputError(f"{truth_path}: has no /hand/keypoints; the ground truth must carry "
                                    f"the hand's keypoints for every frame")
        by_time = {int(t): i for i, t in enumerate(truth.timestamps_ns)}
        with open_recording(track_path) as track:
            if not track.channels.get("/hand/segments"):
                raise InvalidInputError(f"{track_path}: has no /hand/segments; is it a result of hoi track?")
            data = track.attachment(ANATOMY_ATTACHMENT)
            anatomy = Anatomy.from_json(data.decode(), source=f"{track_path}: {ANATOMY_ATTACHMENT}") if data else None
            frames, est, gt, poses = [], [], [], []
            for frame in track.iter_frames():
                if frame.hand_segments is None:
                    continue
                index = by_time.get(int(frame.timestamp_ns))
                if index is None:
                    continue
                true = truth.frame(index)
                if true.hand_keypoints is None:
                    continue
                if anatomy is not None:
                    est.append(segment_endpoints(frame.hand_segments, anatomy.segment_lengths))
                elif frame.hand_keypoints is not None:
                    est.append(keypoint_endpoints(frame.hand_keypoints))
                else:
                    continue
                gt.append(keypoint_endpoints(true.hand_keypoints))
                frames.append(index)
                poses.append(frame.hand_segments)
    if not frames:
        raise InvalidInputError(f"{track_path} and {truth_path} share no frame with a hand: their "
                                f"timestamps do not match (was the track made from this recording?)")
    per_segment = segment_errors(np.array(est), np.array(gt))
    gaps = adjacency_gaps(anatomy, np.array(poses)) if anatomy is not None else None
    return Evaluation(np.array(frames), per_segment.mean(axis=1), per_segment, gaps)


__all__ = ["HandTrackSettings", "HandTrackResult", "HandTracker", "track_recording", "TrackResume", "read_resume", "write_track",
           "read_init_keypoints", "initial_state", "evaluate_track", "Evaluation", "frame_skin"]
