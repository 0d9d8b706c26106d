"""Scripted ground-truth motion of hand and object (thesis 3.5.2, 4.4.1, 5.6, 6.4).

The thesis evaluates its tracker on artificial sequences of the synthetic
hand with exact ground truth (4.4.1: the fist sequence of figure 4.9, the
occlusion sequence of figures 4.11 and 4.12) and trains its animation system
on tracked demonstrations with objects (figure 4.15 and chapter 5: the cups;
chapter 6: the camera, the clamshell phone, mortar and pestle). The
scenarios below script those motions for our synthetic captures:

``make_scenario(name, frames=None, anatomy=None, seed=0, occlusion_level=0, **options)``

* ``fist`` (160 frames): the hand faces the camera at 0.7 m, forms a fist
  and opens twice, first with joined fingers, then after spreading them.
* ``occlusion`` (45 frames): fingers spread, rest 3 frames, join again; an
  occluder (a thin box between camera and hand) covers the fingers from the
  tips down by ``occlusion_level`` / 6 (0 none .. 6 all).
* ``cup`` (``cup=`` "cup_big" by default, or "cup_medium", "cup_tiny"):
  approach, grasp the handle (two fingers through it; one for the tiny
  handle; ``handle_fingers=1`` or ``2`` chooses, e.g. the one-finger grasp of
  the medium handle of thesis figure 5.17), lift, put back, release.
  ``grip_variation=True`` varies the held grip per ``seed`` (a slide along the
  handle by up to 3 mm, a swivel about its outer bar by up to 5 degrees;
  ``cup_grip_variation``), so that several sequences of one person differ.
  ``occlusion_level`` 1-3 puts a thin box between the camera and the fingers
  in the handle (``CUP_OCCLUDED_SEGMENTS``: 1 the middle finger's distal
  phalanx, 2 both distal phalanges in the handle, 3 also their middle
  phalanges), following them in the image on every frame: the occluded
  cup sequence of thesis figures 5.10 and 5.11.
* ``phone`` (``digits=`` the number to dial, default 6 random digits from
  ``seed``): hold the closed phone, push the lid up at its side with the
  thumb and flick it open, dial (the thumb tip on each key's centre, lifted
  between keys), close (the thumb beside the phone while the lid comes down,
  then on the closed lid).
* ``camera``: the index finger presses the shutter button; the lens
  emerges ``CAMERA_DELAY_FRAMES`` after the press; twice out and back.
* ``pestle``: a hand holding a pestle crushes in a mortar (the mortar is
  the scenario's second object, ``Scenario.extra_objects``).

Poses are in the camera frame (OpenCV: x right, y down, z forward), metres,
radians, 30 frames per second. Joint angles follow key poses with a
cubic ease between keys (zero velocity at every key), so motion is
smooth; grasps are authored against the object's surface by
``core.grasping_tools`` (least squares on contact targets, soft joint
limits and penetration of the skinned hand into the object).

Grips are authored once per object and hand: for the default hand they are
stored in ``AUTHORED`` (made by ``python -m core.scenarios --author [GRIP ...]``,
which runs the optimiser from the designed start poses, for every grip or the
named ones with the others kept as stored) and only measured at run time;
another hand starts from the stored grip, moved so that its contact
fingers' keypoints keep their places (the retargeting rule of
hand-model.md), and is refined on its own skin (a few seconds). The fingers'
lifting and the thumb's per-key poses are solved per scenario (capsule
model, fast). Every authored pose keeps the fingers out of each other
(``core.grasping_tools``'s clearance term: two digits' phalanges at least
0.8 of their radii summed apart, axis to axis), the cups' straight approach
turns converging fingers apart (``_straightened``). Measured on
the default hand: the cups' grasps touch the handle within 0.21 mm with at
most 0.2 (big), 0.4 (medium) and 0.2 (tiny) mm of skin inside; over the
whole scripts of the default hand and persons(7) the closest two digits
come is 0.66 of their radii summed (the medium cup; the phone's stored
grip is left out, below), where before the clearance term the medium cup's
index and middle came 0.03 apart, the camera's and pestle's thumbs
0.18-0.24 inside the index. Known limits: the phone's stored grip keeps
its index and middle 0.36 of their radii summed apart (see ``--refine``
below; other hands' phone grips, refined from it, are kept apart); the phone's thumb, on its way from a pressed key to the next
key's lifted pose (joint angles eased between the two), can pass through
the middle fingertip near the lowest keys for a few frames (0.2-0.5 of
the radii summed for some hands; the keys themselves are clear; a
per-frame correction made the thumb jump 10 degrees a frame and was not
kept); the phone grip puts the thumb's base near
the keypad's lower right corner, so pushing the lid open takes the thumb's
TM joint about 28 degrees past its soft extension limit, and the keys
nearest its base (3, 6, 9, #) need the IP flexed up to about 20 degrees
past its range. A full ``--author`` run today no longer reproduces the
stored big-cup, phone and camera grips (it lands in other local minima; the
tiny cup's and the pestle's reproduce): re-author single grips by name,
or refine the stored ones (``--author --refine``: each grip starts from its
stored pose with its palm held near it, ``REFINE_PALM_SIGMA`` 1 mm and 1
degree, so it changes only where a new term asks; that is how the clearance
term entered them. With a loose palm the camera's grip slid 14.5 mm, its
DIPs straightened, and the tracker lost the camera sample, 18.4 mm. The
phone's grip is the exception: it keeps its index and middle fingers in
each other, 0.36 of their radii summed. Refined in place it is fine (limit
penalty 0.84, 1.12 before), but the object tracker then loses the phone in
the closing of a 100-frame capture at 160x120 (held on a constant-velocity
prediction, 95 mm off; tests/core/test_objecttracking.py), so the stored
phone grip is the old one until that is understood).

One grasp type on the two-finger handles (the thesis's people held cups 1
and 3 alike, and a prior from one cup is warped onto the other): the medium
cup's two-finger grasp is not optimised from the designed start but carried
over from the same hand's big-cup grasp (``CUP_GRASP_REFERENCE``,
``_carried_cup_grasp``): the palm moved by the difference of the handles'
anchors (``cup_handle_anchor``: the opening's centre, 2.5 mm nearer the wall
on the medium cup, at the same height) and held there, the big grasp's joint
angles the start and the prior, each contact's target its place on the big
handle mapped onto the medium one (``cup_handle_map``, 3 mm tolerance);
thumb, index and middle adapt. If the held palm leaves a joint more than
``CUP_CARRY_STRAIN_DEG`` (10 degrees, one soft-limit sigma) past its soft
range, the grasp is solved again from the same start with the palm free but
regularised toward its carried place (``CUP_CARRY_PALM_SIGMA``: 2 mm, 2
degrees; ``core.grasping_tools.author_pose``'s ``palm_sigma``). This holds
for every hand (another hand carries its own big grasp; the stored medium
grip is the default hand's, whose held palm leaves 4.1 degrees and is kept).
Authored cup by cup from the designed start, the two grasps had landed in
different local minima (the medium one with its palm turned, the thumb's MCP
flexed 48 degrees instead of 0): the medium grasp warped onto the big cup
(``core.warp``, the committed correspondences) was 18-36 mm (palm origin),
10-18 mm (index_dp), 6.5-12.8 mm (middle_dp) and 16.5-22 mm (thumb_dp) from the
big grasp over persons 0-6 (default hand 29.4, 16.3, 12.8, 16.5 mm);
carried, 5.4-7.0, 6.0-11.2, 3.0-8.2 and 0.6-5.6 mm (default hand 6.3, 6.0,
3.0, 3.4 mm; with the palm held for every hand 5.4-6.8, 3.3-12.6, 3.0-8.1,
2.3-5.8 mm). What remains is the handles' difference, not a second grasp
type: the warp's extrapolation moves the wrist, 120 mm from the handle, by
about 5 mm; the 37 mm opening is 8 mm lower than the big's 45 mm and the two
fingers (34-41 mm thick together) converge in it by turning about their MCP
joints, which moves their distal phalanges farther than the 4 mm each moves
in the opening. Quality: contacts within 0.17 mm and at most 2.0 mm of skin
inside for persons 0-6 (before carrying: up to 4.6 mm inside, person 1).
Strain: held, the middle finger's DIP flexed 13-19 degrees past its soft
range for persons 1, 2, 3, 5, 6; with their palms given (2 mm, 2 degrees)
the largest excess of any joint is 1.4-8.9 degrees (the thumb's IP; persons
0 and 4, held, 4.1), within the 9 degrees of the grasps authored cup by cup.
(The figures of this paragraph were measured before the clearance term;
docs/tracking.md, "The scripted grips keep their fingers apart", has the
grips' figures after it, and docs/benchmarks.md the benchmarks run again.)
Those grips feed the priors of ``benchmarks/bench_grasp.py`` (every goal
met: cup_medium -> cup_big at most 1.8 degrees of violation, the tiny-handle
cure 3 of 3 seeds valid; with the palms held 10.8 degrees on one seed and 2
of 3) and of ``benchmarks/bench_trackprior.py`` (the cross-cup prior's
section of docs/tracking.md).
The tiny cup's one-finger grasp and every other one-finger or non-default
grasp are authored as before.

``frames`` stretches or compresses a scenario's timeline uniformly (the
script's key frames scale with it). ``seed`` varies the slow sway of the
wrist (fist, phone, camera) and the dialled number.
``persons(n, seed)`` gives varied hand anatomies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .anatomy import ANATOMY_PRESETS, Anatomy, default_anatomy
from .errors import InvalidInputError
from .handmodel import (
    ATTACHMENT_KEYPOINTS, FINGER_SEGMENTS, N_JOINTS, SEGMENT_KEYPOINTS, SEGMENT_NAMES,
)
from .kinematics import HandPose
from .transforms import make_transform

FPS = 30.0
SCENARIO_NAMES = ("fist", "occlusion", "cup", "phone", "camera", "pestle")
DEFAULT_FRAMES = {"fist": 160, "occlusion": 45, "cup": 180, "phone": 300, "camera": 150, "pestle": 120}
OCCLUSION_LEVELS = 7  # 0 .. 6

#: fingers' joint indices into JOINT_NAMES (mcp, pip, dip); thumb: (tm, mcp, ip)
_FINGER_JOINTS = {f: tuple(FINGER_SEGMENTS[i] - 1) for i, f in
                  enumerate(("thumb", "index", "middle", "ring", "little"))}


@dataclass
class Scenario:
    """A scripted sequence: the hand's ground truth and the object's.

    hand : HandPose over F frames (palm -> camera), angles (F, 15, 3) radians
    object : the manipulated ObjectModel or None
    object_pose : (F, 4, 4) object -> camera, or None
    articulation : {name: (F,) values} or None
    occluders : [(vertices (V, 3), faces (T, 3), poses (F, 4, 4))] (occluder -> camera)
    extra_objects : [(ObjectModel, poses (F, 4, 4))] passive objects (the mortar)
    events : named frames of the script, e.g. {"grasp": (start, end)},
        {"press": [...], "lens_mid": [...]}, {"dial": [(frame, key name), ...]}
    """

    name: str
    fps: float
    anatomy: Anatomy
    side: str
    hand: HandPose
    object: object = None
    object_pose: np.ndarray | None = None
    articulation: dict | None = None
    occluders: list = field(default_factory=list)
    extra_objects: list = field(default_factory=list)
    events: dict = field(default_factory=dict)

    @property
    def frame_count(self) -> int:
        return len(self.hand)

    @property
    def timestamps_ns(self) -> np.ndarray:
        """(F,) int64 nanoseconds from the first frame."""
        return np.round(np.arange(self.frame_count) * 1e9 / self.fps).astype(np.int64)


# =====================================================================================
# anatomies ("persons")
# =====================================================================================
def persons(n: int, seed: int = 0) -> list:
    """``n`` varied right-hand anatomies: person 0 the default average hand, then
    the presets in turn with a random overall scale (+-4 %), per-finger length
    (+-4 %, proportions within a finger kept) and thickness (+-6 %) variation."""
    if int(n) < 1:
        raise InvalidInputError(f"persons needs n >= 1, not {n}")
    rng = np.random.default_rng(seed)
    presets = list(ANATOMY_PRESETS)
    out = [default_anatomy()]
    for i in range(1, int(n)):
        base = default_anatomy(preset=presets[i % len(presets)], scale=float(rng.uniform(0.96, 1.04)))
        kp = np.array(base.rest_keypoints)
        for f in range(5):
            root = kp[ATTACHMENT_KEYPOINTS[f]]
            chain = SEGMENT_KEYPOINTS[FINGER_SEGMENTS[f], 1]
            kp[chain] = root + (kp[chain] - root) * rng.uniform(0.96, 1.04)
        thickness = np.array(base.thickness) * rng.uniform(0.94, 1.06, size=16)
        out.append(Anatomy(kp, thickness, "right"))
    return out


# =====================================================================================
# key poses and interpolation
# =====================================================================================
def hand_angles(thumb=((0, 0, 0), (0, 0, 0), (0, 0, 0)), **fingers) -> np.ndarray:
    """(15, 3) radians from degrees given per finger.

    thumb : ((tm flex, abd, twist), (mcp flex, ...), (ip flex, ...)); each of
    index, middle, ring, little : (mcp flex, mcp abd, pip flex, dip flex).
    """
    angles = np.zeros((N_JOINTS, 3))
    tm, mcp, ip = _FINGER_JOINTS["thumb"]
    for j, value in zip((tm, mcp, ip), thumb):
        angles[j] = np.radians(np.broadcast_to(np.asarray(value, float), (3,)))
    for finger in ("index", "middle", "ring", "little"):
        if finger in fingers:
            m, p, d = _FINGER_JOINTS[finger]
            f_mcp, abd, f_pip, f_dip = fingers[finger]
            angles[m] = np.radians([f_mcp, abd, 0.0])
            angles[p, 0] = np.radians(f_pip)
            angles[d, 0] = np.radians(f_dip)
    return angles


def ease(t: np.ndarray) -> np.ndarray:
    """Cubic smoothstep on [0, 1]: zero velocity at both ends, peak speed 1.5x the mean."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def keyframe_values(keys, frames: int) -> np.ndarray:
    """Values at frames 0..frames-1 from ``keys`` [(frame, array), ...] (frames ascending).

    Held before the first and after the last key, eased between keys.
    """
    times = np.array([k[0] for k in keys], dtype=float)
    values = np.array([np.asarray(k[1], dtype=float) for k in keys])
    if np.any(np.diff(times) < 0):
        raise InvalidInputError("key frames must ascend")
    t = np.arange(frames, dtype=float)
    out = np.empty((frames,) + values.shape[1:])
    for i, ti in enumerate(t):
        k = np.searchsorted(times, ti, side="right") - 1
        if k < 0:
            out[i] = values[0]
        elif k >= len(times) - 1:
            out[i] = values[-1]
        else:
            span = times[k + 1] - times[k]
            w = ease((ti - times[k]) / span) if span > 0 else 1.0
            out[i] = (1.0 - w) * values[k] + w * values[k + 1]
    return out


