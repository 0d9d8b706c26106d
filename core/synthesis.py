"""Hand animation synthesis from a trained object (thesis 6.3.3, equation 6.2 and the blend).

"Synthesis": the artist animates the object (its pose in the world, its articulation, and
contact wishes: "this finger touches the object here, on these frames"); the hand follows.
From a :class:`core.animation.TrainedObject` (6.3.1-6.3.2: per state a hand pose prior and a
mean pose, per object transition the observed hand transition with its timing) this module
makes the hand's animation:

1. the object's state on every frame and its transitions with their midpoints
   (:func:`object_timeline`), from the articulation values (the trained states' typical
   values, the 0.1 band of core.objectstates) or, for rigid objects, from whether the object
   moves (core.objectstates.motion, its speed thresholds 0.03 m/s / 0.6 rad/s);
2. key frames:
   (a) contact wishes: a run of frames on which the same wishes are active is one key pose,
       core.grasp.synthesize_grasp with the state's prior (retargeted to the artist's hand)
       and a contact term V3 for every wished segment whose only contact is the wish point
       (eq. 5.7's kernel with sigma ``contact_sigma`` 2 mm), intersection V4 on;
   (b) object transitions: the learned hand transition keyed at the artist's transition
       midpoint plus the learned offsets, its replay stretched to the artist's timing
       (core.interpolation.stretch) and blended into the following pose by
       core.interpolation.blended_transition (alpha 10, the thesis's value);
   (c) while the object rests in a state without contact: a freeze of the last pose (at the
       shot's start the state's mean pose);
3. between a pose and the next contact key: eq. 6.2's sqrt interpolation
   (core.interpolation.sqrt_interpolation) of the joint angles, sqrt_pose_interpolation of
   the palm;
4. the wrist: every key's palm is in object coordinates; the palm in object coordinates is
   interpolated as in 3. and mapped to the world by the object's pose on every frame, so the
   hand moves with a held object.

Choices the thesis leaves open (with reasons):

* **Timing of a hand transition.** The thesis keys the observed hand transition to the
  object transition's midpoint "with the observed offsets". When the artist's object
  transition lasts D_a seconds and the observed one D_l (``TransitionModel.object_duration_s``),
  the offsets and the replay's length are scaled by k = D_a / D_l (clamped to
  [``min_time_scale``, ``max_time_scale``] = [0.25, 4]; k = 1 where a duration is zero): a lens
  driven twice as slow gets a hand press twice as slow around it, keeping the observed
  ratio between the finger's lead and the lens's travel. ``time_scale="none"`` keeps the
  observed seconds. Hand start = round(mid + k hand_start_s fps), end = round(mid + k
  hand_end_s fps), clipped to the shot. The artist's duration is measured as training
  measures it (core.objectstates: the last frame of the state before to the first frame of
  the state after, whole frames), so an unchanged timing gives k = 1 exactly; whole frames
  make k coarse for short transitions: the camera's lens at half speed gives 18 / 10 = 1.8,
  not 2 (the finger then starts 6 frames later than the half-speed script's).
* **Stretching the replay.** Frame f of the artist's shot samples the replay at the observed
  time (f - mid) / (k fps) after the midpoint (``replay_first_s``: the replay's first frame),
  linear between the observed frames: core.interpolation.stretch's resampling, but starting
  at a fractional replay frame, which the clipped and rounded hand start needs.
* **Blend target.** A hand transition is blended into the next contact key's pose when a
  contact key follows it (before the next hand transition), the frames between then hold
  that pose; otherwise into the retargeted mean pose of the state after the transition
  (6.3.2's state pose). ``blended_transition`` makes the replay end near it. (Blending into
  the mean pose and then interpolating to a key by eq. 6.2 put a 5.1 degree step after the
  replay: eq. 6.2's first step is the largest.)
* **Blend start, ranges and speed.** The blend starts from the pose the hand has on the frame
  before the replay (a contact key's, avoided), as 6.3.3's equation does: the replay's offset
  from it is spread evenly over the whole transition with the miss at its end. Two bounds of
  ours on that path (core.interpolation.blended_transition): the soft joint ranges of
  hand-model.md (never narrower than where the transition starts, ends and the replay itself
  goes) and ``blend_max_step_deg`` (4.5 degrees a frame: issue #6 allows 5 at transition
  boundaries, the avoidance's eased corrections come on top). Why, measured on phone_dial: the
  closing replay starts from the demonstration's pressing thumb (IP flexed 98 degrees), the
  last key's thumb is extended (-15 degrees; -23 before the keys' range term); the offset faded
  out over 0.4 s (what this replaced) swept the IP joint 88 degrees in 13 frames, up to 14.1 a
  frame, and the thesis's even spread alone carries the replay's first motion (the IP extending
  39 degrees as the thumb leaves the key) on from the key to -46 (6.7 degrees a frame). Bounded,
  the joint waits at its range while the replay's lift-off passes; the demonstration's own thumb
  swing (TM abduction 5.9 degrees a frame at the shot's timing) is held to 4.5 over 5 frames.
* **The palm during a replay** (the thesis blends joint angles only): the replay's palm in
  object coordinates (``replay_palm``), stretched like the angles, is corrected by a rigid
  motion interpolated (linear translation, slerp) from C0 = P_start R_0^-1 to
  C1 = P_next R_n^-1, so the palm leaves the current pose and arrives at the next one
  without a jump.
* **Precedence.** Contact keys win over hand transitions: a replay overlapping a contact key
  is clipped to the frames between the keys around its midpoint (dropped when nothing is
  left); two overlapping replays end the earlier one where the later starts. A held object's
  motion transitions (the cup lifted while a grasp wish is active) are thus inside one key,
  and the hand holds its grasp.
* **One key per run.** The frames of a run of constant active wishes share one key pose; a
  wish whose point moves more than ``split_distance`` 1 mm from the run's first point starts
  a new key there (the key's point is the mean point of its frames), so every active frame
  is within the accuracy of its key.
* **Exact contact (ours).** The grasp's V3 is a soft kernel; after synthesize_grasp the wished
  segment's pad point (``pad_anchor``: the swept-sphere surface of core.grasp.hand_volume on
  the palmar side, +Z, at 70 % of a distal phalanx's axis or the middle of another phalanx)
  is brought onto the wish point by least squares over that finger's flexion / abduction
  angles (scipy.optimize.least_squares; residuals: the miss in mm, the segment's penetration
  depth in mm, the soft joint limits, and 1 mm per 20 degrees of change), the palm translated
  by the remaining miss first where the finger cannot reach (``polish``). The same pad point
  is the contact anchor of the grasp's V3 for that segment. With the intersection avoidance on,
  the key's avoidance follows (its wish kept by a contact term, a pad more than 1 mm off pulled
  on) and the polish's least squares stop at a tolerance of ``POLISH_TOLERANCE`` (1e-2) instead
  of scipy's 1e-8 (phone_dial: 0.15 s less). The key's avoidance keeps the joints in their soft
  ranges (``KEY_RANGE_WEIGHT``: 1 per degree beyond the range or the key's own excess), so it
  clears an object with the other joints and the palm instead of hyperextending the touching
  finger's tip joint, and pushes 1.6 mm beyond the surface (``KEY_MARGIN``); phone_dial's keys:
  thumb IP -13..-17 degrees and MCP 60-68 (were -16..-28 and 81), pads 0.59-0.62 mm off their
  points (were 0.21-0.23).
* **Key cache and edits.** Keys are cached by (sorted segments with their points rounded to
  0.1 mm, state): an unchanged key is reused, a moved one is recomputed. A moved key whose
  segments match a cached key of the same state within ``edit_radius`` 30 mm starts from that
  key and is only polished (a drag of a contact point in the viewport costs milliseconds, not
  a new belief propagation); ``edit_radius=0`` always runs synthesize_grasp. When the polished
  key's pad ends more than ``EDIT_TOLERANCE`` (1 mm) from its point (the key's avoidance pushed
  it off), the key is synthesized anew and the one with the smaller miss kept (measured on
  phone_dial: a dialled key 3.0 mm off and 3.3 mm of penetration became 0.2 mm and 0.3 mm).
* **Retargeting.** The trained priors, mean poses and replays are of the demonstrating hand
  (``TrainedObject.anatomy``); priors go through ``HandPrior.retargeted``, poses and replays
  through core.retarget.retarget_pose (fingertips kept, palm moved). The root offsets retargeting
  leaves are dropped: the animated rig has closed chains.
* **Mesh.** Contact keys are synthesized against ``TrainedObject.mesh_vertices / faces`` (the
  rest mesh of an articulated object); a wish on a moving part in another state uses that mesh.
* **Missing transitions.** An object transition the model has no hand transition for leaves
  the hand frozen (a key of kind "no hand transition" is listed).

Units: metres, radians, frames (ints, midpoints floats) and seconds as named.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .errors import InvalidInputError
from .grasp import GraspSettings, hand_volume, penetration_depth, penetration_depths, synthesize_grasp
from .handmodel import FINGER_SEGMENTS, JOINT_HAS_DOF, N_JOINTS, SEGMENT_NAMES, joint_limits_deg
from .intersection import AvoidanceSettings, Part, avoid_penetration
from .interpolation import blended_transition, sqrt_interpolation, sqrt_pose_interpolation
from .jobs import run_with
from .kinematics import HandPose, forward_kinematics, limit_excess
from .objectstates import StateSettings, Transition, motion
from .threads import check_thread_count

POINT_ROUND = 1e-4          # metres: cache keys round the wish points to 0.1 mm
LIFT_LEAD_S = 0.4           # seconds: a replay leaving a contact key lifts the wished fingers over twice this


# =====================================================================================
# inputs and outputs
# =====================================================================================
@dataclass
class ContactWish:
    """The artist's wish that ``segment`` touches the object at ``point`` on the ``active`` frames.

    segment : a name of core.handmodel.SEGMENT_NAMES (e.g. "index_dp")
    active : (F,) bool
    point : (F, 3) object frame, metres (only the active frames are read; (3,) is broadcast)
    """

    segment: str
    active: np.ndarray
    point: np.ndarray

    def __post_init__(self):
        if self.segment not in SEGMENT_NAMES:
            raise InvalidInputError(f"contact wish: unknown segment {self.segment!r}; use one of "
                                    f"{', '.join(SEGMENT_NAMES)}")
        self.active = np.asarray(self.active).astype(bool).reshape(-1)
        point = np.asarray(self.point, dtype=float)
        if point.shape == (3,):
            point = np.broadcast_to(point, (len(self.active), 3)).copy()
        if point.shape != (len(self.active), 3):
            raise InvalidInputError(f"contact wish on {self.segment}: point must be (F, 3) or (3,) metres for "
                                    f"its {len(self.active)} frames, not {point.shape}")
        bad = np.flatnonzero(self.active & ~np.all(np.isfinite(point), axis=1))
        if len(bad):
            raise InvalidInputError(f"contact wish on {self.segment}: the point is NaN or infinite on active "
                                    f"frame(s) {', '.join(map(str, bad[:5]))}; give a point on every active frame")
        self.point = point


@dataclass
class ObjectAnimation:
    """The artist's object animation.

    fps : frames per second
    object_pose : (F, 4, 4) object -> world, metres
    articulation : {name: (F,)} articulation values (radians or metres) per frame
    contacts : list[ContactWish], each over the same F frames
    parts : the object's geometry as animated, [core.intersection.Part] (surfaces in the part's
        frame, poses (F, 4, 4) part -> object), for the intersection avoidance; None: the trained
        model's mesh for a rigid object (an articulated one is then not checked)
    """

    fps: float
    object_pose: np.ndarray
    articulation: dict = field(default_factory=dict)
    contacts: list = field(default_factory=list)
    parts: list | None = None

    def __post_init__(self):
        try:
            self.fps = float(self.fps)
        except (TypeError, ValueError):
            raise InvalidInputError(f"object animation: fps must be a number > 0, not {self.fps!r}") from None
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise InvalidInputError(f"object animation: fps must be a number > 0, not {self.fps!r}")
        pose = np.asarray(self.object_pose, dtype=float)
        if pose.ndim != 3 or pose.shape[1:] != (4, 4) or len(pose) == 0:
            raise InvalidInputError(f"object animation has no frames: object_pose must be (F, 4, 4) object -> "
                                    f"world with F >= 1, not {pose.shape}; key the object on at least one frame")
        bad = np.flatnonzero(~np.all(np.isfinite(pose.reshape(len(pose), -1)), axis=1))
        if len(bad):
            raise InvalidInputError(f"object animation: object_pose is NaN or infinite on frame(s) "
                                    f"{', '.join(map(str, bad[:5]))}{' ...' if len(bad) > 5 else ''} of {len(pose)}; "
                                    f"key the object's pose on every frame")
        self.object_pose = pose
        frames = len(pose)
        articulation = {}
        for name, values in dict(self.articulation or {}).items():
            v = np.asarray(values, dtype=float).reshape(-1)
            if v.shape != (frames,):
                raise InvalidInputError(f"object animation: articulation {name!r} has {len(v)} values for "
                                        f"{frames} frames")
            if not np.all(np.isfinite(v)):
                raise InvalidInputError(f"object animation: articulation {name!r} is NaN or infinite on frame(s) "
                                        f"{', '.join(map(str, np.flatnonzero(~np.isfinite(v))[:5]))}")
            articulation[str(name)] = v
        self.articulation = articulation
        self.contacts = list(self.contacts or [])
        for i, wish in enumerate(self.contacts):
            if not isinstance(wish, ContactWish):
                raise InvalidInputError(f"object animation: contact {i} must be a ContactWish, "
                                        f"not {type(wish).__name__}")
            if len(wish.active) != frames:
                raise InvalidInputError(f"object animation: contact wish {i} ({wish.segment}) covers "
                                        f"{len(wish.active)} frames, the object {frames}")
        if self.parts is not None:
            self.parts = list(self.parts)
            for i, part in enumerate(self.parts):
                if not isinstance(part, Part):
                    raise InvalidInputError(f"object animation: part {i} must be a core.intersection.Part, "
                                            f"not {type(part).__name__}")
                if part.poses is not None and np.shape(part.poses) != (frames, 4, 4):
                    raise InvalidInputError(f"object animation: part {i} has poses {np.shape(part.poses)}, "
                                            f"expected ({frames}, 4, 4) part -> object")

    @property
    def frame_count(self) -> int:
        return len(self.object_pose)


@dataclass(frozen=True)
class SynthesisSettings:
    """Parameters of :func:`iter_synthesize_hand` (metres, seconds; see the module docstring).

    alpha : the blend's weight (thesis 6.3.3: 10)
    grasp : GraspSettings of the contact keys (fewer samples than core.grasp's defaults, for speed)
    seed : the grasp synthesis's seed (replaces grasp.seed)
    contact_sigma : the wish's V3 kernel width, metres
    split_distance : a wish point moving farther than this within a run starts a new key, metres
    polish : bring the wished segments exactly onto their points after the grasp
    edit_radius : a changed key within this distance of a cached one only polishes it, metres
    time_scale : "duration" (offsets scaled by the ratio of the object transitions' durations) or "none"
    min_time_scale, max_time_scale : the clamp of that ratio
    articulation_band : a frame is in a state within this share of the articulation's range
    speed_threshold, angular_threshold : m/s, rad/s: a rigid object moves (core.objectstates)
    avoid_penetration, avoidance : the intersection avoidance (core.intersection) and its settings
    lift : metres, how far a wished pad lifts off between contact keys (0: eq. 6.2's path alone)
    blend_max_step_deg : degrees per frame: no joint's step along a blended replay larger (0: no
        bound; module docstring)
    blas_threads : OpenBLAS threads while the synthesis runs (``core.threads``; None: as the
        process has them). The synthesis is many small solves, where a second thread only costs:
        phone_dial with the avoidance, wall time on this 2-core machine, 1.17 s with 2 threads,
        0.73 s with 1
    """

    alpha: float = 10.0
    # no contact-closing stage (core.grasp, step 5): polish brings the wished segments onto their
    # points, and closing the others onto the recording's contacts made phone_dial jump 46 degrees
    # at a transition boundary
    grasp: GraspSettings = GraspSettings(samples=32, hand_samples=16, init_samples=64, levels=6, keep=5,
                                         refine_rounds=2, closing_rounds=0)
    seed: int = 0
    contact_sigma: float = 0.002
    split_distance: float = 0.001
    polish: bool = True
    edit_radius: float = 0.03
    time_scale: str = "duration"
    min_time_scale: float = 0.25
    max_time_scale: float = 4.0
    articulation_band: float = 0.1
    speed_threshold: float = 0.03
    angular_threshold: float = 0.6
    avoid_penetration: bool = True
    avoidance: AvoidanceSettings = AvoidanceSettings()
    lift: float = 0.008
    blend_max_step_deg: float = 4.5
    blas_threads: int | None = 1

    def __post_init__(self):
        check_thread_count(self.blas_threads, "synthesis setting blas_threads")
        if not isinstance(self.grasp, GraspSettings):
            raise InvalidInputError(f"synthesis setting grasp must be a GraspSettings, not {type(self.grasp).__name__}")
        if self.time_scale not in ("duration", "none"):
            raise InvalidInputError(f"synthesis setting time_scale={self.time_scale!r}: choose 'duration' or 'none'")
        for name in ("alpha", "contact_sigma", "split_distance", "edit_radius", "lift", "min_time_scale",
                     "max_time_scale", "speed_threshold", "angular_threshold", "blend_max_step_deg"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and value >= 0 and
                    (np.isfinite(value) or name == "alpha")):
                raise InvalidInputError(f"synthesis setting {name} must be a number >= 0, not {value!r}")
        if self.contact_sigma <= 0 or self.min_time_scale <= 0 or self.max_time_scale < self.min_time_scale:
            raise InvalidInputError("synthesis settings: contact_sigma and min_time_scale must be > 0 and "
                                    "max_time_scale >= min_time_scale")
        if not 0 < self.articulation_band < 0.5:
            raise InvalidInputError(f"synthesis setting articulation_band must lie in (0, 0.5), "
                                    f"not {self.articulation_band!r}")


@dataclass
class HandAnimation:
    """The synthesized hand.

    palm : (F, 4, 4) palm -> world, metres
    angles : (F, 15, 3) radians (JOINT_NAMES order)
    keys : list of (frame, kind, info): kind "contact" (a contact key's first frame), "transition"
        (a hand transition's first frame), "freeze", "no hand transition"; info a dict
    palm_object : (F, 4, 4) palm -> object, metres
    state : (F,) int, the object's state per frame (-1 in an articulation transition)
    transitions : list[core.objectstates.Transition] of the artist's object animation (frames)
    """

    palm: np.ndarray
    angles: np.ndarray
    keys: list = field(default_factory=list)
    palm_object: np.ndarray | None = None
    state: np.ndarray | None = None
    transitions: list = field(default_factory=list)

    @property
    def pose(self) -> HandPose:
        return HandPose(self.palm, self.angles)


# =====================================================================================
# the object's states (step 2)
# =====================================================================================
def _check_model(model):
    states = getattr(model, "states", None)
    name = getattr(model, "name", "?")
    if not states:
        raise InvalidInputError(f"trained object {name!r} has no states; train it (hoi train) from at least one "
                                f"recording in which the object is seen")
    return list(states)


def _runs(values: np.ndarray):
    """[(value, first, last)] of the runs of equal values."""
    out, start = [], 0
    for i in range(1, len(values) + 1):
        if i == len(values) or values[i] != values[start]:
            out.append((int(values[start]), start, i - 1))
            start = i
    return out


def object_timeline(model, animation: ObjectAnimation, settings: SynthesisSettings | None = None):
    """The object's state per frame and its transitions.

    Returns (state (F,) int: index into model.states, -1 between two stable states of an
    articulated object; transitions: list of core.objectstates.Transition, frames of the
    animation, before / after indices into model.states).
    """
    settings = settings or SynthesisSettings()
    states = _check_model(model)
    frames = animation.frame_count
    names = list(getattr(model, "articulation_names", []) or [])
    if names:
        missing = [n for n in names if n not in animation.articulation]
        if missing:
            raise InvalidInputError(f"object animation lacks the articulation {', '.join(missing)} of trained object "
                                    f"{getattr(model, 'name', '?')!r}; key it on every frame")
        values = np.stack([animation.articulation[n] for n in names], axis=1)          # (F, A)
        typical = np.array([[float(s.articulation.get(n, np.nan)) for n in names] for s in states])
        spread = np.nanmax(typical, axis=0) - np.nanmin(typical, axis=0) if len(states) > 1 else np.ones(len(names))
        spread = np.where(np.isfinite(spread) & (spread > 0), spread, 1.0)
        dist = np.nansum(np.abs(values[:, None, :] - typical[None]) / spread, axis=2)   # (F, S)
        nearest = np.empty(frames, int)
        memo = {}
        for f in range(frames):
            key = tuple(np.round(values[f], 9))
            if key not in memo:
                memo[key] = int(model.state_for({n: float(v) for n, v in zip(names, values[f])}, None))
            nearest[f] = memo[key]
        stable = dist[np.arange(frames), nearest] <= settings.articulation_band
        state = np.where(stable, nearest, -1)
        runs = [(v, a, b) for v, a, b in _runs(state) if v >= 0]
        transitions = []
        for (va, a0, a1), (vb, b0, b1) in zip(runs[:-1], runs[1:]):
            if va == vb:
                state[a1 + 1:b0] = va          # part-way and back: one run
                continue
            d_ab = max(float(np.sum(np.abs(typical[va] - typical[vb]) / spread)), 1e-12)
            f = np.arange(a1, b0 + 1)
            p = 0.5 * (1.0 + (dist[f, va] - dist[f, vb]) / d_ab)
            k = int(np.argmax(p >= 0.5))
            if k == 0:
                mid = float(a1)
            else:
                lo, hi = p[k - 1], p[k]
                mid = float(f[k - 1] + (0.5 - lo) / (hi - lo if hi > lo else 1.0))
            transitions.append(Transition(float(a1), float(b0), mid, va, vb, "articulation"))
        # leading and trailing transition frames take the state beside them
        if runs:
            state[:runs[0][1]] = np.where(state[:runs[0][1]] < 0, runs[0][0], state[:runs[0][1]])
            state[runs[-1][2] + 1:] = runs[-1][0]
        else:
            state[:] = nearest
        return state, transitions
    # rigid: still or moving
    still = int(model.state_for({}, False))
    moving_state = int(model.state_for({}, True))
    if still == moving_state:
        return np.full(frames, still), []
    st = StateSettings(speed_threshold=settings.speed_threshold, angular_threshold=settings.angular_threshold)
    moving, _, _, found = motion(animation.object_pose, np.arange(frames) / animation.fps, st)
    state = np.where(moving, moving_state, still)
    transitions = [Transition(t.start, t.end, t.midpoint, moving_state if t.before else still,
                              moving_state if t.after else still, "motion") for t in found]
    return state, transitions


# =====================================================================================
# contact keys (step 3a)
# =====================================================================================
def pad_anchor(anatomy, segment: int) -> np.ndarray:
    """(3,) metres in the segment's frame: the point of its pad a wish puts on the object.

    On the swept-sphere surface of core.grasp.hand_volume toward the palmar side (+Z), at 70 %
    of a distal phalanx's axis, the middle of another phalanx, the palm plate's centre.
    """
    points, radii = hand_volume(anatomy)[segment]
    if segment == 0:
        return points.mean(axis=0) + np.array([0.0, 0.0, radii[0]])
    distal = segment in FINGER_SEGMENTS[:, 2]
    y = (0.7 if distal else 0.5) * points[-1, 1]
    r = float(np.interp(y, points[:, 1], radii))
    return np.array([0.0, y, r])


def _pad_points(anatomy, pose: HandPose, segments) -> np.ndarray:
    seg = forward_kinematics(anatomy, pose)
    return np.stack([seg[s, :3, :3] @ pad_anchor(anatomy, s) + seg[s, :3, 3] for s in segments])


def _finger_dofs(segment: int):
    """(joint, dof) of the chain from the palm to ``segment``: flexion and abduction only."""
    f, k = np.argwhere(FINGER_SEGMENTS == segment)[0]
    joints = FINGER_SEGMENTS[f, :k + 1] - 1
    return [(int(j), d) for j in joints for d in (0, 1) if JOINT_HAS_DOF[j, d]]


#: metres or radians: inputs of the iterative stages are rounded to this (:func:`_settled`)
SETTLE = 1e-9


#: the polish's least-squares tolerance (ftol, xtol, gtol) when the key's intersection avoidance
#: follows it: that keeps the wish (its contact term) and pulls a pad more than 1 mm off back on, so
#: the polish need not converge to 1e-8 (phone_dial: 0.15 s less, the keys' pads as far off their
#: points either way: 0.21-0.23 mm when measured, 0.59-0.62 mm since KEY_MARGIN)
POLISH_TOLERANCE = 1e-2

#: metres: an edited key whose pad ends farther than this from its point is synthesized anew
EDIT_TOLERANCE = 0.001

#: the contact key's avoidance: per degree a joint is pushed beyond its soft range (hand-model.md)
#: or beyond the key's own excess (core.intersection.AvoidanceSettings.w_range). Without it the
#: phone's keys straightened the thumb's IP joint to -16..-28 degrees (range -15..80) and bent its
#: MCP to 81 (range -10..60) to clear the keypad, each key by a different amount, and eq. 6.2
#: between two of them stepped 5.5 degrees in its first frame (the lift off: more with it); with
#: it the keys' thumb IP is -13..-17 and MCP 60-68, and eq. 6.2's first steps 1.9-3.1 degrees
KEY_RANGE_WEIGHT = 1.0
#: metres: the contact key's spheres are pushed this far beyond the surface (the shot's margin is
#: 0.8 mm): with the thumb kept in its range the phone's edge reached 1.2 mm into the thumb's
#: proximal phalanx between the volume's skin points (0.4 mm for the points themselves); at 1.6 mm
#: 0.2 mm, the pads 0.59-0.62 mm off their points (0.21-0.23 mm at 0.8 mm without the range term)
KEY_MARGIN = 0.0016


def _settled(values: np.ndarray) -> np.ndarray:
    """``values`` rounded to SETTLE: the same result on every run.

    numpy's sums are not bitwise reproducible (their SIMD order follows the arrays' alignment in
    memory), so the grasp synthesis returns poses that differ by 1e-16 from run to run; the
    iterative stages after it (polish_contacts' least squares with finite differences and a budget
    of evaluations, the Gauss-Newton of core.intersection with its thresholds) amplified that to
    tens of degrees. Rounding their inputs to a nanometre / nanoradian removes the difference
    (unless a value lies within 1e-16 of a rounding boundary).
    """
    return np.round(np.asarray(values, float) / SETTLE) * SETTLE


def polish_contacts(anatomy, surface, pose: HandPose, wishes, tolerance: float = 1e-8) -> HandPose:
    """The key pose with each wished segment's pad point on its wish point (module docstring).

    pose : HandPose (palm -> object, (15, 3) radians); wishes : [(segment index, (3,) point, metres)]
    tolerance : the least squares' ftol / xtol / gtol (scipy's 1e-8 by default; the contact key's
    intersection avoidance, which keeps the wish, polishes further after a looser one)
    """
    from scipy.optimize import least_squares

    palm, angles = pose.palm.copy(), pose.angles.copy()
    segs = [s for s, _ in wishes]
    targets = np.array([p for _, p in wishes])
    for attempt in range(2):
        for s, target in wishes:
            if s == 0:
                continue
            dofs = _finger_dofs(s)
            idx = tuple(np.array(dofs).T)
            x0 = angles[idx].copy()
            anchor = pad_anchor(anatomy, s)

            def residual(x, s=s, idx=idx, x0=x0, anchor=anchor, target=target):
                a = angles.copy()
                a[idx] = x
                seg = forward_kinematics(anatomy, HandPose(palm, a))[s]
                miss = (seg[:3, :3] @ anchor + seg[:3, 3] - target) * 1e3
                depth = penetration_depth(surface, anatomy, s, seg[None])[0] * 1e3
                limits = limit_excess(a, anatomy.side)[idx] * 1e3 * 0.05
                return np.concatenate([miss, [depth], limits, (x - x0) * (1.0 / np.radians(20.0))])

            angles[idx] = least_squares(residual, x0, x_scale=0.1, max_nfev=60,
                                        ftol=tolerance, xtol=tolerance, gtol=tolerance).x
        miss = _pad_points(anatomy, HandPose(palm, angles), segs) - targets
        if attempt == 1 or np.max(np.linalg.norm(miss, axis=1)) < 2e-4:
            break
        # the fingers cannot reach: translate the hand, keeping every segment out of the object
        base = palm[:3, 3].copy()

        def palm_residual(x, base=base):
            p = palm.copy()
            p[:3, 3] = base + x * 1e-3
            hand = HandPose(p, angles)
            seg = forward_kinematics(anatomy, hand)
            depth = penetration_depths(surface, anatomy, {i: seg[i][None] for i in range(len(seg))})
            m = _pad_points(anatomy, hand, segs) - targets
            return np.concatenate([m.ravel() * 1e3, 3.0 * np.array([d[0] for d in depth.values()]) * 1e3])

        x = least_squares(palm_residual, -miss.mean(axis=0) * 1e3, x_scale=1.0, max_nfev=40).x
        palm[:3, 3] = base + x * 1e-3
    if 0 in segs:                                     # a palm wish: translate the hand onto it
        miss = _pad_points(anatomy, HandPose(palm, angles), [0])[0] - targets[segs.index(0)]
        palm[:3, 3] -= miss
    return HandPose(palm, angles)


# =====================================================================================
# the synthesizer
# =====================================================================================
def _same_anatomy(a, b) -> bool:
    return (a is not None and b is not None and a.side == b.side
            and np.allclose(a.rest_keypoints, b.rest_keypoints, atol=1e-9)
            and np.allclose(a.thickness, b.thickness, atol=1e-9))


def _rigid_interp(c0: np.ndarray, c1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(n, 4, 4): rigid transforms from c0 (w = 0) to c1 (w = 1), linear translation and slerp."""
    out = np.zeros((len(w), 4, 4))
    out[:, :3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([c0[:3, :3], c1[:3, :3]])))(w).as_matrix()
    out[:, :3, 3] = c0[:3, 3] + w[:, None] * (c1[:3, 3] - c0[:3, 3])
    out[:, 3, 3] = 1.0
    return out


class Synthesizer:
    """Hand synthesis for one trained object and one hand, with a cache of the contact keys.

    model : core.animation.TrainedObject; anatomy : core.anatomy.Anatomy (the artist's hand)
    settings : SynthesisSettings

    ``iter_synthesize(animation)`` / ``synthesize(animation)``; keys already computed for the
    same (segments, points to 0.1 mm, state) are reused (``hits`` / ``misses`` count them).
    """

    def __init__(self, model, anatomy, settings: SynthesisSettings | None = None):
        from .anatomy import Anatomy

        _check_model(model)
        if not isinstance(anatomy, Anatomy):
            raise InvalidInputError(f"anatomy must be a core.anatomy.Anatomy, not {type(anatomy).__name__}")
        self.model, self.anatomy = model, anatomy
        self.settings = settings or SynthesisSettings()
        self.cache: dict = {}
        self.hits = self.misses = self.edits = 0
        self._surface = None
        self._priors: dict = {}
        self._rest: dict = {}
        self._replays: dict = {}
        limits = np.radians(joint_limits_deg(anatomy.side))
        self._limits = (limits[..., 0], limits[..., 1])        # (15, 3) radians, the soft joint ranges

    # -- retargeted model parts ------------------------------------------------------------
    @property
    def source_anatomy(self):
        return getattr(self.model, "anatomy", None)

    def _retarget(self, palm, angles) -> HandPose:
        source = self.source_anatomy
        if source is None or _same_anatomy(source, self.anatomy):
            return HandPose(np.asarray(palm, float), np.asarray(angles, float))
        from .retarget import retarget_pose

        out = retarget_pose(HandPose(np.asarray(palm, float), np.asarray(angles, float)), source, self.anatomy)
        return HandPose(out.palm, out.angles)

    def surface(self):
        if self._surface is None:
            from .graspmetrics import ObjectSurface

            v = np.asarray(getattr(self.model, "mesh_vertices", None), dtype=float)
            faces = np.asarray(getattr(self.model, "mesh_faces", None))
            if v.ndim != 2 or len(v) == 0:
                raise InvalidInputError(f"trained object {getattr(self.model, 'name', '?')!r} has no mesh; "
                                        f"train it with --mesh MESH.ply to synthesize contact keys")
            self._surface = ObjectSurface(v, faces, what=f"trained object {getattr(self.model, 'name', '?')!r}")
        return self._surface

    def prior(self, state: int):
        if state not in self._priors:
            prior = self.model.states[state].prior
            if prior is None:
                raise InvalidInputError(f"state {self.model.states[state].name!r} of trained object "
                                        f"{getattr(self.model, 'name', '?')!r} has no hand prior; a contact key "
                                        f"needs one (train with recordings in which the hand holds the object)")
            if not _same_anatomy(getattr(prior, "anatomy", None), self.anatomy):
                prior = prior.retargeted(self.anatomy)
            self._priors[state] = prior
        return self._priors[state]

    def rest_pose(self, state: int) -> HandPose:
        """The state's mean hand pose, retargeted: HandPose(palm -> object, (15, 3))."""
        if state not in self._rest:
            s = self.model.states[state]
            self._rest[state] = self._retarget(s.palm, s.mean_angles)
        return self._rest[state]

    def replay(self, before: int, after: int):
        key = (before, after)
        if key not in self._replays:
            t = self.model.transition(before, after)
            if t is None:
                self._replays[key] = None
            else:
                angles = np.asarray(t.replay_angles, float)
                palm = np.asarray(t.replay_palm, float)
                if angles.ndim != 3 or angles.shape[1:] != (N_JOINTS, 3) or len(angles) == 0 \
                        or palm.shape != (len(angles), 4, 4):
                    raise InvalidInputError(f"trained object {getattr(self.model, 'name', '?')!r}: transition "
                                            f"{before} -> {after} has replay_angles {angles.shape} and replay_palm "
                                            f"{palm.shape}; expected (M, 15, 3) and (M, 4, 4) with M >= 1")
                self._replays[key] = (t, self._retarget(palm, angles))
        return self._replays[key]

    # -- contact keys ------------------------------------------------------------------------
    def key_pose(self, wishes, state: int, parts=None):
        """The contact key of ``wishes`` [(segment name, (3,) point)] in ``state``: (HandPose palm ->
        object, info dict). Cached (module docstring). ``parts``: the object's parts on the key's
        first frame ([core.intersection.Part], poses (1, 4, 4)), for the key's intersection avoidance."""
        wishes = sorted((str(n), np.asarray(p, float)) for n, p in wishes)
        key = (tuple((n, tuple(np.round(p / POINT_ROUND).astype(np.int64))) for n, p in wishes), int(state))
        if key in self.cache:
            self.hits += 1
            pose, info = self.cache[key]
            return pose, dict(info, cached=True)
        began = time.perf_counter()
        segs = [SEGMENT_NAMES.index(n) for n, _ in wishes]
        targets = [(s, p) for s, (_, p) in zip(segs, wishes)]
        start, how = None, "grasp"
        if self.settings.edit_radius > 0:
            names = tuple(n for n, _ in wishes)
            best = np.inf
            for (k_w, k_state), (k_pose, _) in self.cache.items():
                if k_state != key[1] or tuple(n for n, _ in k_w) != names:
                    continue
                d = max(np.linalg.norm(np.array(q) * POINT_ROUND - p) for (_, q), (_, p) in zip(k_w, wishes))
                if d <= self.settings.edit_radius and d < best:
                    best, start = d, k_pose
            if start is not None:
                how = "edited"
                self.edits += 1
        pose, miss = self._solve_key(start, wishes, targets, segs, state, parts)
        if how == "edited" and miss.max() > EDIT_TOLERANCE:
            # polishing the neighbouring key did not reach (a pad more than 1 mm off its point, the
            # avoidance having pushed it away): a new grasp synthesis, and the better of the two
            fresh, fresh_miss = self._solve_key(None, wishes, targets, segs, state, parts)
            if fresh_miss.max() < miss.max():
                pose, miss, how = fresh, fresh_miss, "grasp after edit"
        info = {"segments": [n for n, _ in wishes], "points": [p.tolist() for _, p in wishes], "state": int(state),
                "how": how, "miss_mm": (miss * 1e3).round(3).tolist(),
                "seconds": round(time.perf_counter() - began, 4), "cached": False}
        pose = HandPose(pose.palm.copy(), pose.angles.copy())
        self.cache[key] = (pose, info)
        return pose, dict(info)

    def _solve_key(self, start, wishes, targets, segs, state: int, parts):
        """One contact key: from ``start`` (a HandPose; None: a new grasp synthesis with the wishes
        as the prior's contacts), polished onto the wish points and kept out of the object's
        ``parts``; returns (HandPose, (W,) metres each pad's miss)."""
        surface = self.surface()
        if start is None:
            prior = self.prior(state)
            contacts, weights = list(prior.contacts), list(prior.contact_weights)
            anchor, csigma = prior.contact_anchor.copy(), prior.contact_sigma.copy()
            presence = np.asarray(prior.contact_presence, float).copy()
            for s, p in targets:
                contacts[s], weights[s] = p[None].copy(), np.ones(1)
                anchor[s], csigma[s], presence[s] = pad_anchor(self.anatomy, s), self.settings.contact_sigma, 1.0
            wished = dataclasses.replace(prior, contacts=tuple(contacts), contact_weights=tuple(weights),
                                         contact_anchor=anchor, contact_sigma=csigma, contact_presence=presence)
            gs = self.settings.grasp
            extra = tuple(n for n, _ in wishes if n not in gs.contact_segments and n != "palm")
            gs = dataclasses.replace(gs, seed=int(self.settings.seed), contact_segments=gs.contact_segments + extra)
            result = synthesize_grasp(wished, self.anatomy, surface, gs)
            start = HandPose(_settled(result.pose.palm), _settled(result.pose.angles))
            self.misses += 1
        avoid = self.settings.avoid_penetration and parts
        pose = polish_contacts(self.anatomy, surface, start, targets, POLISH_TOLERANCE if avoid else 1e-8) \
            if self.settings.polish else start
        if avoid:
            # the key itself out of the object as the artist animated it (the grasp and the polish
            # see the model's rest mesh, and the polish only the wished segment): a longer solve with
            # a wider trust region than the shot's, the wishes kept; it stops once a step is predicted
            # to gain less than 1 % (phone_dial: 5 iterations fewer a key); the joints kept within
            # their soft ranges (KEY_RANGE_WEIGHT) and the spheres KEY_MARGIN beyond the surface
            key_settings = dataclasses.replace(self.settings.avoidance, iterations=40, max_turn=0.1,
                                               max_step=0.003, ramp=0, stall=0.01, w_range=KEY_RANGE_WEIGHT,
                                               margin=KEY_MARGIN)
            palm1, angles1, _ = avoid_penetration(self.anatomy, pose.palm[None], pose.angles[None], parts,
                                                  [(sg, np.ones(1, bool), p[None]) for sg, p in targets],
                                                  key_settings)
            pose = HandPose(palm1[0], angles1[0])
        miss = np.linalg.norm(_pad_points(self.anatomy, pose, segs) - np.array([p for _, p in targets]), axis=1)
        return pose, miss

    # -- the shot ------------------------------------------------------------------------------
    def _lifted(self, angles: np.ndarray, palm: np.ndarray, segments) -> np.ndarray:
        """Eq. 6.2's path from one contact key to the next with the wished fingers lifted off the
        surface on the way (ours): their two distal joints extend (in the ratio 1 : 2, as a thumb
        lifts off a key) along sin^2(pi (1 - (1 - t)^1.5)): up quickly (highest at 37 % of the
        path), down softly (arriving at rest as eq. 6.2's profile does), by as much as moves the
        pad ``lift`` (8 mm) at its highest. (sin^2(pi sqrt(t)), what this replaced, put 70 % of the
        lift into the first frame of a 10-frame gap: the phone's thumb IP stepped 7-9.5 degrees
        off every key; over those 10 frames its largest step is now 0.41 of the lift's angle, the first
        0.2.)

        angles : (n, 15, 3) the interpolated path, keys included; palm : (n, 4, 4)
        """
        n = len(angles)
        t = np.linspace(0.0, 1.0, n)
        bump = np.sin(np.pi * (1.0 - (1.0 - t) ** 1.5)) ** 2
        out = angles.copy()
        mid = int(np.argmax(bump))
        for s in sorted(set(int(x) for x in segments)):
            if s == 0:
                continue
            finger = int(np.argwhere(FINGER_SEGMENTS == s)[0][0])
            j1, j2 = (int(j) for j in FINGER_SEGMENTS[finger, 1:] - 1)
            direction = np.zeros((N_JOINTS, 3))
            direction[j1, 0], direction[j2, 0] = np.radians([-10.0, -20.0])
            tip = int(FINGER_SEGMENTS[finger, 2])
            anchor = pad_anchor(self.anatomy, tip)

            def pad(u):
                seg = forward_kinematics(self.anatomy, HandPose(palm[mid], out[mid] + u * direction))[tip]
                return seg[:3, :3] @ anchor + seg[:3, 3]

            start = pad(0.0)
            lo, hi = 0.0, 3.0
            for _ in range(30):
                u = 0.5 * (lo + hi)
                lo, hi = (u, hi) if np.linalg.norm(pad(u) - start) < self.settings.lift else (lo, u)
            out += bump[:, None, None] * (0.5 * (lo + hi)) * direction[None]
        return out

    def _contact_runs(self, animation: ObjectAnimation):
        """[(first, last, [(segment, point)])]: runs of frames with the same active wishes."""
        frames = animation.frame_count
        pieces = []
        for wish in animation.contacts:
            pts = np.full((frames, 3), np.nan)
            for _, a, b in [r for r in _runs(wish.active.astype(int)) if r[0] == 1]:
                first = a
                for f in range(a, b + 2):
                    if f == b + 1 or np.linalg.norm(wish.point[f] - wish.point[first]) > self.settings.split_distance:
                        pts[first:f] = wish.point[first:f].mean(axis=0)
                        first = f
            pieces.append((wish.segment, pts))
        signature = []
        for f in range(frames):
            sig = tuple(sorted((seg, tuple(np.round(pts[f] / POINT_ROUND).astype(np.int64)))
                               for seg, pts in pieces if np.isfinite(pts[f, 0])))
            signature.append(sig)
        runs, start = [], 0
        for f in range(1, frames + 1):
            if f == frames or signature[f] != signature[start]:
                if signature[start]:
                    wishes = [(seg, np.array(q, float) * POINT_ROUND) for seg, q in signature[start]]
                    # the exact mean points (the signature is rounded)
                    exact = {seg: pts[start] for seg, pts in pieces if np.isfinite(pts[start, 0])}
                    runs.append((start, f - 1, [(seg, exact[seg]) for seg, _ in wishes]))
                start = f
        return runs

    def iter_synthesize(self, animation: ObjectAnimation):
        """The job: yields (step, total, label), returns a HandAnimation (module docstring).
        Every step runs with ``settings.blas_threads`` BLAS threads (``core.threads.limited``)."""
        from .threads import limited

        return (yield from limited(self._iter_synthesize(animation), self.settings.blas_threads))

    def _iter_synthesize(self, animation: ObjectAnimation):
        if not isinstance(animation, ObjectAnimation):
            raise InvalidInputError(f"synthesis needs an ObjectAnimation, not {type(animation).__name__}")
        settings = self.settings
        frames, fps = animation.frame_count, animation.fps
        state, transitions = object_timeline(self.model, animation, settings)
        runs = self._contact_runs(animation)
        total = len(runs) + 3
        yield 0, total, f"{frames} frames, {len(transitions)} object transitions, {len(runs)} contact keys"

        def stable_state(f):
            if state[f] >= 0:
                return int(state[f])
            ok = np.flatnonzero(state >= 0)
            return int(ok[np.argmin(np.abs(ok - f))]) if len(ok) else 0

        keys_out = []
        items = []           # (start, end, kind, payload)
        # the wished segments of each contact key, by its first and last frame (for the lift)
        runs_by_start = {a: [SEGMENT_NAMES.index(n) for n, _ in w] for a, _, w in runs}
        runs_by_end = {b: [SEGMENT_NAMES.index(n) for n, _ in w] for _, b, w in runs}
        shot_parts = animation.parts
        if shot_parts is None and not getattr(self.model, "articulation_names", None):
            shot_parts = [Part(self.surface())]
        for i, (a, b, wishes) in enumerate(runs):
            key_parts = None if not shot_parts else [
                Part(pt.surface, None if pt.poses is None else pt.poses[a:a + 1]) for pt in shot_parts]
            pose, info = self.key_pose(wishes, stable_state(a), key_parts)
            info.update(first=a, last=b)
            keys_out.append((a, "contact", info))
            items.append([a, b, "contact", pose])
            yield 1 + i, total, f"contact key {i + 1} of {len(runs)} ({', '.join(n for n, _ in wishes)}, " \
                                f"frames {a}-{b}, {info['how']}{', cached' if info['cached'] else ''})"
        # hand transitions keyed to the artist's object transitions
        for t in transitions:
            rep = self.replay(t.before, t.after)
            if rep is None:
                keys_out.append((int(round(t.midpoint)), "no hand transition",
                                 {"before": t.before, "after": t.after, "midpoint": t.midpoint}))
                continue
            tm, replay = rep
            k = 1.0
            if settings.time_scale == "duration" and tm.object_duration_s > 0 and t.end > t.start:
                k = float(np.clip((t.end - t.start) / fps / tm.object_duration_s,
                                  settings.min_time_scale, settings.max_time_scale))
            hs = int(round(t.midpoint + k * tm.hand_start_s * fps))
            he = int(round(t.midpoint + k * tm.hand_end_s * fps))
            info = {"before": t.before, "after": t.after, "object_start": t.start, "object_end": t.end,
                    "midpoint": t.midpoint, "scale": k, "hand_start": hs, "hand_end": he}
            # contact keys win: clip to the gap around the midpoint
            lo, hi = 0, frames - 1
            for a, b, kind, _ in items:
                if kind != "contact":
                    continue
                if b < t.midpoint:
                    lo = max(lo, b + 1)
                elif a > t.midpoint:
                    hi = min(hi, a - 1)
                else:
                    lo, hi = 1, 0           # the transition happens inside a contact key: held
            c0, c1 = max(hs, lo), min(he, hi)
            if c1 < c0:
                info["dropped"] = "inside a contact key" if lo > hi else "outside the shot"
                keys_out.append((int(round(t.midpoint)), "transition", info))
                continue
            info.update(first=c0, last=c1)
            # replay time of the artist's frames c0 .. c1 + 1 (the frame after the piece is the target's)
            first_s = float(getattr(tm, "replay_first_s", tm.hand_start_s))
            src = ((np.arange(c0, c1 + 2) - t.midpoint) / (k * fps) - first_s) * float(getattr(self.model, "fps", fps))
            keys_out.append((c0, "transition", info))
            items.append([c0, c1, "transition", (replay, src, t.after)])
        items.sort(key=lambda it: (it[0], it[2] != "contact"))
        # overlapping replays: the earlier ends where the later starts
        for i in range(len(items) - 1):
            if items[i][2] == "transition" and items[i][1] >= items[i + 1][0]:
                items[i][1] = items[i + 1][0] - 1
        items = [it for it in items if it[1] >= it[0]]

        angles = np.empty((frames, N_JOINTS, 3))
        palm = np.empty((frames, 4, 4))
        # each replay piece resampled to the artist's frames (its first and last poses are observed poses)
        pieces = {}
        for n_item, (a, b, kind, payload) in enumerate(items):
            if kind == "transition":
                replay, src, after = payload
                src = src[:b - a + 2]              # an overlap may have shortened the piece
                pieces[n_item] = (_resample(replay.angles, src), _resample_poses(replay.palm, src))
        first_state = stable_state(0)
        if items and items[0][2] == "transition":
            # before the first hand transition the hand holds the pose it was observed in when it began
            cur_a, cur_p = pieces[0][0][0].copy(), pieces[0][1][0].copy()
        else:
            rest0 = self.rest_pose(first_state)
            cur_a, cur_p = rest0.angles.copy(), rest0.palm.copy()
        last = -1                      # the last filled frame; cur_* is the pose of frame last + 1's predecessor
        if not items or items[0][0] > 0:
            keys_out.append((0, "freeze", {"state": first_state}))
        for n_item, (a, b, kind, payload) in enumerate(items):
            # the gap last+1 .. a-1
            if a > last + 1:
                if kind == "contact":
                    if last < 0:
                        n = a + 1
                        ia = sqrt_interpolation(cur_a, payload.angles, n)
                        ip = sqrt_pose_interpolation(cur_p, payload.palm, n)
                        angles[:a], palm[:a] = ia[:-1], ip[:-1]
                    else:
                        n = a - last + 1
                        ia = sqrt_interpolation(cur_a, payload.angles, n)
                        ip = sqrt_pose_interpolation(cur_p, payload.palm, n)
                        if n_item > 0 and items[n_item - 1][2] == "contact" and settings.lift > 0 and n > 2:
                            ia = self._lifted(ia, ip, runs_by_start.get(a, []) + runs_by_end.get(last, []))
                        angles[last + 1:a], palm[last + 1:a] = ia[1:-1], ip[1:-1]
                else:
                    angles[last + 1:a], palm[last + 1:a] = cur_a, cur_p
            if kind == "contact":
                angles[a:b + 1], palm[a:b + 1] = payload.angles, payload.palm
                cur_a, cur_p = payload.angles.copy(), payload.palm.copy()
            else:
                part_a, part_p = pieces[n_item]
                nxt = items[n_item + 1] if n_item + 1 < len(items) else None
                if nxt is not None and nxt[2] == "contact":
                    target = nxt[3]
                else:
                    # the pose observed at the replay's end (an observed pose, unlike the state's mean)
                    target = HandPose(part_p[-1], part_a[-1])
                n = b - a + 1
                start_a = angles[a - 1] if a > 0 else cur_a
                if n_item > 0 and items[n_item - 1][2] == "contact" and settings.lift > 0 and n > 4:
                    # leaving a contact key: the wished fingers lift off first (as between keys) over
                    # the replay's first 2 LIFT_LEAD_S (at most two thirds of it), sized on the
                    # replay as it would start from the key
                    lead = min(max(2, int(round(LIFT_LEAD_S * fps))), max(n // 3, 1))
                    m = min(2 * lead + 1, n + 1)
                    offset = (start_a - part_a[0])[None]
                    part_a = part_a.copy()
                    part_a[:m] = self._lifted(part_a[:m] + offset, part_p[:m],
                                              runs_by_end.get(items[n_item - 1][1], [])) - offset
                # the thesis's blend from the pose the hand has (the replay's offset from it spread
                # over the whole transition), kept within the soft joint ranges
                cap = np.radians(settings.blend_max_step_deg) if settings.blend_max_step_deg > 0 else None
                angles[a:b + 1] = blended_transition(part_a, start_a, target.angles, n, settings.alpha,
                                                     self._limits[0], self._limits[1], cap)
                # the palm: the replay's motion, corrected from the current palm to the next one
                start_p = palm[a - 1] if a > 0 else cur_p
                c0 = start_p @ np.linalg.inv(part_p[0])
                c1 = target.palm @ np.linalg.inv(part_p[-1])
                corr = _rigid_interp(c0, c1, np.linspace(0.0, 1.0, n + 1))
                palm[a:b + 1] = (corr @ part_p)[:n]
                cur_a, cur_p = target.angles.copy(), target.palm.copy()
            last = b
        if last < frames - 1:
            angles[last + 1:], palm[last + 1:] = cur_a, cur_p
        if settings.avoid_penetration:
            parts = shot_parts
            if parts:
                yield total - 1, total, "intersection avoidance"
                wishes = [(SEGMENT_NAMES.index(w.segment), w.active, w.point) for w in animation.contacts]
                palm, angles, avoided = avoid_penetration(self.anatomy, _settled(palm), _settled(angles), parts, wishes,
                                                          settings.avoidance)
                keys_out.append((avoided["worst_frame"], "intersection avoidance", avoided))
            else:
                keys_out.append((0, "intersection avoidance", {"skipped": "articulated object without parts"}))
        world = animation.object_pose @ palm
        keys_out.sort(key=lambda k: k[0])
        yield total, total, "hand synthesized"
        return HandAnimation(palm=world, angles=angles, keys=keys_out, palm_object=palm, state=state,
                             transitions=transitions)

    def synthesize(self, animation: ObjectAnimation, progress=None) -> HandAnimation:
        return run_with(self.iter_synthesize(animation), progress)


def _resample(values: np.ndarray, src: np.ndarray) -> np.ndarray:
    """values (M, ...) sampled at fractional indices src (n,) by linear interpolation."""
    m = len(values)
    if m == 1:
        return np.broadcast_to(values[0], (len(src),) + values.shape[1:]).copy()
    src = np.clip(src, 0.0, m - 1.0)
    lo = np.minimum(np.floor(src).astype(int), m - 2)
    f = (src - lo).reshape((-1,) + (1,) * (values.ndim - 1))
    return (1.0 - f) * values[lo] + f * values[lo + 1]


def _resample_poses(poses: np.ndarray, src: np.ndarray) -> np.ndarray:
    """(M, 4, 4) rigid poses at fractional indices src: linear translation, slerp rotation."""
    m = len(poses)
    if m == 1:
        return np.broadcast_to(poses[0], (len(src), 4, 4)).copy()
    out = np.zeros((len(src), 4, 4))
    out[:, :3, :3] = Slerp(np.arange(m), Rotation.from_matrix(poses[:, :3, :3]))(np.clip(src, 0, m - 1)).as_matrix()
    out[:, :3, 3] = _resample(poses[:, :3, 3], src)
    out[:, 3, 3] = 1.0
    return out




def iter_synthesize_hand(model, animation: ObjectAnimation, anatomy, settings: SynthesisSettings | None = None,
                         synthesizer: Synthesizer | None = None):
    """Synthesize the hand for ``animation`` (a job: yields (step, total, label), returns HandAnimation).

    model : core.animation.TrainedObject; anatomy : the artist's hand (core.anatomy.Anatomy);
    synthesizer : a Synthesizer to reuse (its key cache) instead of a new one
    """
    synth = synthesizer or Synthesizer(model, anatomy, settings)
    return (yield from synth.iter_synthesize(animation))


def synthesize_hand(model, animation: ObjectAnimation, anatomy, settings: SynthesisSettings | None = None,
                    progress=None, synthesizer: Synthesizer | None = None) -> HandAnimation:
    """:func:`iter_synthesize_hand` run to its end; progress: optional callable(step, total, label)."""
    return run_with(iter_synthesize_hand(model, animation, anatomy, settings, synthesizer), progress)


__all__ = ["ContactWish", "ObjectAnimation", "SynthesisSettings", "HandAnimation", "Synthesizer",
           "object_timeline", "pad_anchor", "polish_contacts", "iter_synthesize_hand", "synthesize_hand"]
