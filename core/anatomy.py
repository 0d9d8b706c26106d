"""Hand anatomy: rest keypoints, segment thickness, rest frames, presets.

An anatomy is the 21 keypoints of the flat, extended hand with the fingers
together (all joint angles zero), expressed in the palm frame (origin at the
wrist, +Y toward middle_mcp, +Z palmar, +X = Y x Z), plus one thickness per
segment. See ``shared/spec/hand-model.md``.

The default anatomy (thesis 3.5.2 and 4.2, "an average adult right hand"):

* Segment lengths are fractions of hand length (wrist crease to the tip of
  the middle finger) after Buchholz, Armstrong & Goldstein, "Anthropometric
  data for describing the kinematics of the human hand", Ergonomics 35(3),
  1992, table 2 (thumb MC/PP/DP 0.251/0.196/0.158; index PP/MP/DP
  0.265/0.143/0.097; middle 0.277/0.170/0.108; ring 0.259/0.165/0.107;
  little 0.206/0.117/0.093). The thesis names this study for the synthetic
  hand's bone dimensions (3.5.2).
* The finger phalanges are then rectified to the proportions of Hamilton &
  Dunsmuir, "Radiographic assessment of the relative lengths of the bones of
  the fingers of the human hand", J. Hand Surgery (Br.) 27(6), 2002, which
  the thesis's tracking model assumes (4.2): MCP->PIP = PIP->tip, and
  PIP->DIP : DIP->tip = 1.3 (index, middle, ring) and 1.0 (little). The
  total length of each finger is kept.
* Hand length 187 mm, the mean of the male (about 194 mm) and female (about
  181 mm) means of the 1988 US Army anthropometric survey (Gordon et al.,
  ANSUR 1988). Presets ``small`` (170 mm) and ``large`` (205 mm) are roughly
  the 5th percentile of women and the 95th of men in the same survey.
* MCP positions across the palm, the thumb's carpometacarpal joint and the
  rest directions of the segments are chosen to match an adult hand's
  proportions (MCP spacing about 19 mm, the metacarpal arc falling off toward
  the little finger, the adducted thumb reaching the index PIP); they are
  our choice, not a published table, and scale with hand length.
* Rest frames (hand-model.md: +Y along the segment, +Z palmar) take the
  palm's normal as the palmar direction of the fingers. The thumb's pad does
  not face the palm's normal: the thumb column is pronated relative to the
  fingers (Kapandji, *The Physiology of the Joints*, vol. 1, on the thumb's
  axial rotation), so the thumb segments' +Z is the palm normal turned by
  THUMB_PRONATION_DEG = 60 degrees about the thumb's axis toward the fingers
  (our estimate for the flat hand, where the thumb rests on its radial
  edge). Thumb flexion then bends it across the palm, as in a fist.
* Thickness is the front-to-back diameter of each segment (the thesis's
  "thickness", 4.2.2), chosen within the finger breadths and depths that
  anthropometric surveys report (index proximal phalanx about 19 mm,
  distal about 15 mm); it scales with hand length.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .errors import AnatomyError, FileFormatError
from .handmodel import (
    ATTACHMENT_KEYPOINTS, FINGER_SEGMENTS, KEYPOINT_NAMES, N_KEYPOINTS, N_SEGMENTS,
    SEGMENT_KEYPOINTS, SEGMENT_NAMES, SEGMENT_PARENT, check_side, side_sign,
)
from .transforms import frame_from_y_and_z_hint, invert_transform, make_transform

DEFAULT_HAND_LENGTH = 0.187  # metres

#: hand length (metres) of each named preset
ANATOMY_PRESETS = {"average": 0.187, "small": 0.170, "large": 0.205}

#: Buchholz et al. 1992, segment length / hand length, proximal to distal
_BUCHHOLZ = {
    "thumb": (0.251, 0.196, 0.158),
    "index": (0.265, 0.143, 0.097),
    "middle": (0.277, 0.170, 0.108),
    "ring": (0.259, 0.165, 0.107),
    "little": (0.206, 0.117, 0.093),
}

#: Hamilton & Dunsmuir 2002: PIP->DIP : DIP->tip per finger (the thumb is not rectified)
HAMILTON_DUNSMUIR_RATIO = {"index": 1.3, "middle": 1.3, "ring": 1.3, "little": 1.0}

# Palm keypoints of the default hand at 187 mm hand length, metres, palm frame.
# middle_mcp lies on +Y at hand length minus the middle finger's length.
_PALM_POINTS_187 = {
    "thumb_cmc": (0.020, 0.026, 0.010),
    "index_mcp": (0.0215, 0.0805, 0.0),
    "ring_mcp": (-0.0190, 0.0790, 0.0),
    "little_mcp": (-0.0360, 0.0720, 0.0),
}

# Rest direction of each finger segment in the palm frame, as (angle from +Y
# toward +X in degrees, z component before normalising). Fingers converge a
# little so that they touch ("fingers together"); the thumb lies adducted
# beside the index, slightly palmar of the metacarpal plane.
_REST_DIRECTIONS = {
    "thumb": ((25.0, -0.08), (15.0, -0.05), (10.0, -0.03)),
    "index": ((-2.0, 0.0),) * 3,
    "middle": ((0.0, 0.0),) * 3,
    "ring": ((2.0, 0.0),) * 3,
    "little": ((5.0, 0.0),) * 3,
}

# Front-to-back diameter (metres) of each segment at 187 mm hand length.
_THICKNESS_187 = {
    "palm": 0.030,
    "thumb_mc": 0.026, "thumb_pp": 0.021, "thumb_dp": 0.019,
    "index_pp": 0.019, "index_ip": 0.0165, "index_dp": 0.0145,
    "middle_pp": 0.0195, "middle_ip": 0.017, "middle_dp": 0.015,
    "ring_pp": 0.018, "ring_ip": 0.016, "ring_dp": 0.014,
    "little_pp": 0.016, "little_ip": 0.0145, "little_dp": 0.0125,
}

#: rotation of the thumb segments' rest +Z (pad) from the palm normal toward the
#: fingers about each thumb segment's axis, degrees (see the module docstring)
THUMB_PRONATION_DEG = 60.0

ANATOMY_FORMAT = "hoi.anatomy"
ANATOMY_FORMAT_VERSION = 1


@dataclass(frozen=True)
class Anatomy:
    """One hand's dimensions.

    rest_keypoints : (21, 3) float, metres, palm frame of the flat rest pose
    thickness : (16,) float, metres, front-to-back diameter per segment
    side : "right" or "left"
    """

    rest_keypoints: np.ndarray
    thickness: np.ndarray
    side: str = "right"
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        check_side(self.side)
        kp = np.array(self.rest_keypoints, dtype=float)
        th = np.array(self.thickness, dtype=float)
        if kp.shape != (N_KEYPOINTS, 3):
            raise AnatomyError(f"anatomy rest_keypoints must have shape (21, 3), not {kp.shape}")
        if th.shape != (N_SEGMENTS,):
            raise AnatomyError(f"anatomy thickness must have 16 values (one per segment), not {th.shape}")
        if not (np.all(np.isfinite(kp)) and np.all(np.isfinite(th))):
            raise AnatomyError("anatomy holds NaN or infinite values")
        if np.any(th <= 0):
            bad = [SEGMENT_NAMES[i] for i in np.flatnonzero(th <= 0)]
            raise AnatomyError(f"anatomy thickness must be positive; not so for {', '.join(bad)}")
        lengths = np.linalg.norm(kp[SEGMENT_KEYPOINTS[:, 1]] - kp[SEGMENT_KEYPOINTS[:, 0]], axis=1)
        if np.any(lengths < 1e-4):
            bad = [SEGMENT_NAMES[i] for i in np.flatnonzero(lengths < 1e-4)]
            raise AnatomyError(f"anatomy has zero-length segments: {', '.join(bad)}")
        kp.setflags(write=False)
        th.setflags(write=False)
        object.__setattr__(self, "rest_keypoints", kp)
        object.__setattr__(self, "thickness", th)

    # -- derived quantities (cached; the arrays are read-only) --------------
    @property
    def segment_lengths(self) -> np.ndarray:
        """(16,) metres, proximal to distal keypoint of every segment."""
        if "lengths" not in self._cache:
            kp = self.rest_keypoints
            self._cache["lengths"] = np.linalg.norm(
                kp[SEGMENT_KEYPOINTS[:, 1]] - kp[SEGMENT_KEYPOINTS[:, 0]], axis=1)
        return self._cache["lengths"]

    @property
    def rest_frames(self) -> np.ndarray:
        """(16, 4, 4) segment-to-palm transforms of the rest pose.

        Origin at the proximal keypoint, +Y toward the distal keypoint, +Z
        palmar: the palm's normal made orthogonal to +Y. The palm's own +Z is
        ``side_sign * normalize((index_mcp - little_mcp) x Y)``.
        """
        if "frames" not in self._cache:
            self._cache["frames"] = _rest_frames(self.rest_keypoints, self.side)
        return self._cache["frames"]

    @property
    def rest_local(self) -> np.ndarray:
        """(16, 4, 4) rest transform of each segment in its parent's frame (palm: identity)."""
        if "local" not in self._cache:
            frames = self.rest_frames
            local = np.empty_like(frames)
            local[0] = np.eye(4)
            local[1:] = invert_transform(frames[SEGMENT_PARENT[1:]]) @ frames[1:]
            self._cache["local"] = local
        return self._cache["local"]

    @property
    def hand_length(self) -> float:
        """Wrist to middle fingertip along the rest hand, metres."""
        return float(np.linalg.norm(self.rest_keypoints[12] - self.rest_keypoints[0]))

    def thickness_by_name(self) -> dict[str, float]:
        return {name: float(t) for name, t in zip(SEGMENT_NAMES, self.thickness)}

    # -- transformations -------------------------------------------------------
    def scaled(self, factor: float) -> "Anatomy":
        """The same hand scaled uniformly (lengths and thickness)."""
        if not np.isfinite(factor) or factor <= 0:
            raise AnatomyError(f"hand scale must be a positive number, not {factor}")
        return Anatomy(self.rest_keypoints * factor, self.thickness * factor, self.side)

    def mirrored(self) -> "Anatomy":
        """The other side's hand: x -> -x in the palm frame."""
        kp = self.rest_keypoints * np.array([-1.0, 1.0, 1.0])
        return Anatomy(kp, self.thickness, "left" if self.side == "right" else "right")

    # -- files -----------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-ready dict in the layout of shared/spec (grasp.md, scene.md)."""
        return {
            "format": ANATOMY_FORMAT, "format_version": ANATOMY_FORMAT_VERSION,
            "side": self.side,
            "rest_keypoints": [[round(float(v), 9) for v in p] for p in self.rest_keypoints],
            "thickness": {k: round(v, 9) for k, v in self.thickness_by_name().items()},
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: dict, source: str = "anatomy") -> "Anatomy":
        """Inverse of :meth:`to_dict`; ``source`` names the file in messages."""
        if not isinstance(data, dict):
            raise FileFormatError(f"{source}: expected a JSON object with rest_keypoints and thickness")
        version = data.get("format_version", ANATOMY_FORMAT_VERSION)
        if data.get("format", ANATOMY_FORMAT) != ANATOMY_FORMAT or version != ANATOMY_FORMAT_VERSION:
            raise FileFormatError(
                f"{source}: format {data.get('format')!r} version {version!r} is not "
                f"{ANATOMY_FORMAT!r} version {ANATOMY_FORMAT_VERSION}")
        try:
            kp = np.asarray(data["rest_keypoints"], dtype=float)
            th_named = data["thickness"]
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{source}: missing or malformed rest_keypoints/thickness ({exc})") from None
        if not isinstance(th_named, dict):
            raise FileFormatError(f"{source}: thickness must map segment names to metres")
        unknown = sorted(set(th_named) - set(SEGMENT_NAMES))
        if unknown:
            raise FileFormatError(f"{source}: unknown segment names in thickness: {', '.join(unknown)}")
        default = default_anatomy().thickness_by_name()
        th = np.array([float(th_named.get(name, default[name])) for name in SEGMENT_NAMES])
        try:
            return cls(kp, th, data.get("side", "right"))
        except AnatomyError as exc:
            raise AnatomyError(f"{source}: {exc}") from None

    @classmethod
    def from_json(cls, text: str, source: str = "anatomy") -> "Anatomy":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise FileFormatError(f"{source}: not valid JSON ({exc})") from None
        return cls.from_dict(data, source)