def keyframe_poses(keys, frames: int) -> np.ndarray:
    """(frames, 4, 4) rigid transforms from keys [(frame, (4, 4)), ...]: translation
    eased linearly, rotation by eased spherical interpolation."""
    from scipy.spatial.transform import Rotation

    times = np.array([k[0] for k in keys], dtype=float)
    mats = np.array([k[1] for k in keys], dtype=float)
    rots = Rotation.from_matrix(mats[:, :3, :3])
    out = np.empty((frames, 4, 4))
    for i in range(frames):
        k = np.searchsorted(times, i, side="right") - 1
        if k < 0 or len(times) == 1:
            out[i] = mats[0]
            continue
        if k >= len(times) - 1:
            out[i] = mats[-1]
            continue
        span = times[k + 1] - times[k]
        w = float(ease((i - times[k]) / span)) if span > 0 else 1.0
        rel = (rots[k].inv() * rots[k + 1]).as_rotvec()
        r = rots[k] * Rotation.from_rotvec(w * rel)
        out[i] = make_transform(r.as_matrix(), (1.0 - w) * mats[k, :3, 3] + w * mats[k + 1, :3, 3])
    return out


def _scaled_keys(keys, factor: float):
    return [(k[0] * factor,) + tuple(k[1:]) for k in keys]


