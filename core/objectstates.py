"""Object states and their transitions (thesis 6.2.2, equation 6.1, figure 6.4; 6.4 the cup's flag).

The first half of the per-object training of chapter 6: which state an
observed object is in on every frame, and where it passes from one state to
another.

Articulated objects (6.2.2). "To measure the distance between two range scans
S1 and S2, we first remove all 3d points that have skin color. For each
remaining point p of scan S1, the closest point q_p in S2 is found after global
ICP alignment":

    d(S1, S2) = sum_{p in S1} ||p - q_p|| + sum_{q in S2} ||q - p_q||      (6.1)

for every pair of frames (the distance matrix, figure 6.4a, dark = similar);
"we compute the standard deviation for each column of the distance matrix
(figure 6.4b). High values indicate frames in which the object is in one of the
two binary states." Where the recording carries articulation values
(``/object/articulation``: ground truth, or ``hoi track-object``'s values of
the registered state meshes, 6.2.1) they segment the frames too, and the two
segmentations are compared (:attr:`ObjectStates.agreement`).

Rigid objects (6.4): "we augment the cup's state space with a binary flag
indicating whether the animated cup is moving or not"; here from the speed of
the object's pose.

Choices the thesis leaves open, and why:

* Scans. A frame's scan is its depth points (``core.scanning.valid_depth_mask``:
  in range, not beside a depth jump) that are not skin (``core.handtracking.frame_skin``
  with ``skin_theta`` 0.15: the samples' pale synthetic hands have p(skin|c) 0.2-0.4,
  the objects below 0.05, measured on frame 30 of the samples; skin grown by
  ``skin_dilate_px`` 2 pixels for mixed edge pixels as ``core.scanning`` does),
  mapped into the object's frame by the frame's object pose and kept inside the
  object mesh's bounding box grown by ``margin`` 30 mm (more than the camera's
  20 mm lens travel; the box is the attached rest mesh's, the closed phone, so
  the opened lid is kept only near its hinge, which still tells the states
  apart: a 100 mm margin that keeps the whole lid moved the phone's midpoints by
  under a frame). Each scan keeps at most ``max_tree_points`` 5000 points (the
  side searched for nearest points, so the distances are not inflated by
  sparse sampling: with 400-point scans on both sides, sampled camera clouds
  had 7-8 mm between frames of one state against 10 mm between states) and
  queries from ``max_points`` 200 of them, uniform random subsets seeded by the
  frame's index (a frame gives the same scan in every range of frames). On
  phone.mcap 100 / 200 / 400 / 800 query points gave the same midpoints within
  0.6 frames, in 3.3 / 5.4 / 11.4 / 12.2 s.
* Alignment (``align``). "pairwise": point-to-point ICP of every pair (Kabsch
  in numpy, correspondences from scipy's cKDTree within ``icp_max_distance``
  10 mm, ``icp_iterations`` 10), from the identity since the object pose has
  aligned the scans already. "reference" (default): every scan is aligned once
  to a reference scan (the frame with the most points), then each scan's tree
  answers every other scan's query points in one vectorised cKDTree call: F
  instead of F^2/2 ICPs. Measured (``benchmarks/bench_objectstates.py``, 200
  query points, 2 cores): camera.mcap 150 frames 0.8 s reference, 6.9 s
  pairwise; phone.mcap 240 frames 5.1 s reference, 53 s pairwise, 4.5 s
  ``none`` (the object poses alone); the phone's worst midpoint error 1.3
  (reference), 2.9 (pairwise), 3.6 frames (none). Sampled camera clouds with
  1 mm / 0.5 degree pose errors: reference and pairwise within 1 frame of the
  truth, ``none`` lost the second transition.
* Visibility (``visibility``, off). A point of S1 counts only where the other
  frame could have seen it (projected into that frame, not on its skin
  pixels). Meant against the hand's occlusion; it moved the phone's
  midpoints by under 0.3 frames at 40 % more time, so it is off.
* Measure (``measure``). The thesis sums; "mean" (default) divides each sum by
  its point count: scans have different sizes (the hand hides more or less of
  the object: 37-80 points on camera.mcap, 476-1270 on phone.mcap), and a sum
  makes a frame with many points far from every other one. "sum" is equation
  6.1 exactly (with the fixed 200 query points the two differ by that factor
  only where a scan has fewer points).
* Segmentation. k-medoids (``states`` 2, the binary states of the thesis)
  on the distance matrix, started from the two frames farthest apart (k > 2: then
  farthest-first). Per frame, with A its nearest medoid and B the second
  nearest, the progress p = (1 + (d_A - d_B) / d(A, B)) / 2 (0 at A, 1/2
  half way to B; the noise floor, which d_A and d_B share, cancels: the plain
  ratio d_A / (d_A + d_B) stayed above 0.4 on noisy sampled clouds); a frame
  is in state A where p < ``state_band`` 0.3, otherwise in transition (-1). The
  column standard deviation of figure 6.4b is computed and plotted as in the
  thesis (on phone.mcap 5.7 mm in the states, 4.4 mm in between) but not
  thresholded: it depends on how many frames each state has (a state seen for
  a few frames has a low deviation all along), the medoids do not. Runs
  shorter than ``min_run_frames`` 3 count as transition; two runs of the same
  state with only transition frames between them are one run (the object went
  part-way and back); leading and trailing transition frames take the state
  of the run beside them.
* Transitions: between two stable runs of different states A -> B, start = the
  last frame of A, end = the first frame of B, midpoint = where p_AB crosses
  1/2 (linear interpolation between frames; float frames of the recording).
  For articulation values s in [0, 1] (normalised by the recording's extremes)
  the same machinery runs with d_A = s, d_B = 1 - s, d(A, B) = 1, so p = s: the
  midpoint is where the articulation crosses half its range, and stable means
  within ``articulation_band`` 0.1 of an extreme. Several articulations: one
  state per combination of extremes (bit i = articulation i at its maximum),
  distances summed over the articulations. The scans' midpoints depend on how
  the visible surface changes, not on the articulation value: on phone.mcap
  they lie 1.0-1.9 frames from the lid's mid crossings (the lid swings from 10
  to 90 % of its travel in 8 frames).
* Agreement: scan clusters are named by the articulation state most of their
  stable frames have; reported are the share of frames stable in both with the
  same state, and per articulation transition the nearest scan transition of
  the same kind and its midpoint difference (frames).
* Motion (every object; the rigid objects' state). Positions and rotation
  matrices are smoothed by a Gaussian of ``smooth_s`` 0.15 s (rotations
  re-orthonormalised by SVD; core.prior's smoothing, robust there to 4 mm /
  4 degree tracking noise), velocities by central differences over the
  frames' timestamps; a frame moves where the speed exceeds ``speed_threshold``
  0.03 m/s or the angular speed ``angular_threshold`` 0.6 rad/s (core.prior's
  firm-grasp thresholds, measured there on the tracked cup sample; the held
  phone and camera sway at under 0.02 m/s), and every moving run is extended
  while the speed stays above ``onset_fraction`` 0.5 of those (hysteresis: the
  onset of an eased start). Runs shorter than ``min_motion_s`` 0.1 s are
  dropped; pauses shorter than ``min_still_s`` 0.3 s between two motions are
  part of the motion (cup.mcap rests 0.13 s at the top of its lift, still held).
  A start of motion is the transition from the first moving frame (start) to
  the first frame above the full thresholds (end), a stop the reverse;
  midpoint = their mean. The cup script's poses (lifted 80-130): moving 77-133
  clean, 76-133 to 77-133 with 2 or 4 mm / degree noise per frame (one of
  three 4 mm seeds also found a spurious motion at the end); 0.1 s smoothing
  gave 78-132 clean but every frame moving at 4 mm noise. An abrupt start is
  widened by about 1.7 sigma (the smoothing).
* Unseen frames: a scan with fewer than ``min_points`` 20 points has NaN
  distances; its distances to the states are interpolated over time for the
  segmentation. Fewer than half the frames seen is an error (wrong pose, mesh
  or skin threshold). The camera sample (camera.mcap) is such a limit: from
  its script's viewpoint no pixel of the lens is in view (its 37-80 non-skin
  points per frame lie on the camera's base and its -X end), so its scans
  cannot show the lens's states (their medoids follow the hand's occlusion);
  its articulation values can.
* Which segmentation is :attr:`ObjectStates.state`: the articulation's where the
  recording has one (the tracked state meshes are the thesis's registration,
  6.2.1), else the scans' where they were computed (``scans=True``), else the
  motion flag (0 still, 1 moving). Scans are computed by default only where the
  recording has articulation values (a rigid object's scans have no states to
  find); ``scans=True`` forces them (an articulated object tracked without
  articulation values).

Units: metres, radians, seconds; frames are indices of the recording (floats
for midpoints).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import FileFormatError, InvalidInputError

FORMAT = "hoi.objectstates"
VERSION = 1
ALIGN_MODES = ("reference", "pairwise", "none")
MEASURES = ("mean", "sum")


@dataclass
class StateSettings:
    """Tolerances of :func:`iter_object_states` (metres, seconds, radians; see the module docstring)."""

    skin_theta: float = 0.15
    skin_dilate_px: int = 2
    margin: float = 0.03
    max_points: int = 200             # query points per scan
    max_tree_points: int = 5000       # points per scan searched (the nearest-point side)
    min_points: int = 20              # a scan with fewer object points is "unseen"
    visibility: bool = False          # count a point only where the other frame could see it
    align: str = "reference"
    measure: str = "mean"
    icp_iterations: int = 10
    icp_max_distance: float = 0.01
    states: int = 2
    state_band: float = 0.3
    articulation_band: float = 0.1
    min_run_frames: int = 3
    speed_threshold: float = 0.03     # m/s
    angular_threshold: float = 0.6    # rad/s
    onset_fraction: float = 0.5
    smooth_s: float = 0.15
    min_motion_s: float = 0.1
    min_still_s: float = 0.3

    def check(self) -> "StateSettings":
        if self.align not in ALIGN_MODES:
            raise InvalidInputError(f"align={self.align!r}: choose one of {', '.join(ALIGN_MODES)}")
        if self.measure not in MEASURES:
            raise InvalidInputError(f"measure={self.measure!r}: choose one of {', '.join(MEASURES)}")
        for name in ("margin", "icp_max_distance", "speed_threshold", "angular_threshold", "smooth_s",
                     "min_motion_s", "min_still_s", "skin_theta"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InvalidInputError(f"{name}={value!r}: must be a finite number >= 0")
        for name in ("state_band", "articulation_band", "onset_fraction"):
            value = getattr(self, name)
            if not (0 < value < 0.5 or (name == "onset_fraction" and 0 < value <= 1)):
                raise InvalidInputError(f"{name}={value!r}: must lie in "
                                        + ("(0, 1]" if name == "onset_fraction" else "(0, 0.5)"))
        if int(self.states) < 2:
            raise InvalidInputError(f"states={self.states!r}: an object has at least 2 states")
        if int(self.max_points) < 3 or int(self.min_points) < 1:
            raise InvalidInputError("max_points must be >= 3 and min_points >= 1")
        return self


@dataclass
class Transition:
    """A passage between two states: frames start <= midpoint <= end (float frames of the
    recording), the states before and after (indices into state_names), kind "articulation"
    (a state change of the object) or "motion" (a start or stop of the object's motion)."""

    start: float
    end: float
    midpoint: float
    before: int
    after: int
    kind: str

    def to_dict(self) -> dict:
        return {"start": float(self.start), "end": float(self.end), "midpoint": float(self.midpoint),
                "before": int(self.before), "after": int(self.after), "kind": str(self.kind)}

    @classmethod
    def from_dict(cls, d: dict) -> "Transition":
        return cls(float(d["start"]), float(d["end"]), float(d["midpoint"]), int(d["before"]),
                   int(d["after"]), str(d["kind"]))


@dataclass
class ObjectStates:
    """The states of an observed object, frame by frame (F frames of the recording).

    frames (F,) int: the recording's frame indices; timestamps_ns (F,) int64; fps: frames/s
    distances (F, F) float or None: equation 6.1 per pair (metres; mean or sum, ``measure``),
        NaN for unseen frames (fewer than min_points object points)
    column_std (F,) float or None: standard deviation of each column (figure 6.4b), metres
    point_counts (F,) int or None: points of each scan
    state (F,) int: index into state_names, -1 in transitions (the primary segmentation, see ``source``)
    state_names [str]; extremes {articulation: (min, max)} (radians or metres) of the recording
    transitions [Transition]: the primary segmentation's
    source: "articulation", "scans" or "motion": where state and transitions come from
    scan_state (F,) int or None, scan_transitions [Transition]: from the distance matrix
    articulation_state (F,) int or None, articulation_transitions [Transition]
    moving (F,) bool; speed (F,) m/s; angular_speed (F,) rad/s; motion_transitions [Transition]
    agreement: {"frames_compared", "frame_agreement", "matched", "midpoint_differences",
        "max_midpoint_difference", "scan_to_articulation"} or {} (no articulation or no scans)
    settings: the StateSettings as a dict; seconds: {step: wall seconds}
    """

    frames: np.ndarray
    timestamps_ns: np.ndarray
    fps: float
    state: np.ndarray
    state_names: list
    transitions: list
    source: str
    moving: np.ndarray
    speed: np.ndarray
    angular_speed: np.ndarray
    motion_transitions: list = field(default_factory=list)
    distances: np.ndarray | None = None
    column_std: np.ndarray | None = None
    point_counts: np.ndarray | None = None
    scan_state: np.ndarray | None = None
    scan_transitions: list = field(default_factory=list)
    articulation_state: np.ndarray | None = None
    articulation_transitions: list = field(default_factory=list)
    articulation: dict | None = None
    extremes: dict = field(default_factory=dict)
    agreement: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    path: str = ""

    @property
    def frame_count(self) -> int:
        return len(self.frames)

    def to_dict(self) -> dict:
        """Plain lists, floats and strings (JSON-ready; NaN stays a float NaN)."""
        def arr(a):
            return None if a is None else np.asarray(a).tolist()

        return {"format": FORMAT, "version": VERSION, "path": self.path,
                "frames": arr(self.frames), "timestamps_ns": arr(self.timestamps_ns), "fps": float(self.fps),
                "state": arr(self.state), "state_names": list(self.state_names),
                "transitions": [t.to_dict() for t in self.transitions], "source": self.source,
                "moving": arr(self.moving), "speed": arr(self.speed), "angular_speed": arr(self.angular_speed),
                "motion_transitions": [t.to_dict() for t in self.motion_transitions],
                "distances": arr(self.distances), "column_std": arr(self.column_std),
                "point_counts": arr(self.point_counts), "scan_state": arr(self.scan_state),
                "scan_transitions": [t.to_dict() for t in self.scan_transitions],
                "articulation_state": arr(self.articulation_state),
                "articulation_transitions": [t.to_dict() for t in self.articulation_transitions],
                "articulation": None if self.articulation is None else
                {k: arr(v) for k, v in self.articulation.items()},
                "extremes": {k: [float(a), float(b)] for k, (a, b) in self.extremes.items()},
                "agreement": _plain(self.agreement), "settings": dict(self.settings),
                "seconds": {k: float(v) for k, v in self.seconds.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "ObjectStates":
        """The inverse of :meth:`to_dict`; FileFormatError when ``d`` is not object states."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise FileFormatError(f"not object states (expected format {FORMAT!r}); was it written by "
                                  "ObjectStates.to_dict?")
        if d.get("version") != VERSION:
            raise FileFormatError(f"object states version {d.get('version')!r}: this HOI Animator reads "
                                  f"version {VERSION}; train the object again")
        try:
            required = ("frames", "timestamps_ns", "state", "moving", "speed", "angular_speed")

            def arr(key, dtype):
                v = d[key] if key in required else d.get(key)
                if v is None and key in required:
                    raise ValueError(f"{key} is missing")
                return None if v is None else np.asarray(v, dtype=dtype)

            trans = [Transition.from_dict(t) for t in d["transitions"]]
            return cls(frames=arr("frames", np.int64), timestamps_ns=arr("timestamps_ns", np.int64),
                       fps=float(d["fps"]), state=arr("state", np.int64), state_names=list(d["state_names"]),
                       transitions=trans, source=str(d["source"]), moving=arr("moving", bool),
                       speed=arr("speed", float), angular_speed=arr("angular_speed", float),
                       motion_transitions=[Transition.from_dict(t) for t in d["motion_transitions"]],
                       distances=arr("distances", float), column_std=arr("column_std", float),
                       point_counts=arr("point_counts", np.int64), scan_state=arr("scan_state", np.int64),
                       scan_transitions=[Transition.from_dict(t) for t in d["scan_transitions"]],
                       articulation_state=arr("articulation_state", np.int64),
                       articulation_transitions=[Transition.from_dict(t) for t in d["articulation_transitions"]],
                       articulation=None if d.get("articulation") is None else
                       {k: np.asarray(v, float) for k, v in d["articulation"].items()},
                       extremes={k: (float(v[0]), float(v[1])) for k, v in d["extremes"].items()},
                       agreement=dict(d.get("agreement") or {}), settings=dict(d.get("settings") or {}),
                       seconds=dict(d.get("seconds") or {}), path=str(d.get("path", "")))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise FileFormatError(f"object states are damaged ({type(exc).__name__}: {exc}); train the "
                                  "object again") from None


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


# =====================================================================================
# Scans


def frame_scan(frame, calibration, bounds: np.ndarray, settings: StateSettings,
               object_pose: np.ndarray | None = None, with_hidden: bool = False):
    """A frame's object scan in the object frame: (N, 3) metres, N <= settings.max_points;
    with ``with_hidden`` also the (H, W) bool pixels hidden by the hand (skin, grown).

    frame : core.recording.Frame (depth, color); calibration : its CameraCalibration
    bounds : (2, 3) the object mesh's box (min, max corner) in the object frame, metres
    object_pose : (4, 4) object -> camera; default ``frame.object_pose``
    """
    from scipy.ndimage import binary_dilation

    from .handtracking import frame_skin
    from .scanning import ScanSettings, backproject, valid_depth_mask
    from .transforms import invert_transform, transform_points

    pose = frame.object_pose if object_pose is None else object_pose
    mask = valid_depth_mask(frame.depth, ScanSettings())
    skin = np.zeros(mask.shape, bool)
    if frame.color is not None:
        skin = frame_skin(frame, settings.skin_theta)
        if settings.skin_dilate_px > 0 and skin.any():
            skin = binary_dilation(skin, iterations=int(settings.skin_dilate_px))
        mask &= ~skin
    points = transform_points(invert_transform(pose), backproject(frame.depth, calibration.K, mask))
    lo, hi = bounds[0] - settings.margin, bounds[1] + settings.margin
    points = points[np.all((points >= lo) & (points <= hi), axis=1)]
    points = _subset(points, settings.max_tree_points, int(frame.index))
    return (points, skin) if with_hidden else points


def _subset(points: np.ndarray, count: int, seed: int) -> np.ndarray:
    """At most ``count`` of (N, 3) points, a uniform random subset seeded by ``seed`` (order kept)."""
    if len(points) <= count:
        return points
    rng = np.random.default_rng(seed)
    return points[np.sort(rng.choice(len(points), int(count), replace=False))]


def _kabsch(p: np.ndarray, q: np.ndarray):
    """Rotation (3, 3) and translation (3,) minimising sum ||R p + t - q||^2 (numpy SVD)."""
    cp, cq = p.mean(axis=0), q.mean(axis=0)
    u, _, vt = np.linalg.svd((p - cp).T @ (q - cq))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, cq - r @ cp


def icp_point_to_point(source: np.ndarray, tree, iterations: int, max_distance: float):
    """Point-to-point ICP of (N, 3) ``source`` onto the scan in cKDTree ``tree``, from the identity:
    (R (3, 3), t (3,)). Pairs farther than ``max_distance`` (metres) are ignored."""
    r, t = np.eye(3), np.zeros(3)
    target = tree.data
    for _ in range(int(iterations)):
        moved = source @ r.T + t
        dist, idx = tree.query(moved, distance_upper_bound=max_distance)
        ok = np.isfinite(dist)
        if ok.sum() < 3:
            break
        dr, dt = _kabsch(moved[ok], target[idx[ok]])
        r, t = dr @ r, dr @ t + dt
        if np.linalg.norm(dt) < 1e-6 and abs(np.trace(dr) - 3.0) < 1e-10:
            break
    return r, t


@dataclass
class Views:
    """Where each frame could see the object: the pinhole K (3, 3), the object poses (F, 4, 4)
    object -> camera and (F, H, W) bool masks of the pixels hidden by the hand (its skin, grown).
    A point of one scan counts in its distance to another frame's scan only where that frame
    could have seen it (see the module docstring, "Visibility")."""

    K: np.ndarray
    poses: np.ndarray
    hidden: np.ndarray

    def visible(self, n: int, points: np.ndarray) -> np.ndarray:
        """(P,) bool: which (P, 3) object-frame points frame ``n`` could see (in its image, not hidden)."""
        cam = points @ self.poses[n, :3, :3].T + self.poses[n, :3, 3]
        h, w = self.hidden.shape[1:]
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.rint(self.K[0, 0] * cam[:, 0] / cam[:, 2] + self.K[0, 2])
            v = np.rint(self.K[1, 1] * cam[:, 1] / cam[:, 2] + self.K[1, 2])
        inside = (cam[:, 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        out = np.zeros(len(points), bool)
        out[inside] = ~self.hidden[n, v[inside].astype(int), u[inside].astype(int)]
        return out


def _reduce(dist: np.ndarray, measure: str) -> float:
    if not len(dist):
        return np.nan
    return float(dist.mean() if measure == "mean" else dist.sum())


def iter_distance_matrix(scans: list, settings: StateSettings | None = None, views: Views | None = None):
    """Job: the distance matrix of equation 6.1 between scans; yields (step, total, label) per row
    and returns (F, F) float (metres): symmetric, 0 on the diagonal, NaN for scans with fewer
    than settings.min_points points (and pairs that share no visible point).

    scans : F arrays (N_i, 3), metres, roughly aligned (the object frame)
    views : None, or the frames' :class:`Views`: then a point of scan i counts in d(S_i, S_j)
        only where frame j could have seen it
    """
    from scipy.spatial import cKDTree

    settings = (settings or StateSettings()).check()
    F = len(scans)
    scans = [np.asarray(s, dtype=float).reshape(-1, 3) for s in scans]
    seen = np.array([len(s) >= settings.min_points for s in scans])
    D = np.full((F, F), np.nan)
    idx = np.flatnonzero(seen)
    D[idx, idx] = 0.0
    if not len(idx):
        return D
    queries = [_subset(s, settings.max_points, i) for i, s in enumerate(scans)]
    if settings.align == "pairwise":
        trees = [cKDTree(s) if ok else None for s, ok in zip(scans, seen)]
        for n, i in enumerate(idx):
            for j in idx[n + 1:]:
                si, sj = queries[i], queries[j]
                if views is not None:
                    si, sj = si[views.visible(j, si)], sj[views.visible(i, sj)]
                if len(si) < 3 or len(sj) < 3:
                    continue
                r, t = icp_point_to_point(si, trees[j], settings.icp_iterations, settings.icp_max_distance)
                d_ij, _ = trees[j].query(si @ r.T + t)
                d_ji, _ = trees[i].query((sj - t) @ r)
                D[i, j] = D[j, i] = _reduce(d_ij, settings.measure) + _reduce(d_ji, settings.measure)
            yield n + 1, len(idx), f"distance matrix: frame {n + 1} of {len(idx)} (pairwise ICP)"
        return D
    aligned = list(scans)
    moved = list(queries)
    if settings.align == "reference":
        ref = idx[int(np.argmax([len(scans[i]) for i in idx]))]
        ref_tree = cKDTree(scans[ref])
        for i in idx:
            if i != ref:
                r, t = icp_point_to_point(queries[i], ref_tree, settings.icp_iterations, settings.icp_max_distance)
                aligned[i], moved[i] = scans[i] @ r.T + t, queries[i] @ r.T + t
    # every scan's query points at once against each scan (one vectorised query per scan):
    # sums[k, n] = sum over p in S_k (visible in frame n) of ||p - q_p(S_n)||, cnt[k, n] their number
    raw = np.concatenate([queries[i] for i in idx])
    allp = np.concatenate([moved[i] for i in idx])
    owner = np.repeat(np.arange(len(idx)), [len(queries[i]) for i in idx])
    sums = np.zeros((len(idx), len(idx)))
    cnt = np.zeros((len(idx), len(idx)))
    for n, i in enumerate(idx):
        dist, _ = cKDTree(aligned[i]).query(allp, workers=-1)
        weight = np.ones(len(allp)) if views is None else views.visible(i, raw).astype(float)
        sums[:, n] = np.bincount(owner, weights=dist * weight, minlength=len(idx))
        cnt[:, n] = np.bincount(owner, weights=weight, minlength=len(idx))
        yield n + 1, len(idx), f"distance matrix: frame {n + 1} of {len(idx)} ({settings.align})"
    with np.errstate(invalid="ignore", divide="ignore"):
        part = np.where(cnt > 0, sums / cnt if settings.measure == "mean" else sums, np.nan)
    sym = part + part.T
    np.fill_diagonal(sym, 0.0)
    D[np.ix_(idx, idx)] = sym
    return D


def distance_matrix(scans: list, settings: StateSettings | None = None, views: Views | None = None) -> np.ndarray:
    """(F, F) equation 6.1 between scans (plain wrapper of :func:`iter_distance_matrix`)."""
    from .jobs import run

    return run(iter_distance_matrix(scans, settings, views))


def column_std(distances: np.ndarray) -> np.ndarray:
    """(F,) standard deviation of each column of the distance matrix (figure 6.4b), NaN ignored."""
    D = np.asarray(distances, dtype=float)
    with np.errstate(invalid="ignore"):
        out = np.full(D.shape[1], np.nan)
        ok = np.isfinite(D).sum(axis=0) > 1
        out[ok] = np.nanstd(D[:, ok], axis=0)
    return out


# =====================================================================================
# Segmentation


def k_medoids(distances: np.ndarray, k: int = 2, iterations: int = 50) -> np.ndarray:
    """(k,) frame indices of medoids of the (F, F) distance matrix (NaN rows never chosen):
    started from the two frames farthest apart (then farthest-first), alternating assignment
    and medoid update until nothing changes."""
    D = np.asarray(distances, dtype=float)
    seen = np.flatnonzero(np.isfinite(np.diag(D)))
    if len(seen) < k:
        raise InvalidInputError(f"only {len(seen)} frames have object points; {k} states need at least {k}")
    S = D[np.ix_(seen, seen)]
    a, b = np.unravel_index(np.argmax(S), S.shape)
    med = [int(a), int(b)]
    while len(med) < k:
        med.append(int(np.argmax(S[:, med].min(axis=1))))
    med = np.array(med[:k])
    for _ in range(iterations):
        label = np.argmin(S[:, med], axis=1)
        new = med.copy()
        for c in range(k):
            members = np.flatnonzero(label == c)
            if len(members):
                new[c] = members[np.argmin(S[np.ix_(members, members)].sum(axis=0))]
        if np.array_equal(new, med):
            break
        med = new
    return seen[med]


def _runs(values: np.ndarray):
    """[(value, first, last)] of runs of equal values."""
    values = np.asarray(values)
    if not len(values):
        return []
    cut = np.flatnonzero(np.diff(values) != 0) + 1
    starts = np.r_[0, cut]
    ends = np.r_[cut - 1, len(values) - 1]
    return [(int(values[s]), int(s), int(e)) for s, e in zip(starts, ends)]


def segment(state_distance: np.ndarray, state_gap: np.ndarray, band: float, min_run: int, frames=None,
            kind: str = "articulation"):
    """States and transitions from per-frame distances to each state.

    state_distance : (F, k) float >= 0, distance of every frame to each state (NaN: unknown,
        interpolated over time from the neighbours)
    state_gap : (k, k) distances between the states themselves (the medoids' distances)
    band : a frame is in its nearest state A where its progress towards the second nearest B,
        p = (1 + (d_A - d_B) / gap_AB) / 2, is below band (p = 0 at A, 1/2 half way)
    min_run : stable runs shorter than this many frames count as transition
    frames : (F,) recording frame indices (float midpoints are in these), default 0..F-1
    Returns (state (F,) int, -1 in transitions; [Transition]).
    """
    d = np.asarray(state_distance, dtype=float).copy()
    gap = np.asarray(state_gap, dtype=float)
    F, k = d.shape
    frames = np.arange(F, dtype=float) if frames is None else np.asarray(frames, dtype=float)
    for c in range(k):
        bad = ~np.isfinite(d[:, c])
        if bad.all():
            raise InvalidInputError("no frame has a known distance to the object's states")
        if bad.any():
            d[bad, c] = np.interp(frames[bad], frames[~bad], d[~bad, c])

    def progress(rows, a, b):
        g = gap[a, b] if gap[a, b] > 0 else 1.0
        return np.clip(0.5 * (1.0 + (d[rows, a] - d[rows, b]) / g), 0.0, 1.0)

    order = np.argsort(d, axis=1)
    near, second = order[:, 0], order[:, 1]
    rows = np.arange(F)
    p = np.clip(0.5 * (1.0 + (d[rows, near] - d[rows, second])
                       / np.where(gap[near, second] > 0, gap[near, second], 1.0)), 0.0, 1.0)
    state = np.where(p < band, near, -1)
    for value, a, b in _runs(state):
        if value >= 0 and b - a + 1 < min_run:
            state[a:b + 1] = -1
    stable = [(v, a, b) for v, a, b in _runs(state) if v >= 0]
    # merge runs of the same state separated by transition frames only
    merged = []
    for v, a, b in stable:
        if merged and merged[-1][0] == v:
            merged[-1] = (v, merged[-1][1], b)
        else:
            merged.append((v, a, b))
    out = np.full(F, -1)
    transitions = []
    for n, (v, a, b) in enumerate(merged):
        out[a:b + 1] = v
        if n == 0:
            out[:a] = v
        if n == len(merged) - 1:
            out[b + 1:] = v
        if n:
            pv, pa, pb = merged[n - 1]
            seg = np.arange(pb, a + 1)
            r = progress(seg, pv, v)
            f = frames[seg]
            up = np.flatnonzero((r[:-1] < 0.5) & (r[1:] >= 0.5))
            if len(up):
                m = up[0]
                w = (0.5 - r[m]) / (r[m + 1] - r[m])
                mid = f[m] + w * (f[m + 1] - f[m])
            else:
                mid = 0.5 * (f[0] + f[-1])
            transitions.append(Transition(float(frames[pb]), float(frames[a]), float(mid), int(pv), int(v), kind))
    return out, transitions


def articulation_distances(values: dict, extremes: dict):
    """(F, 2**A) distances of every frame to the combinations of the articulations' extremes
    (state bit i = articulation i at its maximum), (2**A, 2**A) the states' distances and the
    state names; values {name: (F,)}, extremes {name: (min, max)}."""
    names = sorted(values)
    s = []
    for n in names:
        lo, hi = extremes[n]
        span = hi - lo
        v = np.asarray(values[n], dtype=float)
        s.append((v - lo) / span if span > 0 else np.zeros_like(v))
    s = np.stack(s, axis=1)                               # (F, A) in [0, 1]
    codes = np.arange(2 ** len(names))
    bits = (codes[:, None] >> np.arange(len(names))[None, :]) & 1      # (S, A)
    d = np.abs(s[:, None, :] - bits[None, :, :]).sum(axis=2)           # (F, S)
    state_names = [", ".join(f"{n}={extremes[n][b]:.4g}" for n, b in zip(names, row)) for row in bits]
    gap = np.abs(bits[:, None, :] - bits[None, :, :]).sum(axis=2).astype(float)
    return d, gap, state_names


def motion(poses: np.ndarray, times_s: np.ndarray, settings: StateSettings):
    """Moving flag of an object from its poses.

    poses (F, 4, 4) object -> camera; times_s (F,) seconds.
    Returns (moving (F,) bool, speed (F,) m/s, angular speed (F,) rad/s, [Transition] with
    frame positions 0..F-1 (the caller maps them to recording frames)).
    """
    from scipy.ndimage import gaussian_filter1d
    from scipy.spatial.transform import Rotation

    poses = np.asarray(poses, dtype=float)
    t = np.asarray(times_s, dtype=float)
    F = len(poses)
    dt = np.median(np.diff(t)) if F > 1 else 1.0
    sigma = settings.smooth_s / dt if dt > 0 else 0.0
    pos, rot = poses[:, :3, 3], poses[:, :3, :3]
    if sigma > 0 and F > 1:
        pos = gaussian_filter1d(pos, sigma, axis=0, mode="nearest")
        rot = gaussian_filter1d(rot, sigma, axis=0, mode="nearest")
        u, _, vt = np.linalg.svd(rot)
        fix = np.ones((F, 3))
        fix[:, 2] = np.sign(np.linalg.det(u @ vt))
        rot = (u * fix[:, None, :]) @ vt
    if F < 2:
        zero = np.zeros(F)
        return np.zeros(F, bool), zero, zero.copy(), []
    speed = np.linalg.norm(np.gradient(pos, t, axis=0), axis=1)
    step = Rotation.from_matrix(np.einsum("fij,fkj->fik", rot[1:], rot[:-1])).magnitude() / np.diff(t)
    angular = np.empty(F)
    angular[0], angular[-1] = step[0], step[-1]
    angular[1:-1] = 0.5 * (step[1:] + step[:-1])
    high = (speed > settings.speed_threshold) | (angular > settings.angular_threshold)
    low = ((speed > settings.onset_fraction * settings.speed_threshold)
           | (angular > settings.onset_fraction * settings.angular_threshold))
    moving = np.zeros(F, bool)
    min_len = settings.min_motion_s / dt if dt > 0 else 1
    for v, a, b in _runs(low.astype(int)):
        if v == 1 and high[a:b + 1].any() and (b - a + 1) >= min_len:
            moving[a:b + 1] = True
    max_pause = settings.min_still_s / dt if dt > 0 else 0
    for v, a, b in _runs(moving.astype(int)):
        if v == 0 and a > 0 and b < F - 1 and (b - a + 1) < max_pause:
            moving[a:b + 1] = True          # a moment's pause inside one motion
    transitions = []
    for v, a, b in _runs(moving.astype(int)):
        if v != 1:
            continue
        core = np.flatnonzero(high[a:b + 1]) + a
        c1, c2 = int(core[0]), int(core[-1])
        if a > 0:
            transitions.append(Transition(float(a), float(c1), 0.5 * (a + c1), 0, 1, "motion"))
        if b < F - 1:
            transitions.append(Transition(float(c2), float(b), 0.5 * (c2 + b), 1, 0, "motion"))
    return moving, speed, angular, transitions


def _remap(transitions, frames):
    """Transitions at positions 0..F-1 -> recording frames (linear between the chosen frames)."""
    pos = np.arange(len(frames), dtype=float)
    fr = np.asarray(frames, dtype=float)
    return [Transition(float(np.interp(t.start, pos, fr)), float(np.interp(t.end, pos, fr)),
                       float(np.interp(t.midpoint, pos, fr)), t.before, t.after, t.kind) for t in transitions]


def compare(scan_state, scan_transitions, art_state, art_transitions, n_art_states: int) -> dict:
    """Agreement of the scan-based with the articulation-based segmentation; the scan states are
    renamed to the articulation state most of their stable frames have (scan_to_articulation)."""
    scan_state = np.asarray(scan_state)
    art_state = np.asarray(art_state)
    both = (scan_state >= 0) & (art_state >= 0)
    mapping = {}
    for c in np.unique(scan_state[scan_state >= 0]):
        votes = np.bincount(art_state[both & (scan_state == c)], minlength=n_art_states)
        mapping[int(c)] = int(np.argmax(votes)) if votes.sum() else -1
    named = np.array([mapping.get(int(s), -1) if s >= 0 else -1 for s in scan_state])
    agree = float(np.mean(named[both] == art_state[both])) if both.any() else float("nan")
    diffs, matched = [], 0
    for t in art_transitions:
        cands = [s for s in scan_transitions if (mapping.get(s.before), mapping.get(s.after)) == (t.before, t.after)]
        if cands:
            best = min(cands, key=lambda s: abs(s.midpoint - t.midpoint))
            diffs.append(float(best.midpoint - t.midpoint))
            matched += 1
        else:
            diffs.append(float("nan"))
    finite = [abs(x) for x in diffs if np.isfinite(x)]
    return {"frames_compared": int(both.sum()), "frame_agreement": agree,
            "transitions_scan": len(scan_transitions), "transitions_articulation": len(art_transitions),
            "matched": matched, "midpoint_differences": diffs,
            "max_midpoint_difference": max(finite) if finite else float("nan"),
            "scan_to_articulation": {str(k): v for k, v in mapping.items()}}


# =====================================================================================
# The job


def _object_poses(object_path, stamps):
    """{timestamp: (4, 4)} and {timestamp: articulation dict} of an object recording."""
    from .recording import OBJECT_POSE, open_recording

    object_path = str(object_path)
    if not Path(object_path).is_file():
        raise FileFormatError(f"{object_path}: object recording not found")
    poses, arts = {}, {}
    with open_recording(object_path) as orec:
        if not orec.channels.get(OBJECT_POSE):
            raise InvalidInputError(f"{object_path}: the recording has no {OBJECT_POSE}; make it with "
                                    "'hoi track-object REC.mcap -o OBJECT.mcap'")
        mesh = orec.object_mesh()
        for f in orec.iter_frames():
            if f.object_pose is not None and f.timestamp_ns in stamps:
                poses[f.timestamp_ns] = f.object_pose
                if f.articulation:
                    arts[f.timestamp_ns] = f.articulation
    return poses, arts, mesh


def iter_object_states(path, object_path=None, mesh=None, start: int = 0, stop: int | None = None,
                       step: int = 1, settings: StateSettings | None = None, scans: bool | None = None):
    """Job: the states of the object in a recording; yields (step, total, label), returns
    :class:`ObjectStates`.

    path : a recording with depth and colour (a capture) and /object/pose, or without it when
        ``object_path`` gives the poses
    object_path : a recording with /object/pose (``hoi track-object``'s output), paired by
        timestamp; its /object/articulation, when it has one, is used instead of path's
    mesh : (vertices (V, 3), faces) object frame, metres; default the "object.ply" attachment
        of path (or of object_path); only its bounds are used
    start, stop, step : the frames (as ``range``); step > 1 subsamples
    scans : compute the distance matrix; None: where the recording has articulation values
    """
    import time

    from .recording import ARTICULATION, OBJECT_POSE, open_recording

    settings = (settings or StateSettings()).check()
    path = str(path)
    if not Path(path).is_file():
        raise FileFormatError(f"{path}: recording not found")
    seconds = {}
    t0 = time.perf_counter()
    with open_recording(path) as rec:
        try:
            indices = range(rec.frame_count)[slice(start, stop, step)]
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"{path}: frames start={start!r}, stop={stop!r}, step={step!r}: {exc}") from None
        if step is not None and step <= 0:
            raise InvalidInputError(f"{path}: step={step!r} must be positive")
        stamps = {int(rec.timestamps_ns[i]) for i in indices}
        if object_path is None:
            if not rec.channels.get(OBJECT_POSE):
                raise InvalidInputError(
                    f"{path}: the recording has no {OBJECT_POSE}; track the object first ('hoi track-object "
                    f"{Path(path).name} -o OBJECT.mcap') and give it as object_path (--object OBJECT.mcap)")
            poses_by_t, arts_by_t = None, None
        else:
            poses_by_t, arts_by_t, omesh = _object_poses(object_path, stamps)
            if mesh is None:
                mesh = omesh
        if mesh is None:
            mesh = rec.object_mesh()
        if mesh is None:
            raise InvalidInputError(f"{path}: the recording has no object mesh attachment ('object.ply'); "
                                    "give the object's mesh (mesh=(vertices, faces), --mesh MESH.ply)")
        vertices = np.asarray(mesh[0], dtype=float)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 1 or not np.all(np.isfinite(vertices)):
            raise InvalidInputError(f"mesh vertices must be a finite (V, 3) array, not shape {vertices.shape}")
        bounds = np.stack([vertices.min(axis=0), vertices.max(axis=0)])
        has_art = bool(rec.channels.get(ARTICULATION)) or bool(arts_by_t)
        want_scans = has_art if scans is None else bool(scans)
        fps = rec.fps
        frames, times, poses, arts, clouds, hidden = [], [], [], [], [], []
        K = rec.calibration.K
        total_read = len(indices)
        for n, frame in enumerate(rec.iter_frames(start, stop, step)):
            t = frame.timestamp_ns
            if poses_by_t is None:
                pose = frame.object_pose
                if pose is None:
                    raise InvalidInputError(f"{path}: frame {frame.index} has no {OBJECT_POSE}; every frame "
                                            "needs it (track the whole recording, or choose the tracked frames)")
                art = frame.articulation
            else:
                pose = poses_by_t.get(t)
                if pose is None:
                    continue
                art = arts_by_t.get(t, frame.articulation) if arts_by_t else frame.articulation
            frames.append(frame.index)
            times.append(t)
            poses.append(pose)
            arts.append(art)
            if want_scans:
                cloud, hide = frame_scan(frame, rec.calibration, bounds, settings, pose, with_hidden=True)
                clouds.append(cloud)
                if settings.visibility:
                    hidden.append(hide)
            yield n + 1, total_read + 2, f"frame {frame.index}: " + (
                f"{len(clouds[-1])} object points" if want_scans else "pose")
    seconds["read"] = time.perf_counter() - t0
    F = len(frames)
    if F < max(3, settings.min_run_frames):
        raise InvalidInputError(
            f"{path}: only {F} frames" + (f" pair with {object_path} by timestamp" if object_path else "")
            + f"; object states need at least {max(3, settings.min_run_frames)} (choose more frames)")
    frames = np.asarray(frames, np.int64)
    times = np.asarray(times, np.int64)
    poses = np.stack(poses)

    # articulation values
    articulation, extremes, art_state, art_trans, art_names, art_d = None, {}, None, [], None, None
    if has_art:
        names = sorted({k for a in arts if a for k in a})
        if names:
            articulation = {}
            for name in names:
                v = np.array([a.get(name, np.nan) if a else np.nan for a in arts], dtype=float)
                if np.isfinite(v).sum() < 2:
                    continue
                if not np.isfinite(v).all():
                    ok = np.isfinite(v)
                    v[~ok] = np.interp(frames[~ok], frames[ok], v[ok])
                articulation[name] = v
                extremes[name] = (float(v.min()), float(v.max()))
            if articulation:
                art_d, art_gap, art_names = articulation_distances(articulation, extremes)
                art_state, art_trans = segment(art_d, art_gap, settings.articulation_band,
                                               settings.min_run_frames, frames, "articulation")
            else:
                articulation = None

    # scans
    D = std = counts = scan_state = None
    scan_trans = []
    if want_scans:
        counts = np.array([len(c) for c in clouds], np.int64)
        seen = counts >= settings.min_points
        if seen.sum() < max(settings.states, F // 2 + 1):
            raise InvalidInputError(
                f"{path}: only {int(seen.sum())} of {F} frames have at least {settings.min_points} object points "
                f"(not skin, within {settings.margin * 1000:.0f} mm of the object's box at its pose); check "
                "the object's pose (/object/pose, hoi track-object), its mesh, or the skin threshold")
        t1 = time.perf_counter()
        views = Views(K, poses, np.stack(hidden)) if settings.visibility else None
        job = iter_distance_matrix(clouds, settings, views)
        while True:
            try:
                s, tot, label = next(job)
            except StopIteration as stop_:
                D = stop_.value
                break
            if s == tot or s % 10 == 0:
                yield total_read, total_read + 2, label
        seconds["distances"] = time.perf_counter() - t1
        std = column_std(D)
        med = k_medoids(D, int(settings.states))
        scan_state, scan_trans = segment(D[:, med], D[np.ix_(med, med)], settings.state_band,
                                         settings.min_run_frames, frames, "articulation")
        if art_state is not None:
            # order the scan states as the articulation's (state i = the cluster mostly in state i)
            agreement = compare(scan_state, scan_trans, art_state, art_trans, len(art_names))
        else:
            agreement = {}
    else:
        agreement = {}

    moving, speed, angular, mtrans = motion(poses, times * 1e-9, settings)
    mtrans = _remap(mtrans, frames)

    if art_state is not None:
        source, state, names_out, trans = "articulation", art_state, art_names, art_trans
    elif scan_state is not None:
        source, state, trans = "scans", scan_state, scan_trans
        names_out = [f"scan state {i}" for i in range(int(settings.states))]
    else:
        source, names_out, trans = "motion", ["still", "moving"], mtrans
        state = moving.astype(np.int64)
        for t in mtrans:
            state[(frames > t.start) & (frames < t.end)] = -1
    if scan_state is not None and art_state is not None:
        # the scan states renamed to the articulation's
        mapping = {int(k): v for k, v in agreement["scan_to_articulation"].items()}
        scan_state = np.array([mapping.get(int(s), -1) if s >= 0 else -1 for s in scan_state])
        scan_trans = [Transition(t.start, t.end, t.midpoint, mapping.get(t.before, -1), mapping.get(t.after, -1),
                                 t.kind) for t in scan_trans]
    seconds["total"] = time.perf_counter() - t0
    yield total_read + 2, total_read + 2, f"{len(trans)} transitions ({source})"
    return ObjectStates(frames=frames, timestamps_ns=times, fps=float(fps), state=np.asarray(state, np.int64),
                        state_names=list(names_out), transitions=trans, source=source, moving=moving, speed=speed,
                        angular_speed=angular, motion_transitions=mtrans, distances=D, column_std=std,
                        point_counts=counts, scan_state=scan_state, scan_transitions=scan_trans,
                        articulation_state=art_state, articulation_transitions=art_trans,
                        articulation=articulation, extremes=extremes, agreement=agreement,
                        settings=dict(vars(settings)), seconds=seconds, path=path)


def object_states(path, object_path=None, **options) -> ObjectStates:
    """:func:`iter_object_states` without progress (same arguments)."""
    from .jobs import run

    return run(iter_object_states(path, object_path, **options))


# =====================================================================================
# Pictures


def _mark(ax, states: ObjectStates):
    for n, t in enumerate(states.transitions):
        ax.axvspan(t.start, t.end, color="tab:orange", alpha=0.25, lw=0,
                   label="transition" if n == 0 else None)
        ax.axvline(t.midpoint, color="tab:red", lw=1.0, label=f"midpoint ({states.source})" if n == 0 else None)
    if states.source != "scans":
        for n, t in enumerate(states.scan_transitions):
            ax.axvline(t.midpoint, color="tab:blue", lw=1.0, ls="--", label="midpoint (scans)" if n == 0 else None)


def plot_distance_matrix(states: ObjectStates, path) -> None:
    """PNG of the distance matrix (figure 6.4a: dark = similar), transitions' midpoints marked."""
    from .plots import check_png_path, pyplot, save_png

    if states.distances is None:
        raise InvalidInputError("these object states have no distance matrix (computed without scans); "
                                "compute them with scans=True")
    check_png_path(path)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 4.6), dpi=100)
    f0, f1 = float(states.frames[0]), float(states.frames[-1])
    image = ax.imshow(states.distances * 1000.0, cmap="gray", origin="upper", extent=(f0, f1, f1, f0),
                      interpolation="nearest")
    fig.colorbar(image, ax=ax, label="distance (mm, %s)" % states.settings.get("measure", "mean"))
    for t in states.scan_transitions or states.transitions:
        ax.axvline(t.midpoint, color="tab:red", lw=0.8)
        ax.axhline(t.midpoint, color="tab:red", lw=0.8)
    ax.set_xlabel("frame")
    ax.set_ylabel("frame")
    ax.set_title(f"{Path(states.path).name}: distance matrix (eq. 6.1)")
    fig.tight_layout()
    save_png(fig, path)


def plot_column_std(states: ObjectStates, path) -> None:
    """PNG of the column standard deviation (figure 6.4b) with the states (background) and the
    transitions (orange spans, red midpoints; dashed blue: the scans' midpoints); without a
    distance matrix, the object's speed and its moving flag."""
    from .plots import check_png_path, pyplot, save_png

    check_png_path(path)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 3.2), dpi=100)
    f = states.frames
    if states.column_std is not None:
        ax.plot(f, states.column_std * 1000.0, color="black", lw=1.2, label="column std")
        ax.set_ylabel("std of column (mm)")
        what = "column standard deviation (fig. 6.4b)"
    else:
        ax.plot(f, states.speed * 1000.0, color="black", lw=1.2, label="speed")
        ax.set_ylabel("speed (mm/s)")
        what = "object speed"
    colours = plt.get_cmap("tab10")
    for v, a, b in _runs(states.state):
        if v >= 0:
            ax.axvspan(f[a] - 0.5, f[b] + 0.5, color=colours(2 + v % 8), alpha=0.12, lw=0)
    _mark(ax, states)
    ax.legend(loc="upper left", fontsize=7, framealpha=0.8)
    ax.set_xlabel("frame")
    ax.set_xlim(f[0], f[-1])
    ax.set_title(f"{Path(states.path).name}: {what}; states from {states.source}")
    fig.tight_layout()
    save_png(fig, path)


__all__ = ["StateSettings", "Transition", "ObjectStates", "frame_scan", "icp_point_to_point",
           "iter_distance_matrix", "distance_matrix", "column_std", "k_medoids", "segment",
           "articulation_distances", "motion", "compare", "iter_object_states", "object_states",
           "plot_distance_matrix", "plot_column_std", "Views"]
