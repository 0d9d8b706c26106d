"""Scripted ground-truth motion of hand and object (thesis 3.5.2, 4.4.1, 5.6, 6.4).

The thesis evaluates its tracker on artificial sequences of the synthetic
hand with exact ground truth (4.4.1: the fist sequence of figure 4.9, the
occlusion sequence of figures 4.11 and 4.12) and trains its animation system
on tracked demonstrations with objects (figure 4.15 and chapter 5: the cups;
chapter 6: the camera, the clamshell phone, mortar and pestle). The
scenarios below script those motions for our synthetic captures:

``make_scenario(name, frames=None, anatomy=None, seed=0, occlusion_level=0)``

* ``fist`` (160 frames): the hand faces the camera at 0.7 m, forms a fist
  and opens twice, first with joined fingers, then after spreading them.
* ``occlusion`` (45 frames): fingers spread, rest 3 frames, join again; an
  occluder (a thin box between camera and hand) covers the fingers from the
  tips down by ``occlusion_level`` / 6 (0 none .. 6 all).
* ``cup`` (``cup=`` "cup_big" by default, or "cup_medium", "cup_tiny"):
  approach, grasp the handle (two fingers through it; one for the tiny
  handle), lift, put back, release.
* ``phone``: hold the closed phone, open the lid with the thumb, dial digits
  with the thumb tip, close.
* ``camera``: the index finger presses the shutter button; the lens
  emerges ``CAMERA_DELAY_FRAMES`` after the press; twice out and back.
* ``pestle``: a hand holding a pestle crushes in a mortar (the mortar is
  the scenario's second object, ``Scenario.extra_objects``).

Poses are in the camera frame (OpenCV: x right, y down, z forward), metres,
radians, 30 frames per second. Joint angles follow key poses with a
cubic ease between keys (zero velocity at every key), so motion is smooth; grasps are authored against the object's surface by
``core.grasping_tools`` (least squares on contact targets, soft joint
limits and penetration of the skinned hand into the object).

``frames`` stretches or compresses a scenario's timeline uniformly (the
script's key frames scale with it). ``seed`` varies the small motion
details (sway of the wrist, timing jitter) and the dialled number.
``persons(n, seed)`` gives varied hand anatomies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .anatomy import ANATOMY_PRESETS, Anatomy, default_anatomy
from .errors import InvalidInputError
from .handmodel import ATTACHMENT_KEYPOINTS, FINGER_SEGMENTS, JOINT_NAMES, N_JOINTS, SEGMENT_KEYPOINTS
from .kinematics import HandPose
from .transforms import make_transform

FPS = 30.0
SCENARIO_NAMES = ("fist", "occlusion", "cup", "phone", "camera", "pestle")
DEFAULT_FRAMES = {"fist": 160, "occlusion": 45, "cup": 150, "phone": 300, "camera": 150, "pestle": 120}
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
FIST = hand_angles(thumb=((40, -15, 0), (40, 0, 0), (50, 0, 0)),
                   index=(85, 0, 100, 65), middle=(88, 0, 100, 65),
                   ring=(89, 0, 100, 65), little=(90, 0, 100, 65))
# closing from the spread hand: the fingers converge as they curl (a fist keeps them together)
FIST_SPREAD = hand_angles(thumb=((40, -15, 0), (40, 0, 0), (50, 0, 0)),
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
    options : ``cup="cup_big" | "cup_medium" | "cup_tiny"`` and ``color=`` for the
        cup scenario; ``digits="0123"`` for the phone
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
    else:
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


def _not_yet(*args, **kwargs):
    raise InvalidInputError("this scenario is not scripted yet")


_OBJECT_SCENARIOS = {"cup": _not_yet, "phone": _not_yet, "camera": _not_yet, "pestle": _not_yet}