def look_rotation(forward, up) -> np.ndarray:
    """(3, 3) rotation of a camera whose optical axis (+z) is ``forward`` and whose
    image up (-y) is toward ``up`` (OpenCV camera axes as columns)."""
    z = np.asarray(forward, float) / np.linalg.norm(forward)
    y = -(np.asarray(up, float) - np.dot(up, z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def _palm_facing_camera(distance: float, anatomy: Anatomy) -> np.ndarray:
    """Palm pose with the palm toward the camera, fingers up, palm centre on the axis."""
    r = np.stack([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]], axis=1)
    centre = 0.5 * anatomy.rest_keypoints[9]
    return make_transform(r, np.array([0.0, 0.0, distance]) - r @ centre)


def _sway(frames: int, rng, amplitude=(0.004, 0.003, 0.004), period_s=(3.1, 2.3, 3.7)) -> np.ndarray:
    """(frames, 3) a slow, smooth sway of the wrist (metres), random phases."""
    t = np.arange(frames) / FPS
    phase = rng.uniform(0.0, 2.0 * np.pi, size=3)
    return np.stack([a * np.sin(2.0 * np.pi * t / p + ph)
                     for a, p, ph in zip(amplitude, period_s, phase)], axis=1)


# =====================================================================================
# the scenarios
# =====================================================================================
FLAT = hand_angles(index=(0, 0, 0, 0), middle=(0, 0, 0, 0), ring=(0, 0, 0, 0), little=(0, 0, 0, 0))
SPREAD = hand_angles(thumb=((5, -35, 0), (5, 0, 0), (5, 0, 0)),
                     index=(0, -14, 0, 0), middle=(0, -2, 0, 0), ring=(0, 10, 0, 0), little=(0, 20, 0, 0))
# the fists' thumbs lie on the curled fingers, not in them. The first script's thumb (TM 40 / -15,
# MCP 40, IP 50 degrees) ran its proximal phalanx's axis 2.7 mm from the middle finger's middle
# phalanx's (0.14 of their radii summed; its metacarpal 4.4 mm from the index's distal phalanx),
# so the rendered fist held a thumb through a finger. These are the nearest angles (5 degree grid,
# least squares from those) at which the thumb's phalanges keep at least 0.8 of the radii summed
# from every finger phalanx, for the default hand and persons(8), with the thumb on the index or
# middle finger's middle phalanx (touching it in the joined fist, 0.82-0.94 of the radii summed; 1.14-
# 1.32 in the spread one): docs/tracking.md, "The fist's thumb"
FIST = hand_angles(thumb=((15, -35, 0), (25, 0, 0), (50, 0, 0)),
                   index=(85, 0, 100, 65), middle=(88, 0, 100, 65),
                   ring=(89, 0, 100, 65), little=(90, 0, 100, 65))
# closing from the spread hand: the fingers converge as they curl (a fist keeps them together)
FIST_SPREAD = hand_angles(thumb=((5, -15, 0), (25, 0, 0), (50, 0, 0)),
                          index=(85, -3, 100, 65), middle=(88, 0, 100, 65),
                          ring=(89, 3, 100, 65), little=(90, 5, 100, 65))


def _fist(frames, anatomy, rng) -> Scenario:
    n0 = DEFAULT_FRAMES["fist"]
    # each closing and opening takes 33 frames (1.1 s): the PIPs' 100 degrees then stay
    # under 5 degrees a frame with the cubic ease
    keys = [(0, FLAT), (4, FLAT), (37, FIST), (40, FIST), (73, FLAT), (75, FLAT),
            (88, SPREAD), (91, SPREAD), (124, FIST_SPREAD), (126, FIST_SPREAD), (159, SPREAD)]
    keys = _scaled_keys(keys, (frames - 1) / (n0 - 1))
    angles = keyframe_values(keys, frames)
    palm = np.broadcast_to(_palm_facing_camera(0.7, anatomy), (frames, 4, 4)).copy()
    palm[:, :3, 3] += _sway(frames, rng)
    k = (frames - 1) / (n0 - 1)
    events = {"fist": [int(round(38 * k)), int(round(125 * k))], "spread": [int(round(89 * k))],
              "open": [0, int(round(74 * k)), frames - 1]}
    return Scenario("fist", FPS, anatomy, anatomy.side, HandPose(palm, angles), events=events)


def _occlusion(frames, anatomy, rng, level) -> Scenario:
    if not (isinstance(level, (int, np.integer)) and 0 <= level < OCCLUSION_LEVELS):
        raise InvalidInputError(f"occlusion_level must be an integer 0..6, not {level!r}")
    n0 = DEFAULT_FRAMES["occlusion"]
    keys = _scaled_keys([(0, FLAT), (21, SPREAD), (24, SPREAD), (44, FLAT)], (frames - 1) / (n0 - 1))
    angles = keyframe_values(keys, frames)
    distance = 0.7
    palm = np.broadcast_to(_palm_facing_camera(distance, anatomy), (frames, 4, 4)).copy()
    hand = HandPose(palm, angles)
    occluders = []
    if level > 0:
        occluders.append(_finger_occluder(anatomy, hand, level))
    k = (frames - 1) / (n0 - 1)
    return Scenario("occlusion", FPS, anatomy, anatomy.side, hand, occluders=occluders,
                    events={"spread": (int(round(21 * k)), int(round(24 * k))), "level": int(level)})


#: keypoints of the fingers (everything distal of the MCPs and thumb MCP)
FINGER_KEYPOINTS = np.array([3, 4, 6, 7, 8, 10, 11, 12, 14, 15, 16, 18, 19, 20])
#: the fingers' bones as keypoint pairs (thumb from its MCP, the others from theirs)
FINGER_BONES = np.array([(2, 3), (3, 4), (5, 6), (6, 7), (7, 8), (9, 10), (10, 11), (11, 12),
                         (13, 14), (14, 15), (15, 16), (17, 18), (18, 19), (19, 20)])
OCCLUDER_GAP = 0.15  # metres in front of the hand


def finger_samples(keypoints: np.ndarray, per_bone: int = 10) -> np.ndarray:
    """(..., 21, 3) keypoints -> (..., 14 * per_bone, 3) points evenly along the finger bones."""
    t = (np.arange(per_bone) + 0.5) / per_bone
    a = keypoints[..., FINGER_BONES[:, 0], :]
    b = keypoints[..., FINGER_BONES[:, 1], :]
    pts = a[..., None, :] + t[:, None] * (b - a)[..., None, :]
    return pts.reshape(keypoints.shape[:-2] + (-1, 3))


def _finger_occluder(anatomy: Anatomy, hand: HandPose, level: int):
    """A thin box between camera and hand covering ``level``/6 of the fingers from the tips down.

    The fingers point up in the image (-y). Points evenly spaced along the
    finger bones (MCP to tip, over all frames) are projected to normalised
    image rows y/z; the box's lower edge is the ``level``/6 quantile of those
    rows (beyond the lowest at level 6), so it hides about that fraction of
    the fingers' length; it spans the hand's width with a margin, at
    ``OCCLUDER_GAP`` in front of the hand.
    """
    from .kinematics import pose_keypoints
    from .objects import box

    kp = pose_keypoints(anatomy, hand)                     # (F, 21, 3)
    pts = finger_samples(kp)
    v = pts[..., 1] / pts[..., 2]
    u = pts[..., 0] / pts[..., 2]
    v_top, v_base = float(v.min()), float(v.max())
    span = v_base - v_top
    v_edge = v_base + 0.05 * span if level == 6 else float(np.quantile(v, level / 6.0))
    u0, u1 = float(u.min()) - 0.3 * span, float(u.max()) + 0.3 * span
    v0 = v_top - 0.5 * span
    depth = float(kp[..., 2].min()) - OCCLUDER_GAP
    # the box in the camera frame, its front face at ``depth``, 5 mm thick
    size = ((u1 - u0) * depth, (v_edge - v0) * depth, 0.005)
    centre = (0.5 * (u0 + u1) * depth, 0.5 * (v0 + v_edge) * depth, depth + 0.0025)
    vertices, faces = box(size, centre)
    poses = np.broadcast_to(np.eye(4), (len(hand), 4, 4)).copy()
    return vertices, faces, poses


def make_scenario(name: str, frames: int | None = None, anatomy: Anatomy | None = None, seed: int = 0,
                  occlusion_level: int = 0, **options) -> Scenario:
    """The scripted scenario ``name`` (one of SCENARIO_NAMES); see the module docstring.

    frames : number of frames (the timeline scales), default DEFAULT_FRAMES[name]
    anatomy : the hand (default: ``default_anatomy()``, a right hand)
    options : ``cup="cup_big" | "cup_medium" | "cup_tiny"``, ``handle_fingers=1 | 2`` and
        ``grip_variation=True`` for the cup scenario,
        ``digits="0123"`` for the phone, ``color=`` (a palette name or rgb) of the
        cup, the phone's body and lid or the camera's body
    """
    if name not in SCENARIO_NAMES:
        raise InvalidInputError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIO_NAMES)}")
    anatomy = default_anatomy() if anatomy is None else anatomy
    if not isinstance(anatomy, Anatomy):
        raise InvalidInputError(f"anatomy must be an Anatomy, not {type(anatomy).__name__}")
    frames = DEFAULT_FRAMES[name] if frames is None else int(frames)
    if frames < 10:
        raise InvalidInputError(f"scenario {name!r} needs at least 10 frames, not {frames}")
    rng = np.random.default_rng(seed)
    left = anatomy.side == "left"
    if left and name not in ("fist", "occlusion"):
        raise InvalidInputError(f"scenario {name!r} is scripted for a right hand; "
                                "give a right anatomy (left hands: fist and occlusion only)")
    work = anatomy.mirrored() if left else anatomy
    if name == "fist":
        scenario = _fist(frames, work, rng)
    elif name == "occlusion":
        scenario = _occlusion(frames, work, rng, occlusion_level)
    elif name == "cup":
        scenario = _cup_scenario(frames, work, rng, occlusion_level=occlusion_level, **options)
    else:
        if occlusion_level:
            raise InvalidInputError(f"scenario {name!r} has no occlusion levels (the occlusion and cup "
                                    f"scenarios have)")
        scenario = _OBJECT_SCENARIOS[name](frames, work, rng, **options)
    if left:
        scenario = _mirror(scenario, anatomy)
    return scenario


def _mirror(scenario: Scenario, anatomy: Anatomy) -> Scenario:
    """The mirror image (camera x -> -x) of a right-hand scenario without objects."""
    from .kinematics import mirror_pose

    m = np.diag([-1.0, 1.0, 1.0, 1.0])
    occluders = [(v * np.array([-1.0, 1.0, 1.0]), f[:, ::-1].copy(), m @ p @ m)
                 for v, f, p in scenario.occluders]
    return Scenario(scenario.name, scenario.fps, anatomy, anatomy.side, mirror_pose(scenario.hand),
                    occluders=occluders, events=scenario.events)


# =====================================================================================
# grasps (authored with core.grasping_tools, cached per object and anatomy)
# =====================================================================================
_GRASP_CACHE: dict = {}
AUTHOR_NFEV = 30