def _rest_frames(kp: np.ndarray, side: str) -> np.ndarray:
    y_palm = kp[9] - kp[0]
    radial = kp[5] - kp[17]
    z_palm = side_sign(side) * np.cross(radial, y_palm)
    palm = frame_from_y_and_z_hint(y_palm, z_palm, "palm")
    origins = kp[SEGMENT_KEYPOINTS[:, 0]]
    y_axes = kp[SEGMENT_KEYPOINTS[:, 1]] - origins
    rotations = np.empty((N_SEGMENTS, 3, 3))
    rotations[0] = palm
    for s in range(1, N_SEGMENTS):
        z_hint = palm[:, 2]
        if s in FINGER_SEGMENTS[0]:
            # the thumb column is pronated: its pad faces partly toward the fingers,
            # so its flexion bends it across the palm (to the ulnar side)
            z_hint = _rotate_about(z_hint, y_axes[s], -side_sign(side) * np.radians(THUMB_PRONATION_DEG))
        rotations[s] = frame_from_y_and_z_hint(y_axes[s], z_hint, SEGMENT_NAMES[s])
    return make_transform(rotations, origins)


def _rotate_about(vector: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of (3,) ``vector`` about (3,) ``axis`` by ``angle`` radians."""
    k = axis / np.linalg.norm(axis)
    return (vector * np.cos(angle) + np.cross(k, vector) * np.sin(angle)
            + k * np.dot(k, vector) * (1.0 - np.cos(angle)))


def rectify_phalanges(lengths: np.ndarray, ratio: float) -> np.ndarray:
    """Closest phalanx lengths that obey Hamilton & Dunsmuir's proportions.

    lengths : (..., 3) MCP->PIP, PIP->DIP, DIP->tip in metres. Returns
    (..., 3) with l1 = l2 + l3 and l2 = ratio * l3, minimising the squared
    difference to ``lengths`` (closed form: with l3 = u, the lengths are
    ((1 + r) u, r u, u)).
    """
    lengths = np.asarray(lengths, dtype=float)
    basis = np.array([1.0 + ratio, ratio, 1.0])
    u = (lengths @ basis) / (basis @ basis)
    return u[..., None] * basis


def _direction(angle_deg: float, z: float, side: str) -> np.ndarray:
    a = np.radians(angle_deg)
    d = np.array([side_sign(side) * np.sin(a), np.cos(a), z])
    return d / np.linalg.norm(d)


def rest_directions(side: str = "right") -> np.ndarray:
    """(15, 3) unit rest direction of every non-palm segment in the palm frame (default hand)."""
    dirs = np.empty((N_SEGMENTS - 1, 3))
    for f, finger in enumerate(("thumb", "index", "middle", "ring", "little")):
        for k, (angle, z) in enumerate(_REST_DIRECTIONS[finger]):
            dirs[FINGER_SEGMENTS[f, k] - 1] = _direction(angle, z, side)
    return dirs


def build_rest_keypoints(palm_points: np.ndarray, finger_lengths: np.ndarray,
                         directions: np.ndarray) -> np.ndarray:
    """Rest keypoints from the palm and the fingers' lengths and directions.

    palm_points : (6, 3) wrist, thumb_cmc, index/middle/ring/little MCP (palm frame, m)
    finger_lengths : (5, 3) segment lengths per finger, proximal to distal (m)
    directions : (15, 3) unit rest direction per non-palm segment (palm frame)
    Returns (21, 3).
    """
    kp = np.zeros((N_KEYPOINTS, 3))
    kp[0] = palm_points[0]
    for f in range(5):
        point = palm_points[1 + f]
        kp[ATTACHMENT_KEYPOINTS[f]] = point
        for k in range(3):
            s = FINGER_SEGMENTS[f, k]
            point = point + finger_lengths[f, k] * directions[s - 1]
            kp[SEGMENT_KEYPOINTS[s, 1]] = point
    return kp


def default_anatomy(side: str = "right", preset: str = "average", scale: float = 1.0) -> Anatomy:
    """The default adult hand (see the module docstring for its sources).

    preset : one of ANATOMY_PRESETS (sets the hand length); scale multiplies it.
    """
    check_side(side)
    if preset not in ANATOMY_PRESETS:
        raise AnatomyError(f"unknown anatomy preset {preset!r}; choose one of {', '.join(ANATOMY_PRESETS)}")
    if not np.isfinite(scale) or scale <= 0:
        raise AnatomyError(f"hand scale must be a positive number, not {scale}")
    hand_length = ANATOMY_PRESETS[preset] * scale
    factor = hand_length / DEFAULT_HAND_LENGTH

    lengths = np.array([_BUCHHOLZ[f] for f in ("thumb", "index", "middle", "ring", "little")])
    lengths = lengths * DEFAULT_HAND_LENGTH
    for f, finger in enumerate(("index", "middle", "ring", "little"), start=1):
        lengths[f] = rectify_phalanges(lengths[f], HAMILTON_DUNSMUIR_RATIO[finger])
    middle_mcp_y = DEFAULT_HAND_LENGTH - lengths[2].sum()
    sign = np.array([side_sign(side), 1.0, 1.0])
    palm = np.array([
        (0.0, 0.0, 0.0),
        np.array(_PALM_POINTS_187["thumb_cmc"]) * sign,
        np.array(_PALM_POINTS_187["index_mcp"]) * sign,
        (0.0, middle_mcp_y, 0.0),
        np.array(_PALM_POINTS_187["ring_mcp"]) * sign,
        np.array(_PALM_POINTS_187["little_mcp"]) * sign,
    ])
    kp = build_rest_keypoints(palm, lengths, rest_directions(side))
    thickness = np.array([_THICKNESS_187[name] for name in SEGMENT_NAMES])
    return Anatomy(kp * factor, thickness * factor, side)


def keypoint_index(name: str) -> int:
    """Index of a keypoint name of hand-model.md."""
    try:
        return KEYPOINT_NAMES.index(name)
    except ValueError:
        raise AnatomyError(f"unknown keypoint {name!r}; see shared/spec/hand-model.md") from None