#: grips authored for the default hand by ``python -m core.scenarios --author``
#: (palm: the top 3 rows of the palm pose in the object frame; angles: degrees)
AUTHORED: dict = {
    "cup_big": {"palm": [0.132949, -0.141681, 0.980944, 0.059323, -0.025592, -0.989891, -0.139505, 0.121895, 0.990792, -0.006557, -0.135231, 0.042326],
               "angles": [-9.887, 1.624, 0.000, 18.987, 0.000, 0.000, -17.766, 0.000, 0.000, 4.581, -8.004, 0.000, 71.959, 0.000, 0.000, 76.146, 0.000, 0.000, 8.779, -13.672, 0.000, 81.801, 0.000, 0.000, 79.866, 0.000, 0.000, 40.000, 0.000, 0.000, 90.000, 0.000, 0.000, 60.000, 0.000, 0.000, 45.000, 0.000, 0.000, 90.000, 0.000, 0.000, 60.000, 0.000, 0.000]},
    "cup_medium": {"palm": [0.150398, -0.103852, 0.983156, 0.058604, 0.012518, -0.994187, -0.106932, 0.120126, 0.988546, 0.028390, -0.148224, 0.042393],
               "angles": [-9.738, 6.327, 0.000, 27.090, 0.000, 0.000, -21.813, 0.000, 0.000, -0.462, 3.916, 0.000, 79.141, 0.000, 0.000, 92.704, 0.000, 0.000, 3.769, -3.185, 0.000, 97.858, 0.000, 0.000, 94.071, 0.000, 0.000, 40.000, 0.000, 0.000, 90.000, 0.000, 0.000, 60.000, 0.000, 0.000, 45.000, 0.000, 0.000, 90.000, 0.000, 0.000, 60.000, 0.000, 0.000]},
    "cup_tiny": {"palm": [0.284354, -0.189256, 0.939854, 0.062211, 0.107713, -0.967809, -0.227474, 0.114392, 0.952649, 0.165917, -0.254815, 0.019095],
               "angles": [3.865, 5.582, 0.000, -6.962, 0.000, 0.000, 14.876, 0.000, 0.000, 5.759, 3.209, 0.000, 85.098, 0.000, 0.000, 47.808, 0.000, 0.000, 50.000, 0.000, 0.000, 95.000, 0.000, 0.000, 60.000, 0.000, 0.000, 55.000, 0.000, 0.000, 95.000, 0.000, 0.000, 60.000, 0.000, 0.000, 60.000, 0.000, 0.000, 95.000, 0.000, 0.000, 60.000, 0.000, 0.000]},
    "phone": {"palm": [0.443851, -0.165126, -0.880755, 0.041122, 0.402617, 0.914830, 0.031382, -0.078338, 0.800560, -0.368536, 0.472531, 0.000330],
               "angles": [-17.703, -53.156, 0.000, 65.387, 0.000, 0.000, 93.927, 0.000, 0.000, 56.479, 19.346, 0.000, 56.911, 0.000, 0.000, 52.080, 0.000, 0.000, 66.003, 4.429, 0.000, 79.990, 0.000, 0.000, 26.257, 0.000, 0.000, 81.067, -8.268, 0.000, 68.561, 0.000, 0.000, 19.820, 0.000, 0.000, 60.000, 0.000, 0.000, 70.000, 0.000, 0.000, 40.000, 0.000, 0.000]},
    "camera": {"palm": [0.042602, -0.085828, 0.995399, -0.071474, 0.222304, -0.970513, -0.093196, 0.109067, 0.974046, 0.225252, -0.022266, 0.006424],
               "angles": [-6.247, -33.551, 0.000, 43.112, 0.000, 0.000, -0.079, 0.000, 0.000, 14.600, -16.256, 0.000, 75.962, 0.000, 0.000, 11.796, 0.000, 0.000, 10.324, 3.174, 0.000, 78.959, 0.000, 0.000, 13.135, 0.000, 0.000, 12.148, 2.636, 0.000, 71.735, 0.000, 0.000, 19.629, 0.000, 0.000, 42.607, -0.000, 0.000, 88.514, 0.000, 0.000, 50.014, 0.000, 0.000]},
    "pestle": {"palm": [-0.014463, 0.186859, -0.982280, 0.027204, -0.020477, 0.982122, 0.187130, -0.079858, 0.999686, 0.022821, -0.010378, 0.114562],
               "angles": [-11.632, -38.751, 0.000, 50.259, 0.000, 0.000, 46.190, 0.000, 0.000, 48.622, 15.408, 0.000, 84.475, 0.000, 0.000, 26.572, 0.000, 0.000, 56.258, 9.549, 0.000, 90.005, 0.000, 0.000, 29.558, 0.000, 0.000, 51.842, 5.985, 0.000, 88.016, 0.000, 0.000, 31.161, 0.000, 0.000, 48.529, 3.709, 0.000, 61.824, 0.000, 0.000, 30.451, 0.000, 0.000]},
}


def _anatomy_key(anatomy: Anatomy) -> tuple:
    return (anatomy.rest_keypoints.tobytes(), anatomy.thickness.tobytes(), anatomy.side)


def _cached(key, anatomy, make):
    full = (key, _anatomy_key(anatomy))
    if full not in _GRASP_CACHE:
        if len(_GRASP_CACHE) > 256:
            _GRASP_CACHE.clear()
        _GRASP_CACHE[full] = make()
    return _GRASP_CACHE[full]


def _default_key() -> tuple:
    return _anatomy_key(default_anatomy())


#: grips being refined from their stored poses (``author_defaults(refine=True)``)
_REFINING: set = set()
#: (metres, degrees): the palm regulariser of a refined grip (``author_pose``'s palm_sigma)
REFINE_PALM_SIGMA = (0.001, 1.0)


def _measures_stored(name: str, anatomy: Anatomy) -> bool:
    """Whether grip ``name`` of ``anatomy`` is the stored pose, measured and not optimised."""
    return name in AUTHORED and name not in _REFINING and _anatomy_key(anatomy) == _default_key()


def _stored_pose(name: str):
    """The authored pose of the default hand for grip ``name`` (palm, angles), or None."""
    entry = AUTHORED.get(name)
    if entry is None:
        return None
    palm = np.eye(4)
    palm[:3, :] = np.asarray(entry["palm"], float).reshape(3, 4)
    u, _, vt = np.linalg.svd(palm[:3, :3])      # re-orthonormalise the rounded rotation
    palm[:3, :3] = u @ vt
    return palm, np.radians(np.asarray(entry["angles"], float).reshape(N_JOINTS, 3))


def _retargeted_palm(anatomy: Anatomy, stored, contacts) -> np.ndarray:
    """Palm pose that puts ``anatomy``'s contact fingers (same joint angles) where the
    default hand's were: a rigid fit of their distal keypoints (the retargeting rule of
    hand-model.md, fingertips kept)."""
    from .handmodel import SEGMENT_KEYPOINTS
    from .kinematics import pose_keypoints
    from .transforms import rigid_fit

    palm, angles = stored
    idx = set()
    for c in contacts:
        s_ = SEGMENT_NAMES.index(c.segment)
        idx.update(int(k) for k in SEGMENT_KEYPOINTS[s_])
        if s_ > 0:
            idx.add(int(SEGMENT_KEYPOINTS[s_ - 1, 0]) if s_ % 3 != 1 else int(SEGMENT_KEYPOINTS[s_, 0]))
    idx = sorted(idx)
    target = pose_keypoints(default_anatomy(), HandPose(palm, angles))[idx]
    local = pose_keypoints(anatomy, HandPose(np.eye(4), angles))[idx]
    return rigid_fit(local, target)


def _author(name, anatomy, obj, contacts, palm0, a0, articulation=None, free_joints=None, **kw):
    """Author a grip: the stored pose for the default hand (measured, not re-optimised);
    for another hand the stored pose refined on that hand; else optimised from (palm0, a0)."""
    from .grasping_tools import author_pose, evaluate_pose

    stored = _stored_pose(name)
    if _measures_stored(name, anatomy):
        result = evaluate_pose(anatomy, obj, HandPose(*stored), contacts, articulation)
    elif stored is not None and _anatomy_key(anatomy) == _default_key():
        # the default hand's stored grip, not measured: it is being refined in place (_REFINING),
        # the palm held near its stored place, so the grip changes only where a term it did not
        # have asks (a loose palm let the camera's grip slide 14.5 mm)
        result = author_pose(anatomy, obj, contacts, stored[0], stored[1], articulation=articulation,
                             free_joints=free_joints, rounds=2, max_nfev=AUTHOR_NFEV, model="both",
                             palm_sigma=REFINE_PALM_SIGMA, **kw)
    elif stored is not None:
        palm = _retargeted_palm(anatomy, stored, contacts)
        result = author_pose(anatomy, obj, contacts, palm, stored[1], articulation=articulation,
                             free_joints=free_joints, rounds=1, max_nfev=12, model="both", **kw)
    else:
        result = author_pose(anatomy, obj, contacts, palm0, a0, articulation=articulation,
                             free_joints=free_joints, rounds=2, max_nfev=AUTHOR_NFEV, model="both", **kw)
    result.info["contacts"] = contacts
    return result


def _palm_from_axes(x_axis, y_axis, anchor_point, anchor_keypoint, anatomy):
    """Palm pose whose +X, +Y are the given object-frame axes (Z = X x Y) with
    the rest keypoint ``anchor_keypoint`` at ``anchor_point``."""
    y = np.asarray(y_axis, float) / np.linalg.norm(y_axis)
    x = np.asarray(x_axis, float)
    x = x - np.dot(x, y) * y
    x /= np.linalg.norm(x)
    r = np.stack([x, y, np.cross(x, y)], axis=1)
    return make_transform(r, np.asarray(anchor_point, float) - r @ anatomy.rest_keypoints[anchor_keypoint])


def cup_handle_fingers(cup) -> int:
    """The default number of fingers through a cup's handle: 2, 1 for the tiny handle."""
    return 2 if cup.info["handle_opening_height"] > 0.03 else 1


#: the cup whose two-finger grasp is carried over to every other two-finger handle
CUP_GRASP_REFERENCE = "cup_big"
#: metres: how far a carried grasp's contacts may slide from their carried places
CUP_CARRY_TOLERANCE = 0.003
#: degrees: a carried grasp whose palm, held, takes a joint farther than this past its soft
#: range (kinematics.limit_excess; one sigma of the soft-limit penalty) is solved again
#: with the palm free but regularised (CUP_CARRY_PALM_SIGMA)
CUP_CARRY_STRAIN_DEG = 10.0
#: (metres, degrees): the scales of the regulariser pulling such a grasp's palm toward its
#: carried place (core.grasping_tools.author_pose's palm_sigma)
CUP_CARRY_PALM_SIGMA = (0.002, 2.0)


def cup_handle_anchor(cup) -> np.ndarray:
    """(3,) object frame, metres: the point of the handle a carried grasp's palm keeps its
    place to, the centre of the handle's opening (half-way from the wall to the outer bar's
    inner side, at the handle's centre height; the object's ``handle_opening`` feature).
    The two fingers pass through the opening; near the wall (the same on every cup) their
    proximal phalanges keep their place, around the outer bar their tips move with it, and
    the opening's centre splits the difference (measured in the module docstring)."""
    r, t = cup.info["radius"], cup.info["handle_tube_radius"]
    sx = cup.info["handle_semi_axes"][0]
    return np.array([r + 0.5 * (sx - t), 0.0, cup.info["handle_centre_z"]])


def cup_handle_map(points, source, target) -> np.ndarray:
    """(..., 3) object-frame points about ``source``'s handle -> the corresponding points
    about ``target``'s: the distance out from the wall scaled by the ratio of the handles'
    horizontal semi-axes (centreline), the height from the handle's centre by the vertical
    ones, y (across the handle) kept. Maps a contact place on one handle to its counterpart
    on the other (within the tube radii's difference, 0.5 mm for the cups)."""
    q = np.array(points, dtype=float)
    (sx0, sz0), (sx1, sz1) = source.info["handle_semi_axes"], target.info["handle_semi_axes"]
    q[..., 0] = target.info["radius"] + (q[..., 0] - source.info["radius"]) * (sx1 / sx0)
    q[..., 2] = target.info["handle_centre_z"] + (q[..., 2] - source.info["handle_centre_z"]) * (sz1 / sz0)
    return q


def _carried_cup_grasp(cup, anatomy: Anatomy, name: str):
    """The two-finger grasp of ``cup`` carried over from the same hand's grasp of the
    reference cup (CUP_GRASP_REFERENCE): the palm moved by the handles' anchors
    (:func:`cup_handle_anchor`) and held there, the joint angles the reference's as start
    and prior, each contact's target its place on the reference mapped by
    :func:`cup_handle_map` (tolerance CUP_CARRY_TOLERANCE); thumb, index and middle adapt
    to the handle (e.g. the two fingers come closer in a lower opening). If the held palm
    leaves a joint more than CUP_CARRY_STRAIN_DEG past its soft range, solved again with
    the palm free, regularised toward its carried place (CUP_CARRY_PALM_SIGMA); the result's
    ``info["held_strain_deg"]`` is that held excess (degrees). For the default hand the
    stored pose (AUTHORED) is measured instead of optimised."""
    from dataclasses import replace

    from .grasping_tools import author_pose, cached_hand_mesh, evaluate_pose, surface_vertex
    from .handmesh import skin_vertices
    from .kinematics import forward_kinematics, limit_excess
    from .objects import make_object

    ref_cup = make_object(CUP_GRASP_REFERENCE)
    ref = cup_grasp(ref_cup, anatomy, 2)
    mesh = cached_hand_mesh(anatomy)
    skin = skin_vertices(mesh, anatomy, forward_kinematics(anatomy, ref.pose))
    contacts = [replace(c, target=cup_handle_map(skin[surface_vertex(mesh, anatomy, c.segment, c.where)],
                                                 ref_cup, cup),
                        tolerance=CUP_CARRY_TOLERANCE)
                for c in ref.info["contacts"]]
    stored = _stored_pose(name)
    if _measures_stored(name, anatomy):
        result = evaluate_pose(anatomy, cup, HandPose(*stored), contacts)
    else:
        palm = _translated(ref.pose.palm, cup_handle_anchor(cup) - cup_handle_anchor(ref_cup))
        solve = dict(free_joints=_free_dofs("thumb", "index", "middle"), rounds=2, max_nfev=AUTHOR_NFEV,
                     model="both", prior_angles=ref.pose.angles)
        result = author_pose(anatomy, cup, contacts, palm, ref.pose.angles, move_palm=False, **solve)
        strain = float(np.degrees(np.abs(limit_excess(result.pose.angles, anatomy.side)).max()))
        result.info["held_strain_deg"] = strain
        if strain > CUP_CARRY_STRAIN_DEG:
            # the fingers cannot reach the carried contacts within their soft ranges from
            # the held palm (measured: the middle DIP 13-19 degrees past for five of seven
            # hands): let the palm give a few millimetres and degrees instead
            given = author_pose(anatomy, cup, contacts, palm, ref.pose.angles, move_palm=True,
                                palm_sigma=CUP_CARRY_PALM_SIGMA, **solve)
            given.info["held_strain_deg"] = strain
            result = given
    result.info["contacts"] = contacts
    return result


def cup_grasp(cup, anatomy: Anatomy, handle_fingers: int | None = None):
    """The handle grasp of a cup (object frame): index and middle through the handle
    (index only for the tiny handle), hooked around its outer bar, the thumb's pad on
    top of the handle. Returns a GraspResult.

    handle_fingers : None (the cup's default, :func:`cup_handle_fingers`), 1 or 2. A
        grasp other than the default has no stored pose and is optimised from the
        designed start (thesis figure 5.17: a large hand holds the medium handle with
        one finger).

    A default two-finger grasp of a cup other than CUP_GRASP_REFERENCE is that cup's
    grasp carried over (:func:`_carried_cup_grasp`, the module docstring)."""
    from .grasping_tools import Contact

    default = cup_handle_fingers(cup)
    fingers = default if handle_fingers is None else int(handle_fingers)
    if fingers not in (1, 2):
        raise InvalidInputError(f"handle_fingers must be 1 or 2, not {handle_fingers!r}")
    name = cup.name if fingers == default else f"{cup.name}:{fingers}_fingers"
    if fingers == 2 == default and cup.name != CUP_GRASP_REFERENCE:
        return _cached(("cup", name), anatomy, lambda: _carried_cup_grasp(cup, anatomy, name))

    def make():
        r, t = cup.info["radius"], cup.info["handle_tube_radius"]
        sx, sz = cup.info["handle_semi_axes"]
        zc = cup.info["handle_centre_z"]
        xb = r + sx
        two = fingers == 2
        half = 0.5 * anatomy.thickness[4]
        z_index = zc + sz - t - half if two else zc
        # palm: radial side (+X) up, fingers along -Y through the handle, palmar toward +X
        palm0 = _palm_from_axes((0, 0, 1), (0, -1, 0), (xb - t - half, 0.030, z_index), 5, anatomy)
        a0 = hand_angles(thumb=((0, -10, 0), (0, 0, 0), (10, 0, 0)), index=(5, 0, 85, 70),
                         middle=(5, 0, 85, 70) if two else (50, 0, 95, 60),
                         ring=(40, 0, 90, 60) if two else (55, 0, 95, 60),
                         little=(45, 0, 90, 60) if two else (60, 0, 95, 60))
        hook = Contact("index_dp", np.array([xb + 0.004, -0.006, z_index]), tolerance=0.006) if two else \
            Contact("index_ip", np.array([xb, -t, z_index]), tolerance=0.006)
        # the thumb's pad on top of the handle, at least 20 mm out from the wall: nearer, its
        # tip reaches over the rim of a low handle (the medium cup's rim went 8 mm into the pad)
        thumb_x = max(xb - 0.010, r + 0.020)
        contacts = [hook,
                    Contact("thumb_dp", np.array([thumb_x, 0.006, zc + sz + t]), tolerance=0.008)]
        if two:
            contacts.append(Contact("middle_dp", np.array([xb + 0.004, -0.006, z_index - 2 * half]),
                                    tolerance=0.006))
        # ring and little stay curled below the handle (held, not optimised)
        free = _free_dofs("thumb", "index", "middle")
        return _author(name, anatomy, cup, contacts, palm0, a0, free_joints=free)

    return _cached(("cup", name), anatomy, make)


def _free_dofs(*fingers) -> np.ndarray:
    """(15, 3) mask of the flexion and abduction DoFs of ``fingers``."""
    from .handmodel import JOINT_HAS_DOF

    mask = np.zeros((N_JOINTS, 3), bool)
    for f in fingers:
        for j in _FINGER_JOINTS[f]:
            mask[j, :2] = JOINT_HAS_DOF[j, :2]
    return mask


def _straightened(angles: np.ndarray, anatomy: Anatomy, fingers=("index", "middle"), keep_mcp=True) -> np.ndarray:
    """(15, 3) radians: ``angles`` with the PIP and DIP joints of ``fingers`` nearly straight
    (5 degrees; the MCPs' flexion too unless ``keep_mcp``). Fingers that converge in a grip
    (two fingers turned toward each other in a low handle) would cross at their tips once
    straight, so their MCP abductions are then turned apart, as little as keeps every pair of
    phalanges FINGER_CLEARANCE_SHARE of their radii apart (``_abducted_apart``)."""
    out = angles.copy()
    for f in fingers:
        m, p, d = _FINGER_JOINTS[f]
        out[p, 0] = np.radians(5.0)
        out[d, 0] = np.radians(5.0)
        if not keep_mcp:
            out[m, 0] = 0.0
    return _abducted_apart(out, anatomy, fingers)


def _abducted_apart(angles: np.ndarray, anatomy: Anatomy, fingers) -> np.ndarray:
    """(15, 3) radians: ``angles`` with the MCP abductions of ``fingers`` changed least (least
    squares, 10 degrees a sigma) so that no two digits' phalanges come closer than
    FINGER_CLEARANCE_SHARE of their radii summed (the clearance residual of
    ``core.grasping_tools.author_pose``); unchanged where they already keep it."""
    from scipy.optimize import least_squares

    from .grasping_tools import clearance_residuals
    from .kinematics import forward_kinematics

    joints = [_FINGER_JOINTS[f][0] for f in fingers]

    def posed(x):
        out = angles.copy()
        out[joints, 1] = x
        return out

    def clearance(x):
        return clearance_residuals(anatomy, forward_kinematics(anatomy, HandPose(np.eye(4), posed(x))))

    def residuals(x):
        return np.concatenate([clearance(x), (x - angles[joints, 1]) / np.radians(10.0)])

    x0 = angles[joints, 1].copy()
    if clearance(x0).max() == 0.0:
        return angles
    return posed(least_squares(residuals, x0, method="trf", x_scale="jac", diff_step=1e-4).x)


def _translated(pose: np.ndarray, offset) -> np.ndarray:
    out = pose.copy()
    out[:3, 3] += np.asarray(offset, float)
    return out


def _camera_looking_at(target, direction, distance):
    """(4, 4) world -> camera for a camera at target + distance * direction looking at
    target, image up toward world +Z."""
    from .transforms import invert_transform

    d = np.asarray(direction, float) / np.linalg.norm(direction)
    position = np.asarray(target, float) + distance * d
    cam_to_world = make_transform(look_rotation(-d, (0.0, 0.0, 1.0)), position)
    return invert_transform(cam_to_world)


#: grip_variation of the cup scenario: the largest slide of the grip along the handle
#: (metres, at the outer bar) and swivel of the hand about the bar (radians)
CUP_GRIP_SLIDE = 0.003
CUP_GRIP_SWIVEL = np.radians(5.0)


def cup_grip_variation(cup, rng) -> np.ndarray:
    """(4, 4) object-frame rigid motion of a varied cup grip, drawn from ``rng``: the hand
    slides along the handle (a turn about the handle ring's centre, Y axis, by up to
    CUP_GRIP_SLIDE at the outer bar) and swivels about the outer bar (a vertical axis
    through it, up to CUP_GRIP_SWIVEL). Both keep the fingers' hook on the bar: the
    ring's curvature there differs from the turn's by less than 0.1 mm over the slide."""
    r, zc = cup.info["radius"], cup.info["handle_centre_z"]
    sx = cup.info["handle_semi_axes"][0]
    slide = rng.uniform(-1.0, 1.0) * CUP_GRIP_SLIDE / sx
    swivel = rng.uniform(-1.0, 1.0) * CUP_GRIP_SWIVEL
    centre = np.array([r, 0.0, zc])
    bar = np.array([r + sx, 0.0, zc])
    turn = make_transform(_rot_y(slide), centre - _rot_y(slide) @ centre)
    spin = make_transform(_rot_z(swivel), bar - _rot_z(swivel) @ bar)
    return turn @ spin


#: the segments an occluder covers at each occlusion level of the cup scenario
CUP_OCCLUDED_SEGMENTS = {1: ("middle_dp",), 2: ("index_dp", "middle_dp"),
                         3: ("index_ip", "index_dp", "middle_ip", "middle_dp")}


def _segment_occluder(anatomy: Anatomy, hand: HandPose, segments, margin: float = 0.004):
    """A thin box between camera and hand that follows ``segments`` (names) on every frame.

    Per frame the segments' bones (8 points each) are projected to normalised image coordinates
    (x/z, y/z); the box, parallel to the image at ``OCCLUDER_GAP`` in front of the nearest of
    them, is moved (translated only) so that it covers their bounding box. Its size is the
    largest such box over the frames, grown by ``margin`` metres. Returns (vertices, faces,
    poses (F, 4, 4)) like the occlusion scenario's occluder.
    """
    from .handmodel import SEGMENT_KEYPOINTS
    from .kinematics import pose_keypoints
    from .objects import box

    kp = pose_keypoints(anatomy, hand)                                     # (F, 21, 3)
    t = np.linspace(0.0, 1.0, 8)[:, None]
    pts = np.concatenate([kp[:, None, a] + t * (kp[:, None, b] - kp[:, None, a])
                          for a, b in (SEGMENT_KEYPOINTS[SEGMENT_NAMES.index(n)] for n in segments)],
                         axis=1)                                           # (F, P, 3)
    u, v = pts[..., 0] / pts[..., 2], pts[..., 1] / pts[..., 2]
    depth = pts[..., 2].min(axis=1) - OCCLUDER_GAP                         # (F,) the box's front face
    width = (u.max(axis=1) - u.min(axis=1)) * depth
    height = (v.max(axis=1) - v.min(axis=1)) * depth
    grow = 2.0 * margin * depth / pts[..., 2].min(axis=1)
    centres = np.stack([0.5 * (u.max(axis=1) + u.min(axis=1)) * depth,
                        0.5 * (v.max(axis=1) + v.min(axis=1)) * depth, depth + 0.0025], axis=1)
    vertices, faces = box((float((width + grow).max()), float((height + grow).max()), 0.005), (0.0, 0.0, 0.0))
    poses = np.broadcast_to(np.eye(4), (len(hand), 4, 4)).copy()
    poses[:, :3, 3] = centres
    return vertices, faces, poses


def _cup_scenario(frames, anatomy, rng, cup="cup_big", color=None, handle_fingers=None,
                  grip_variation=False, occlusion_level=0):
    from .objects import CUP_SPECS, make_object

    if cup not in CUP_SPECS:
        raise InvalidInputError(f"unknown cup {cup!r}; choose one of {', '.join(CUP_SPECS)}")
    model = make_object(cup, color)
    grasp = cup_grasp(model, anatomy, handle_fingers)
    g_palm, g_angles = grasp.pose.palm, grasp.pose.angles
    variation = cup_grip_variation(model, rng) if grip_variation else np.eye(4)
    g_palm = variation @ g_palm
    fingers = ("index", "middle")
    straight = _straightened(g_angles, anatomy, fingers)
    relaxed = hand_angles(thumb=((10, -20, 0), (10, 0, 0), (10, 0, 0)), index=(15, 0, 15, 10),
                          middle=(18, 0, 18, 10), ring=(20, 0, 20, 10), little=(22, 0, 22, 10))
    back = -g_palm[:3, 1]          # palm -Y: out of the handle, the way the fingers came in
    pre = _translated(g_palm, 0.10 * back)
    far = _translated(g_palm, 0.16 * back + np.array([0.04, 0.0, 0.03]))
    n0 = 180
    k = (frames - 1) / (n0 - 1)
    hand_keys = [(0, far, relaxed), (25, pre, straight), (45, g_palm, straight), (75, g_palm, g_angles),
                 (134, g_palm, g_angles), (164, g_palm, straight), (179, pre, straight)]
    lift = make_transform(_rot_y(np.radians(-6.0)), (0.0, 0.0, 0.08))
    cup_keys = [(0, np.eye(4)), (80, np.eye(4)), (102, lift), (108, lift), (130, np.eye(4)), (179, np.eye(4))]
    palm_obj = keyframe_poses(_scaled_keys([(f, p) for f, p, _ in hand_keys], k), frames)
    angles = keyframe_values(_scaled_keys([(f, a) for f, _, a in hand_keys], k), frames)
    table_obj = keyframe_poses(_scaled_keys(cup_keys, k), frames)
    world_cam = _camera_looking_at((0.05, 0.0, 0.06), (0.45, -0.75, 0.5), 0.55)
    object_pose = world_cam @ table_obj
    palm = object_pose @ palm_obj
    events = {"grasp": (int(np.ceil(75 * k)), int(np.floor(134 * k))),
              "lifted": (int(np.ceil(80 * k)), int(np.floor(130 * k))),
              "top": (int(np.ceil(102 * k)), int(np.floor(108 * k))),
              "grasp_result": grasp}
    if grip_variation:
        events["grip_variation"] = variation     # object frame: held palm = variation @ grasp palm
    hand = HandPose(palm, angles)
    occluders = []
    if occlusion_level:
        if occlusion_level not in CUP_OCCLUDED_SEGMENTS:
            raise InvalidInputError(f"the cup scenario has occlusion levels 0-{max(CUP_OCCLUDED_SEGMENTS)}, "
                                    f"not {occlusion_level!r}")
        occluders.append(_segment_occluder(anatomy, hand, CUP_OCCLUDED_SEGMENTS[occlusion_level]))
        events["level"] = int(occlusion_level)
    return Scenario("cup", FPS, anatomy, anatomy.side, hand, object=model, object_pose=object_pose,
                    articulation=None, occluders=occluders, events=events)


def _thumb_ik(anatomy, obj, grip_palm, grip_angles, target, articulation=None, start=None,
              on_surface=True, parts=None, nfev=20):
    """Thumb angles that put the thumb tip keypoint at ``target`` (object frame), the rest
    of the hand fixed; the thumb kept out of the object."""
    from .grasping_tools import Contact, author_pose

    start = grip_angles if start is None else start
    contact = Contact("thumb_dp", np.asarray(target, float), tolerance=0.0008, on_surface=on_surface,
                      point="keypoint")
    result = author_pose(anatomy, obj, [contact], grip_palm, start, articulation=articulation,
                         free_joints=_free_dofs("thumb"), move_palm=False, parts=parts,
                         max_nfev=nfev, prior_angles=grip_angles, model="capsule")
    return result


def _finger_ik(anatomy, obj, palm, angles, finger, target, articulation=None, on_surface=True, nfev=20,
               where="pad", point="skin", parts=None):
    from .grasping_tools import Contact, author_pose

    contact = Contact(f"{finger}_dp", np.asarray(target, float), tolerance=0.001, on_surface=on_surface,
                      where=where, point=point)
    free = _free_dofs(finger)
    free[:, 1] = False          # flexion only: the finger lifts, it does not swing aside
    return author_pose(anatomy, obj, [contact], palm, angles, articulation=articulation,
                       free_joints=free, move_palm=False, parts=parts,
                       max_nfev=nfev, prior_angles=angles, model="capsule")


# -- the phone -------------------------------------------------------------------------
PHONE_HOVER = 0.007   # thumb tip above a key between presses, metres


def phone_grip(phone, anatomy: Anatomy):
    """The phone lying in the palm, index to ring fingers' pads on its left (-X) side
    face, the palm under its back, the thumb's tip on key 5 (object frame)."""
    from .grasping_tools import Contact

    def make():
        wx = phone.info["size_closed"][0]
        tb = phone.info["body_thickness"]
        # fingers across the phone toward -X (and a little toward the hinge), palmar up
        y_axis = np.array([-1.0, PHONE_GRIP_SLANT, 0.0])
        x_axis = np.cross(y_axis, [0.0, 0.0, 1.0])
        palm0 = _palm_from_axes(x_axis, y_axis, (-0.5 * wx + 0.004, -0.012, -0.016), 9, anatomy)
        a0 = hand_angles(thumb=((20, -30, 0), (20, 0, 0), (20, 0, 0)),
                         index=(50, 0, 60, 30), middle=(50, 0, 60, 30), ring=(50, 0, 60, 30),
                         little=(60, 0, 70, 40))
        side = -0.5 * wx
        contacts = [Contact("index_dp", np.array([side, 0.004, 0.5 * tb]), tolerance=0.008),
                    Contact("middle_dp", np.array([side, -0.014, 0.5 * tb]), tolerance=0.008),
                    Contact("ring_dp", np.array([side, -0.031, 0.5 * tb]), tolerance=0.008),
                    Contact("palm", PHONE_PALM_TARGET, tolerance=0.02),
                    Contact("thumb_dp", phone.features["key_5"] + (0, 0, 0.0005), tolerance=0.001,
                            on_surface=False, point="keypoint")]
        return _author("phone", anatomy, phone, contacts, palm0, a0, articulation={"lid": PHONE_OPEN_STATE})

    return _cached(("phone_grip",), anatomy, make)


PHONE_GRIP_SLANT = 0.35
PHONE_PALM_TARGET = np.array([0.004, -0.02, 0.0])
PHONE_OPEN_STATE = 2.8
PHONE_PUSH = 0.20      # radians of lid the thumb pushes; the lid then swings open alone (a flick)


def _side_offset(lid: float) -> np.ndarray:
    """Just outside the lid's right side face (the hinge turns about X, so +X stays +X)."""
    return np.array([0.0012, 0.0, 0.0])


def _lifted_thumb(anatomy, palm, pressed, height):
    """The pressing pose with the thumb lifted off the key (its MCP and IP extended
    in the ratio 1 : 2) until its tip is at ``height`` (object frame z)."""
    lift = np.zeros((N_JOINTS, 3))
    _, m, i = _FINGER_JOINTS["thumb"]
    lift[m, 0], lift[i, 0] = np.radians([-10.0, -20.0])
    return _lifted_until(anatomy, palm, pressed, lift, 4, height)


def _lifted_until(anatomy, palm, pressed, lift, tip: int, height: float) -> np.ndarray:
    """``pressed + u * lift`` (joint angles (15, 3), radians) with u in [0, 3] found by bisection so that
    keypoint ``tip`` is at ``height`` (object frame z, metres); the tip rises as u grows."""
    from .kinematics import pose_keypoints

    def tip_z(u):
        return pose_keypoints(anatomy, HandPose(palm, pressed + u * lift))[tip, 2]

    lo, hi = 0.0, 3.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if tip_z(mid) < height else (lo, mid)
    return pressed + 0.5 * (lo + hi) * lift


def _phone_scenario(frames, anatomy, rng, digits=None, color=None):
    from .objects import make_object

    phone = make_object("phone", color)
    if digits is None:
        digits = "".join(str(d) for d in rng.integers(0, 10, size=6))
    digits = str(digits)
    if not digits or any(c not in "0123456789" for c in digits):
        raise InvalidInputError(f"digits must be a string of 0-9, not {digits!r}")
    grip = phone_grip(phone, anatomy)
    palm_o = grip.pose.palm                 # palm in the phone's frame (constant: the phone is held)
    base = grip.pose.angles

    def thumb(target, lid, on_surface=True, key=None, start=None):
        return _cached(("phone_thumb", key or tuple(np.round(target, 5)), round(lid, 4)), anatomy,
                       lambda: _thumb_ik(anatomy, phone, palm_o, base, target, {"lid": lid},
                                         on_surface=on_surface, start=start).pose.angles)

    top_closed = phone.info["size_closed"][2]
    # resting on the closed lid above key 5: the pressing pose, lifted to the lid's top
    a_rest = _lifted_thumb(anatomy, palm_o, thumb(phone.features["key_5"] + (0, 0, 0.0005),
                                                  PHONE_OPEN_STATE, key=("key_5", False)),
                           top_closed + 0.001)
    # the thumb's tip against the lid's right side face, low, pushing it up
    edge = [phone.feature("lid_push", {"lid": v}) + _side_offset(v) for v in (0.0, PHONE_PUSH)]
    a_edge0 = thumb(edge[0], 0.0, key="edge0")
    a_edge1 = thumb(edge[1], PHONE_PUSH, key="edge1", start=a_edge0)   # following the lid up

    def key_angles(name, hover):
        c = phone.features[name]
        press = thumb(c + np.array([0.0, 0.0, 0.0005]), PHONE_OPEN_STATE, key=(name, False))
        if not hover:
            return press
        return _lifted_thumb(anatomy, palm_o, press, c[2] + PHONE_HOVER)

    # timeline (at 300 frames): hold closed, push the lid's edge, flick open, dial, close
    t = 0.0
    keys = [(0.0, a_rest, 0.0), (20.0, a_rest, 0.0), (40.0, a_edge0, 0.0), (55.0, a_edge1, PHONE_PUSH)]
    t = 55.0
    lid_keys = [(0.0, 0.0), (40.0, 0.0), (55.0, PHONE_PUSH), (70.0, PHONE_OPEN_STATE)]
    first_hover = key_angles(f"key_{digits[0]}", True)
    keys.append((78.0, first_hover, None))
    t = 78.0
    dial = []
    per_digit = max(16.0, min(30.0, 160.0 / len(digits)))
    for d in digits:
        name = f"key_{d}"
        hover = key_angles(name, True)
        press = key_angles(name, False)
        keys.append((t + 0.3 * per_digit, hover, None))
        keys.append((t + 0.65 * per_digit, press, None))
        dial.append((t + 0.65 * per_digit, name))
        keys.append((t + per_digit, hover, None))
        t += per_digit
    # the thumb leaves the keypad for the body's side before the lid comes down (resting on the
    # keypad, it would be in the lid's way), and lies on the closed lid afterwards
    t_close = t + 24.0
    # over the keypad's right edge first (a straight path in joint angles from the last key to the
    # side face would cut through the phone's corner)
    a_aside = _lifted_thumb(anatomy, palm_o, a_edge0, phone.features["key_6"][2] + 2 * PHONE_HOVER)
    keys.append((t + 12.0, a_aside, None))
    keys.append((t_close, a_edge0, None))
    lid_keys += [(t_close, PHONE_OPEN_STATE), (t_close + 28.0, 0.0)]
    keys.append((t_close + 28.0, a_edge0, None))
    t_end = t_close + 45.0
    keys.append((t_end, a_rest, None))
    k = (frames - 1) / t_end
    angles = keyframe_values([(f * k, a) for f, a, _ in keys], frames)
    lid = keyframe_values([(f * k, np.array([v])) for f, v in lid_keys], frames)[:, 0]
    # the hand holds the phone in front of the camera, the keypad turned toward it, swaying
    # (keypad normal toward the camera, the hinge up in the image, tilted back 40 degrees)
    cam_obj = make_transform(_rot_x(np.radians(-40.0)) @ _rot_x(np.pi), (0.0, 0.03, 0.5))
    object_pose = np.broadcast_to(cam_obj, (frames, 4, 4)).copy()
    object_pose[:, :3, 3] += _sway(frames, rng, amplitude=(0.006, 0.004, 0.006))
    palm = object_pose @ palm_o
    events = {"dial": [(int(round(f * k)), name) for f, name in dial], "digits": digits,
              "push": (int(round(40 * k)), int(round(55 * k))), "open": int(round(70 * k)),
              "close": (int(round(t_close * k)), int(round((t_close + 28) * k))), "grip_result": grip}
    return Scenario("phone", FPS, anatomy, anatomy.side, HandPose(palm, angles), object=phone,
                    object_pose=object_pose, articulation={"lid": lid}, events=events)


# -- the camera ------------------------------------------------------------------------
CAMERA_DELAY_FRAMES = 8      # the lens starts moving this long after the button is pressed
CAMERA_LENS_FRAMES = 14      # the lens's travel out (or in) takes this long
CAMERA_RAISE = 0.010         # index fingertip above the button when not pressing


def camera_grip(camera, anatomy: Anatomy):
    """The right hand on the camera's right end (-X): middle to little fingers' pads on the
    front face beside the lens, the thumb's pad on the back, the index's pad on the button."""
    from .grasping_tools import Contact

    def make():
        sx, sy, sz = camera.info["size"]
        # radial side (+X of the palm) up, fingers toward the front (-Y), palmar toward +X
        palm0 = _palm_from_axes((0, 0, 1), (0, -1, 0), (-0.5 * sx - 0.010, 0.5 * sy + 0.01, sz - 0.012),
                                5, anatomy)
        a0 = hand_angles(thumb=((10, -20, 0), (10, 0, 0), (10, 0, 0)), index=(40, 0, 40, 20),
                         middle=(20, 0, 80, 50), ring=(20, 0, 80, 50), little=(25, 0, 80, 50))
        front = -0.5 * sy
        contacts = [Contact("index_dp", camera.features["button"] + (0, 0, 0.0003), tolerance=0.002),
                    Contact("middle_dp", np.array([-0.5 * sx + 0.016, front, 0.036]), tolerance=0.008),
                    Contact("ring_dp", np.array([-0.5 * sx + 0.016, front, 0.019]), tolerance=0.008),
                    Contact("thumb_dp", np.array([-0.5 * sx + 0.020, 0.5 * sy, 0.042]), tolerance=0.010)]
        return _author("camera", anatomy, camera, contacts, palm0, a0)

    return _cached(("camera_grip",), anatomy, make)


def _raised_index(anatomy, palm, pressed, height):
    """The pressing pose with the index lifted (its MCP, PIP and DIP extended in the ratio
    12 : 10 : 5) until its tip is at ``height`` (object frame z)."""
    lift = np.zeros((N_JOINTS, 3))
    m, p, d = _FINGER_JOINTS["index"]
    lift[m, 0], lift[p, 0], lift[d, 0] = np.radians([-12.0, -10.0, -5.0])
    return _lifted_until(anatomy, palm, pressed, lift, 8, height)


def _camera_scenario(frames, anatomy, rng, color=None):
    from .objects import make_object

    camera = make_object("camera", color)
    grip = camera_grip(camera, anatomy)
    palm_o, pressed = grip.pose.palm, grip.pose.angles
    raised = _raised_index(anatomy, palm_o, pressed, camera.features["button"][2] + CAMERA_RAISE)
    n0 = 150
    k = (frames - 1) / (n0 - 1)
    d = CAMERA_DELAY_FRAMES
    presses = [25.0, 97.0]
    keys = [(0, raised), (8, raised), (25, pressed), (31, pressed), (52, raised),
            (80, raised), (97, pressed), (103, pressed), (124, raised), (149, raised)]
    angles = keyframe_values(_scaled_keys(keys, k), frames)
    travel = camera.articulations["lens"].limits[1]
    lens_keys = [(0, 0.0)]
    for p, (lo, hi) in zip(presses, ((0.0, travel), (travel, 0.0))):
        start = (p + d) * k
        lens_keys += [(start, lo), (start + CAMERA_LENS_FRAMES * k, hi)]
    lens = keyframe_values([(f, np.array([v])) for f, v in lens_keys], frames)[:, 0]
    # the camera in front of the sensor: lens to the right of the image, top up, turned a little
    # (object x away from the sensor, so the hand's end faces it; y to the left; z up)
    r = _rot_y(np.radians(-35.0)) @ _rot_x(np.radians(-20.0)) @ np.stack(
        [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], axis=1)
    base = make_transform(r, (0.02, 0.0, 0.5))
    object_pose = np.broadcast_to(base, (frames, 4, 4)).copy()
    object_pose[:, :3, 3] += _sway(frames, rng, amplitude=(0.004, 0.003, 0.004))
    palm = object_pose @ palm_o
    events = {"press": [int(round(p * k)) for p in presses], "delay_frames": d * k,
              "lens_start": [int(round((p + d) * k)) for p in presses],
              "lens_mid": [(p + d + 0.5 * CAMERA_LENS_FRAMES) * k for p in presses], "grip_result": grip}
    return Scenario("camera", FPS, anatomy, anatomy.side, HandPose(palm, angles), object=camera,
                    object_pose=object_pose, articulation={"lens": lens}, events=events)


# -- pestle and mortar ------------------------------------------------------------------
def pestle_grip(pestle, anatomy: Anatomy):
    """A power grasp around the pestle's handle, thumb toward its top end."""
    from .grasping_tools import Contact

    def make():
        r_h = 0.0115
        # radial side (+X of the palm) toward the pestle's top, fingers around it (+Y), palm on +X
        palm0 = _palm_from_axes((0, 0, 1), (0, 1, 0), (r_h + 0.010, -0.004, 0.128), 5, anatomy)
        a0 = hand_angles(thumb=((30, -20, 0), (30, 0, 0), (30, 0, 0)), index=(50, 0, 80, 40),
                         middle=(50, 0, 80, 40), ring=(50, 0, 80, 40), little=(50, 0, 80, 40))
        q = r_h / np.sqrt(2.0)
        contacts = [Contact(f"{f}_dp", np.array([-q, q, z]), tolerance=0.012)
                    for f, z in (("index", 0.128), ("middle", 0.110), ("ring", 0.093), ("little", 0.078))]
        contacts += [Contact("thumb_dp", np.array([-q, -q, 0.138]), tolerance=0.015)]
        return _author("pestle", anatomy, pestle, contacts, palm0, a0)

    return _cached(("pestle_grip",), anatomy, make)


def _pestle_scenario(frames, anatomy, rng):
    from .objects import make_object

    pestle, mortar = make_object("pestle"), make_object("mortar")
    grip = pestle_grip(pestle, anatomy)
    floor = mortar.features["bowl_bottom"][2]
    n0 = 120
    k = (frames - 1) / (n0 - 1)
    # crushing: three strokes down onto the bowl's floor, then two grinding circles
    lift = 0.045
    keys = [(0, lift), (14, 0.0), (24, lift), (38, 0.0), (48, lift), (62, 0.0), (68, 0.0)]
    height = keyframe_values(_scaled_keys([(f, np.array([h])) for f, h in keys], k), frames)[:, 0]
    grind = np.clip((np.arange(frames) - 68 * k) / (50 * k), 0.0, 1.0)
    phase = 2.0 * np.pi * 2.0 * ease(grind)
    tilt = np.radians(12.0) * np.minimum(1.0, 4.0 * grind) * (grind > 0)
    mortar_table = np.eye(4)
    pestle_table = np.empty((frames, 4, 4))
    for f in range(frames):
        rz = _rot_z(phase[f])
        r = rz @ _rot_x(-tilt[f]) @ _rot_z(-phase[f]) @ _rot_z(np.radians(20.0))
        pestle_table[f] = make_transform(r, (0.0, 0.0, floor + height[f]))
    world_cam = _camera_looking_at((0.0, 0.0, 0.07), (0.35, -0.8, 0.6), 0.6)
    object_pose = world_cam @ pestle_table
    mortar_pose = np.broadcast_to(world_cam @ mortar_table, (frames, 4, 4)).copy()
    palm = object_pose @ grip.pose.palm
    angles = np.broadcast_to(grip.pose.angles, (frames, 15, 3)).copy()
    events = {"strike": [int(round(f * k)) for f in (14, 38, 62)], "grind": (int(round(68 * k)), frames - 1),
              "grip_result": grip}
    return Scenario("pestle", FPS, anatomy, anatomy.side, HandPose(palm, angles), object=pestle,
                    object_pose=object_pose, extra_objects=[(mortar, mortar_pose)], events=events)


def _rot_z(angle):
    from .transforms import rot_z

    return rot_z(angle)


def _rot_y(angle):
    from .transforms import rot_y

    return rot_y(angle)


def _rot_x(angle):
    from .transforms import rot_x

    return rot_x(angle)


def _not_yet(*args, **kwargs):
    raise InvalidInputError("this scenario is not scripted yet")


_OBJECT_SCENARIOS = {"cup": _cup_scenario, "phone": _phone_scenario, "camera": _camera_scenario, "pestle": _pestle_scenario}


def author_defaults(names=None, refine: bool = False) -> dict:
    """Author the default hand's grips from scratch (slow: about half a minute for all).

    names : None (every grip) or the grips to author (e.g. ``["cup_medium"]``); the others
        keep their stored poses, so a carried grip (the medium cup's, from the big cup's)
        starts from the stored reference. Returns {name: GraspResult} of the authored grips.
    refine : start from each grip's stored pose, its palm held near it (REFINE_PALM_SIGMA),
        instead of the designed start: the grip stays in its local minimum and only gives
        way to the terms it violates (e.g. the fingers' clearance when that was added)
    """
    from .objects import CUP_SPECS, make_object

    every = list(CUP_SPECS) + ["phone", "camera", "pestle"]
    names = every if names is None else list(names)
    unknown = [n for n in names if n not in every]
    if unknown:
        raise InvalidInputError(f"no grip named {', '.join(unknown)}; choose from {', '.join(every)}")
    saved = dict(AUTHORED)
    if refine:
        _REFINING.update(names)
    else:
        for name in names:
            AUTHORED.pop(name, None)
    _GRASP_CACHE.clear()
    out = {}
    try:
        anatomy = default_anatomy()
        makers = {"phone": phone_grip, "camera": camera_grip, "pestle": pestle_grip}
        for name in names:
            obj = make_object(name)
            out[name] = cup_grasp(obj, anatomy) if name in CUP_SPECS else makers[name](obj, anatomy)
    finally:
        AUTHORED.clear()
        AUTHORED.update(saved)
        _REFINING.clear()
        _GRASP_CACHE.clear()
    return out


def _format_authored(results: dict) -> str:
    lines = ["AUTHORED: dict = {"]
    for name, r in results.items():
        palm = ", ".join(f"{v:.6f}" for v in r.pose.palm[:3].ravel())
        angles = ", ".join(f"{v:.3f}" for v in np.degrees(r.pose.angles).ravel())
        lines.append(f'    "{name}": {{"palm": [{palm}],')
        lines.append(f'               "angles": [{angles}]}},')
    lines.append("}")
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m core.scenarios")
    parser.add_argument("--author", nargs="*", metavar="GRIP", default=None,
                        help="author the default hand's grips (all, or the named ones with the others "
                             "kept as stored) and print them (for AUTHORED)")
    parser.add_argument("--refine", action="store_true",
                        help="with --author: start from the stored grips instead of the designed starts")
    args = parser.parse_args(argv)
    if args.author is not None:
        results = author_defaults(args.author or None, refine=args.refine)
        for name, r in results.items():
            print(f"# {name}: contact mm " + ", ".join(f"{k} {v * 1000:.2f}" for k, v in r.contact_distance.items())
                  + f"; penetration {r.penetration * 1000:.2f} mm; limit penalty {r.limit_penalty:.3f}"
                  + f"; finger clearance {r.info['finger_clearance']:.2f}")
        print(_format_authored(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
