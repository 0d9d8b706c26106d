"""Hand states and hand transition intervals relative to object transitions (thesis 6.2.3, figure 6.6).

"We assume that significant hand poses are those surrounding intervals of rapid change in
hand state space (excluding wrist translation and rotation). To reduce noise from this high
dimensional state space, we apply principal component analysis." (6.2.3) The beginning and
end of each hand transition interval are then expressed relative to the middle of the object
state transition it causes, so that delays such as the camera's (the finger flexes and rises
again before the lens has moved) are learned and reproduced by synthesis (6.3.3).

Pipeline (``hand_states``):

1. **Features** (``hand_features``): the joint angles (F, 15, 3) radians of
   shared/spec/hand-model.md (``/hand/joints``, or ``core.kinematics.inverse_kinematics`` of
   ``/hand/segments``), only the real DoFs (``JOINT_HAS_DOF``: 35), flattened to (F, 35). The
   palm's pose (wrist translation and rotation) is left out, as the thesis says. A left hand's
   angles are used as they are (its abduction and twist have the mirrored sign; PCA does not
   care).
2. **PCA** (``fit_pca``, numpy SVD of the centred features): ``HandPCA(mean (35,), components
   (k, 35), explained (k,))``. Sign convention: every component's largest-magnitude loading is
   positive (ties: the first), so a result is reproducible across runs and machines. k: the
   fewest components that explain ``variance`` (default 0.9) of the variance, at most
   ``max_components`` (8), and only components whose variance exceeds ``noise_ratio`` (10)
   times the noise variance they would get from white noise in the features (the noise
   estimated per DoF from second differences, see ``speed_noise``): with 0.5 degrees of
   per-frame noise on every DoF of the camera sequence, the 90 % rule alone keeps 8 components
   of mostly noise, this rule keeps the one real one. A hand that never moves has k = 0 and
   no transitions.
3. **Speed** in the k-dimensional PCA space (radians per second; the components are
   orthonormal, so it is the speed of the hand's joint-angle vector restricted to its main
   directions of motion). The thesis plots only the first component (figure 6.6); the first one
   alone misses motions that are not along it (the phone's thumb push is mostly in the second),
   so all k are used. The coordinates are smoothed with a Gaussian of ``smoothing_s`` (default
   1/30 s, one frame at 30 fps) before differencing; speed sample i is the forward difference
   between frames i and i+1 and stands at time i + 0.5. One frame keeps the scripted camera's
   interval ends within 0.5 frames of its key frames; 2 frames (smoothing_s=2/30) shift them
   by up to 1.8 frames outward but stand 1-2 degrees of per-frame noise per DoF (measured on
   the camera and phone scripts): pass it for noisy tracking.
4. **Intervals** (``transition_intervals``): hysteresis thresholds relative to the speed's
   distribution. ``peak`` = the 99th percentile of the speed (one outlier does not set it);
   ``noise`` = the RMS speed that white noise alone would give (``speed_noise``);
   ``low = max(low_fraction * peak, noise_factor * noise)`` (0.05, 3),
   ``high = max(high_fraction * peak, 1.5 low)`` (0.25). An interval is a run of samples above
   ``low`` that reaches ``high``; its ends are where the speed crosses ``low`` (linear
   interpolation between samples). Stills shorter than ``min_still_s`` (0.1 s) do not separate
   two runs (they are merged, then split again at their slowest point, see next). A run is
   split at a deep local minimum of the speed -- a key pose passed without a pause, e.g. the
   phone's thumb reaching the lid's edge and pushing on at once -- where the speed is below
   ``split_fraction`` (0.5) of the lower of the two peaks on its sides, each side lasting at
   least ``min_interval_s`` (0.1 s); the split's time comes from a parabola through the minimum
   and its neighbours. (The scripted key poses' dips measure 0.14-0.38 of the lower peak with
   one frame of smoothing, depending on where the key falls between frames; 0.5 splits all of
   them, and the noisy camera, 0.5-2 degrees per frame, is not over-split.) Runs shorter than
   ``min_interval_s`` are dropped (noise bumps). Intervals are (start, end) in frames (float).
5. **States** (``HandState``): the stable poses between intervals (before the first, between
   consecutive ones, after the last): frame range, mean joint angles (15, 3) and mean PCA
   coordinates over the frames inside the range (the nearest frame for a state that is only a
   key pose passed through, start == end). States are labelled: two states get the same label
   when their mean joint angles differ by less than ``same_state_deg`` (5 degrees) in every DoF
   (greedy, in time order, against each label's first state), so the camera's "raised" and
   "pressed" states alternate as labels 0, 1, 0, 1, 0 (figure 6.6's -30 / 30).
6. **Relative timing** (``assign_to_objects``): each hand interval is assigned to the object
   transition whose midpoint is nearest to it (distance 0 when the midpoint lies inside the
   interval, else the gap to its nearer end), if that is within ``window_s`` (1.0 s; the
   scripted cup closes its grasp 0.5 s before the lift's midpoint, the camera's finger flexes
   0.5 s before the lens's). Ties go to the later transition (a cause precedes its effect).
   Offsets are ``start - midpoint`` and ``end - midpoint`` in frames and in seconds; negative
   = before the midpoint. Several hand intervals may share one object transition (the camera's
   flex and the following rise); intervals with none in the window (dialling, free motion) have
   ``object_transition = None``. Object transitions are ``core.objectstates.Transition``
   (anything with ``midpoint``; ``start``/``end``/``kind`` are copied when present) or plain
   midpoints in frames.

Each interval keeps its observed joint angles (``replay``, frames floor(start) .. ceil(end)),
what ``core.interpolation.blended_transition`` stretches to the artist's timing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import FileFormatError, InvalidInputError
from .handmodel import JOINT_HAS_DOF, N_JOINTS, dof_names

HANDSTATES_FORMAT = "hoi.handstates"
HANDSTATES_FORMAT_VERSION = 1

#: defaults of hand_states / transition_intervals (module docstring, steps 2-6)
DEFAULTS = {
    "variance": 0.9, "max_components": 8, "noise_ratio": 10.0, "smoothing_s": 1.0 / 30.0,
    "high_fraction": 0.25, "low_fraction": 0.05, "noise_factor": 3.0,
    "min_interval_s": 0.1, "min_still_s": 0.1, "split_fraction": 0.5,
    "same_state_deg": 5.0, "window_s": 1.0,
}

N_FEATURES = int(JOINT_HAS_DOF.sum())  # 35


# =====================================================================================
# features and PCA
# =====================================================================================
def _angles(angles, what: str = "joint angles") -> np.ndarray:
    try:
        a = np.asarray(angles, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{what} must be an (F, 15, 3) array of radians") from None
    if a.ndim != 3 or a.shape[1:] != (N_JOINTS, 3) or len(a) < 1:
        raise InvalidInputError(f"{what} must be (F, 15, 3) radians with F >= 1 frames, not {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a).all(axis=(1, 2)))[0])
        raise InvalidInputError(f"{what}: frame {bad} contains NaN or infinite values")
    return a


def hand_features(angles) -> np.ndarray:
    """(F, 15, 3) joint angles, radians -> (F, 35) features: the real DoFs only (no palm pose)."""
    return _angles(angles)[:, JOINT_HAS_DOF]


def features_to_angles(features) -> np.ndarray:
    """(F, 35) features -> (F, 15, 3) radians (the missing DoFs zero)."""
    f = np.asarray(features, dtype=float)
    if f.ndim != 2 or f.shape[1] != N_FEATURES:
        raise InvalidInputError(f"features must be (F, {N_FEATURES}), not {f.shape}")
    out = np.zeros((len(f), N_JOINTS, 3))
    out[:, JOINT_HAS_DOF] = f
    return out


@dataclass
class HandPCA:
    """PCA of hand features (radians).

    mean : (D,) feature mean, radians
    components : (k, D) orthonormal rows, largest-|loading| positive
    explained : (k,) fraction of the total variance of each component
    """

    mean: np.ndarray
    components: np.ndarray
    explained: np.ndarray

    @property
    def n_components(self) -> int:
        return len(self.components)

    def project(self, features) -> np.ndarray:
        """(F, D) features -> (F, k) coordinates, radians."""
        f = np.asarray(features, dtype=float)
        if f.ndim != 2 or f.shape[1] != len(self.mean):
            raise InvalidInputError(f"features must be (F, {len(self.mean)}), not {f.shape}")
        return (f - self.mean) @ self.components.T

    def reconstruct(self, coords) -> np.ndarray:
        """(F, k) coordinates -> (F, D) features."""
        c = np.asarray(coords, dtype=float).reshape(-1, self.n_components)
        return self.mean + c @ self.components

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "components": self.components.tolist(),
                "explained": self.explained.tolist()}

    @classmethod
    def from_dict(cls, data: dict, source: str = "hand PCA") -> "HandPCA":
        try:
            mean = np.asarray(data["mean"], dtype=float).reshape(-1)
            expl = np.asarray(data["explained"], dtype=float).reshape(-1)
            comp = np.asarray(data["components"], dtype=float).reshape(len(expl), len(mean))
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{source}: malformed PCA (mean, components, explained): {exc}") from None
        return cls(mean, comp, expl)


def fit_pca(features, n_components: int | None = None, variance: float = DEFAULTS["variance"],
            max_components: int = DEFAULTS["max_components"],
            noise_ratio: float = DEFAULTS["noise_ratio"]) -> HandPCA:
    """PCA of (F, D) features by numpy SVD (module docstring, step 2).

    n_components : fixed k (capped by the number of components with variance), or None:
        the fewest explaining ``variance`` of the total, at most ``max_components``
    """
    f = np.asarray(features, dtype=float)
    if f.ndim != 2 or len(f) < 1 or not np.all(np.isfinite(f)):
        raise InvalidInputError(f"features must be a finite (F, D) array with F >= 1, not shape {f.shape}")
    if not 0.0 < variance <= 1.0:
        raise InvalidInputError(f"variance must be in (0, 1], not {variance!r}")
    mean = f.mean(axis=0)
    _, s, vt = np.linalg.svd(f - mean, full_matrices=False)
    var = s ** 2
    total = var.sum()
    scale = max(1.0, float(np.abs(f).max()))
    useful = int(np.sum(s > 1e-9 * scale * math.sqrt(len(f))))     # components with real variance
    if len(f) >= 5 and useful:
        # components above the noise: white noise of variance s2 per feature gives second
        # differences of variance 6 s2 (median of a chi^2_1 variable: 0.4549)
        noise_var = np.median(np.diff(f, 2, axis=0) ** 2, axis=0) / (6.0 * 0.4549)       # (D,)
        comp_noise = (vt[:useful] ** 2) @ noise_var                                         # (useful,)
        useful = int(np.sum(var[:useful] / len(f) > noise_ratio * comp_noise))
    if n_components is None:
        k = 0 if useful == 0 else min(int(np.searchsorted(np.cumsum(var) / total, variance - 1e-12) + 1),
                                      max_components, useful)
    else:
        if isinstance(n_components, bool) or int(n_components) != n_components or n_components < 0:
            raise InvalidInputError(f"n_components must be a whole number >= 0, not {n_components!r}")
        k = min(int(n_components), useful)
    comp = vt[:k].copy()
    if k:
        big = np.argmax(np.abs(comp), axis=1)
        comp *= np.sign(comp[np.arange(k), big])[:, None]
    explained = var[:k] / total if total > 0 else np.zeros(k)
    return HandPCA(mean, comp, explained)


# =====================================================================================
# transition intervals
# =====================================================================================
def pca_speed(coords, fps: float, smoothing_s: float = DEFAULTS["smoothing_s"]) -> np.ndarray:
    """(F, k) PCA coordinates -> (F-1,) speed, radians per second; sample i at time i + 0.5 frames."""
    from scipy.ndimage import gaussian_filter1d

    c = np.asarray(coords, dtype=float)
    if len(c) < 2 or c.shape[1] == 0:
        return np.zeros(max(len(c) - 1, 0))
    sigma = smoothing_s * fps
    if sigma > 0:
        c = gaussian_filter1d(c, sigma, axis=0, mode="nearest")
    return np.linalg.norm(np.diff(c, axis=0), axis=1) * fps


def speed_noise(coords, fps: float, smoothing_s: float = DEFAULTS["smoothing_s"]) -> float:
    """RMS speed (radians/s) that white noise in ``coords`` (F, k) alone would give after the
    smoothing and differencing of :func:`pca_speed`.

    The noise's variance per component is estimated from second differences (white noise of
    variance s2 gives second differences of variance 6 s2; the median of their squares, divided
    by 0.4549, the median of a chi^2_1 variable, is robust to the motion's own curvature).
    """
    from scipy.ndimage import gaussian_filter1d

    c = np.asarray(coords, dtype=float)
    if len(c) < 5 or c.shape[1] == 0:
        return 0.0
    var = np.median(np.diff(c, 2, axis=0) ** 2, axis=0) / (6.0 * 0.4549)      # (k,)
    sigma = smoothing_s * fps
    impulse = np.zeros(8 * int(math.ceil(sigma)) + 9)
    impulse[len(impulse) // 2] = 1.0
    kernel = gaussian_filter1d(impulse, sigma, mode="constant") if sigma > 0 else impulse
    gain = float(np.sum(np.diff(kernel) ** 2))         # variance of a smoothed difference per unit variance
    return float(fps * math.sqrt(gain * var.sum()))


def _crossing(v, i, j, level) -> float:
    """Time (frames) where the speed crosses ``level`` between samples i and j (times +0.5)."""
    a, b = v[i], v[j]
    f = 0.0 if b == a else (level - a) / (b - a)
    return i + 0.5 + float(np.clip(f, 0.0, 1.0)) * (j - i)


def _split(v, a, b, min_samples, split_fraction, out):
    """Split the run of samples a..b (inclusive) at deep local minima (recursively)."""
    best, best_ratio = None, split_fraction
    for m in range(a + min_samples, b - min_samples + 1):
        if not (v[m] <= v[m - 1] and v[m] <= v[m + 1]):
            continue
        ratio = v[m] / max(min(v[a:m].max(), v[m + 1:b + 1].max()), 1e-300)
        if ratio < best_ratio:
            best, best_ratio = m, ratio
    if best is None:
        out.append((a, b, None, None))
        return
    m = best
    den = v[m - 1] - 2 * v[m] + v[m + 1]
    shift = 0.0 if den <= 0 else float(np.clip(0.5 * (v[m - 1] - v[m + 1]) / den, -0.5, 0.5))
    t = m + 0.5 + shift
    left, right = [], []
    _split(v, a, m, min_samples, split_fraction, left)
    _split(v, m, b, min_samples, split_fraction, right)
    left[-1] = left[-1][:3] + (t,)
    right[0] = (right[0][0], right[0][1], t, right[0][3])
    out.extend(left + right)


def transition_intervals(coords, fps: float, **options) -> tuple[list, np.ndarray, tuple]:
    """Intervals of rapid change in PCA space (module docstring, step 4).

    coords : (F, k) PCA coordinates, radians
    fps : frames per second
    options : smoothing_s, high_fraction, low_fraction, noise_factor, min_interval_s,
        min_still_s, split_fraction (DEFAULTS)
    Returns ([(start, end) frames, float], speed (F-1,) radians/s, (low, high) radians/s).
    """
    o = _options(options, ("smoothing_s", "high_fraction", "low_fraction", "noise_factor", "min_interval_s",
                           "min_still_s", "split_fraction"))
    fps = _fps(fps)
    v = pca_speed(coords, fps, o["smoothing_s"])
    if len(v) == 0 or not np.any(v > 0):
        return [], v, (0.0, 0.0)
    peak = float(np.percentile(v, 99))
    noise = speed_noise(coords, fps, o["smoothing_s"])
    low = max(o["low_fraction"] * peak, o["noise_factor"] * noise)
    high = max(o["high_fraction"] * peak, 1.5 * low)
    if peak < high:
        return [], v, (float(low), float(high))       # nothing rises clearly above the noise
    above = v > low
    # runs of samples above low, as (first, last) sample indices
    edges = np.flatnonzero(np.diff(np.concatenate([[0], above.astype(np.int8), [0]])))
    runs = [(int(s), int(e) - 1) for s, e in zip(edges[::2], edges[1::2])]
    # stills shorter than min_still_s do not separate runs
    min_still = o["min_still_s"] * fps
    merged = []
    for run in runs:
        if merged and run[0] - merged[-1][1] - 1 < min_still:
            merged[-1] = (merged[-1][0], run[1])
        else:
            merged.append(run)
    min_samples = max(1, int(math.ceil(o["min_interval_s"] * fps)))
    pieces = []
    for a, b in merged:
        if v[a:b + 1].max() < high:
            continue
        _split(v, a, b, min_samples, o["split_fraction"], pieces)
    intervals = []
    for a, b, t0, t1 in pieces:
        if t0 is None:
            t0 = _crossing(v, a - 1, a, low) if a > 0 else 0.0
        if t1 is None:
            t1 = _crossing(v, b, b + 1, low) if b + 1 < len(v) else float(len(v))
        if t1 - t0 < o["min_interval_s"] * fps - 1e-9:
            continue
        intervals.append((float(t0), float(t1)))
    return intervals, v, (float(low), float(high))


# =====================================================================================
# results
# =====================================================================================
@dataclass
class HandState:
    """A stable hand pose between transition intervals.

    start, end : frames (float); start == end for a key pose passed through without a pause
    angles : (15, 3) mean joint angles, radians
    coords : (k,) mean PCA coordinates, radians
    label : states with equal labels have the same pose (within same_state_deg)
    """

    start: float
    end: float
    angles: np.ndarray
    coords: np.ndarray
    label: int

    def to_dict(self) -> dict:
        return {"start": self.start, "end": self.end, "angles": np.asarray(self.angles).tolist(),
                "coords": np.asarray(self.coords).tolist(), "label": int(self.label)}

    @classmethod
    def from_dict(cls, d: dict) -> "HandState":
        return cls(float(d["start"]), float(d["end"]), np.asarray(d["angles"], float).reshape(N_JOINTS, 3),
                   np.asarray(d["coords"], float).reshape(-1), int(d["label"]))


@dataclass
class HandTransition:
    """A hand transition interval (figure 6.6's arrows).

    start, end : frames (float) in the observed sequence
    before, after : indices of the states before and after it (HandStates.states)
    object_transition : index into HandStates.object_transitions, or None
    midpoint : that object transition's midpoint (frames) or None
    start_offset, end_offset : start - midpoint, end - midpoint, frames (None without one)
    replay : (M, 15, 3) observed joint angles, frames floor(start) .. ceil(end), radians
    first_frame : the frame of replay[0]
    """

    start: float
    end: float
    before: int
    after: int
    replay: np.ndarray
    first_frame: int
    object_transition: int | None = None
    midpoint: float | None = None
    start_offset: float | None = None
    end_offset: float | None = None

    @property
    def duration(self) -> float:
        return self.end - self.start

    def offsets_s(self, fps: float) -> tuple | None:
        """(start_offset, end_offset) in seconds, or None."""
        if self.start_offset is None:
            return None
        return self.start_offset / fps, self.end_offset / fps

    def to_dict(self) -> dict:
        return {"start": self.start, "end": self.end, "before": self.before, "after": self.after,
                "replay": np.asarray(self.replay).tolist(), "first_frame": self.first_frame,
                "object_transition": self.object_transition, "midpoint": self.midpoint,
                "start_offset": self.start_offset, "end_offset": self.end_offset}

    @classmethod
    def from_dict(cls, d: dict) -> "HandTransition":
        opt = (lambda x: None if x is None else float(x))
        return cls(float(d["start"]), float(d["end"]), int(d["before"]), int(d["after"]),
                   np.asarray(d["replay"], float).reshape(-1, N_JOINTS, 3), int(d["first_frame"]),
                   None if d.get("object_transition") is None else int(d["object_transition"]),
                   opt(d.get("midpoint")), opt(d.get("start_offset")), opt(d.get("end_offset")))


@dataclass
class HandStates:
    """Hand states and transition intervals of one observed sequence (thesis 6.2.3).

    fps : frames per second of the sequence
    pca : HandPCA of its features
    coords : (F, k) PCA coordinates per frame, radians
    speed : (F-1,) PCA-space speed, radians/s (sample i between frames i and i+1)
    thresholds : (low, high) radians/s
    transitions : [HandTransition] in time order
    states : [HandState], len(transitions) + 1, in time order
    object_transitions : [{"midpoint": frames, "start", "end", "kind" where known}]
    options : the parameters used (DEFAULTS' keys)
    """

    fps: float
    pca: HandPCA
    coords: np.ndarray
    speed: np.ndarray
    thresholds: tuple
    transitions: list
    states: list
    object_transitions: list = field(default_factory=list)
    options: dict = field(default_factory=dict)

    @property
    def frame_count(self) -> int:
        return len(self.coords)

    @property
    def intervals(self) -> list:
        """[(start, end)] frames of the transitions."""
        return [(t.start, t.end) for t in self.transitions]

    def for_object_transition(self, index: int) -> list:
        """The hand transitions assigned to object transition ``index``."""
        return [t for t in self.transitions if t.object_transition == index]

    def to_dict(self) -> dict:
        return {"format": HANDSTATES_FORMAT, "format_version": HANDSTATES_FORMAT_VERSION,
                "fps": self.fps, "dof_names": dof_names(), "pca": self.pca.to_dict(),
                "coords": np.asarray(self.coords).tolist(), "speed": np.asarray(self.speed).tolist(),
                "thresholds": list(self.thresholds),
                "transitions": [t.to_dict() for t in self.transitions],
                "states": [s.to_dict() for s in self.states],
                "object_transitions": [dict(o) for o in self.object_transitions],
                "options": dict(self.options)}

    @classmethod
    def from_dict(cls, data: dict, source: str = "hand states") -> "HandStates":
        if not isinstance(data, dict):
            raise FileFormatError(f"{source}: expected a JSON object of format {HANDSTATES_FORMAT!r}")
        if data.get("format") != HANDSTATES_FORMAT or data.get("format_version") != HANDSTATES_FORMAT_VERSION:
            raise FileFormatError(f"{source}: format {data.get('format')!r} version {data.get('format_version')!r} "
                                  f"is not {HANDSTATES_FORMAT!r} version {HANDSTATES_FORMAT_VERSION}; "
                                  "train the object again with this version")
        try:
            pca = HandPCA.from_dict(data["pca"], source)
            coords = np.asarray(data["coords"], float).reshape(len(data["coords"]), pca.n_components)
            return cls(float(data["fps"]), pca, coords, np.asarray(data["speed"], float).reshape(-1),
                       tuple(float(x) for x in data["thresholds"]),
                       [HandTransition.from_dict(t) for t in data["transitions"]],
                       [HandState.from_dict(s) for s in data["states"]],
                       [dict(o) for o in data.get("object_transitions", [])], dict(data.get("options", {})))
        except FileFormatError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{source}: malformed hand states ({type(exc).__name__}: {exc})") from None


# =====================================================================================
# the analysis
# =====================================================================================
def _fps(fps) -> float:
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise InvalidInputError(f"fps must be a positive number of frames per second, not {fps!r}") from None
    if not (fps > 0 and math.isfinite(fps)):
        raise InvalidInputError(f"fps must be a positive number of frames per second, not {fps!r}")
    return fps


def _options(given: dict, keys) -> dict:
    unknown = sorted(set(given) - set(DEFAULTS))
    if unknown:
        raise InvalidInputError(f"unknown hand-state option(s) {', '.join(unknown)}; known: {', '.join(DEFAULTS)}")
    out = {k: DEFAULTS[k] for k in keys}
    for k, value in given.items():
        if k not in out:
            continue
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise InvalidInputError(f"hand-state option {k} must be a number, not {value!r}") from None
        if not (value >= 0 and math.isfinite(value)):
            raise InvalidInputError(f"hand-state option {k} must be a finite number >= 0, not {value!r}")
        out[k] = value
    return out


def _object_transitions(object_transitions) -> list:
    out = []
    for i, tr in enumerate(object_transitions or ()):
        if isinstance(tr, (int, float, np.integer, np.floating)) and not isinstance(tr, bool):
            entry = {"midpoint": float(tr)}
        elif isinstance(tr, dict) and "midpoint" in tr:
            entry = {k: tr[k] for k in ("midpoint", "start", "end", "kind") if k in tr}
        elif hasattr(tr, "midpoint"):
            entry = {k: getattr(tr, k) for k in ("midpoint", "start", "end", "kind") if hasattr(tr, k)}
        else:
            raise InvalidInputError(f"object transition {i} ({tr!r}) has no midpoint: give "
                                    "core.objectstates.Transition objects or midpoints in frames")
        for k in ("midpoint", "start", "end"):
            if k in entry:
                try:
                    entry[k] = float(entry[k])
                except (TypeError, ValueError):
                    raise InvalidInputError(f"object transition {i}: {k} must be a frame number, "
                                            f"not {entry[k]!r}") from None
                if not math.isfinite(entry[k]):
                    raise InvalidInputError(f"object transition {i}: {k} is not finite ({entry[k]})")
        if "kind" in entry:
            entry["kind"] = str(entry["kind"])
        out.append(entry)
    return out


def assign_to_objects(intervals, object_transitions, fps: float, window_s: float = DEFAULTS["window_s"]) -> list:
    """For each (start, end) interval: (object transition index, midpoint) or (None, None).

    The nearest midpoint (distance 0 inside the interval, else the gap to its nearer end)
    within ``window_s`` seconds; ties to the later transition (module docstring, step 6).
    """
    mids = [o["midpoint"] for o in _object_transitions(object_transitions)]
    window = window_s * _fps(fps)
    out = []
    for start, end in intervals:
        best = (None, None)
        best_d = math.inf
        for j, m in enumerate(mids):
            d = max(start - m, 0.0, m - end)
            if d <= window + 1e-9 and d <= best_d:
                best, best_d = (j, m), d
        out.append(best)
    return out


def _label_states(states, tolerance_rad):
    reps = []
    for s in states:
        for label, rep in enumerate(reps):
            if np.abs(s.angles - rep)[JOINT_HAS_DOF].max() < tolerance_rad:
                s.label = label
                break
        else:
            s.label = len(reps)
            reps.append(s.angles)


def hand_states(angles, fps: float, object_transitions=None, pca: HandPCA | None = None,
                n_components: int | None = None, **options) -> HandStates:
    """Hand states and transition intervals of one sequence (thesis 6.2.3; module docstring).

    angles : (F, 15, 3) joint angles, radians (palm pose excluded by construction)
    fps : frames per second
    object_transitions : core.objectstates.Transition list (or midpoints in frames), or None
    pca : a HandPCA to project with (default: fitted on this sequence)
    n_components : fixed k for the fitted PCA (default by ``variance``)
    options : DEFAULTS' keys (variance, max_components, smoothing_s, high_fraction, ...)
    """
    a = _angles(angles)
    fps = _fps(fps)
    o = _options(options, DEFAULTS)
    objects = _object_transitions(object_transitions)
    feats = a[:, JOINT_HAS_DOF]
    if pca is None:
        pca = fit_pca(feats, n_components, o["variance"], int(o["max_components"]), o["noise_ratio"])
    coords = pca.project(feats)
    keys = ("smoothing_s", "high_fraction", "low_fraction", "noise_factor", "min_interval_s", "min_still_s",
            "split_fraction")
    intervals, speed, thresholds = transition_intervals(coords, fps, **{k: o[k] for k in keys})
    f = len(a)
    # states: between the intervals
    bounds = [0.0] + [x for iv in intervals for x in iv] + [float(f - 1)]
    states = []
    for s0, s1 in zip(bounds[::2], bounds[1::2]):
        s0, s1 = min(s0, f - 1.0), min(max(s1, s0), f - 1.0)
        lo, hi = int(math.ceil(s0 - 1e-9)), int(math.floor(s1 + 1e-9))
        frames = np.arange(lo, hi + 1) if hi >= lo else np.array([min(int(round(0.5 * (s0 + s1))), f - 1)])
        states.append(HandState(s0, s1, a[frames].mean(axis=0), coords[frames].mean(axis=0), -1))
    _label_states(states, math.radians(o["same_state_deg"]))
    assigned = assign_to_objects(intervals, objects, fps, o["window_s"])
    transitions = []
    for i, ((start, end), (j, mid)) in enumerate(zip(intervals, assigned)):
        first = max(0, int(math.floor(start)))
        last = min(f - 1, int(math.ceil(end)))
        tr = HandTransition(start, end, i, i + 1, a[first:last + 1].copy(), first)
        if j is not None:
            tr.object_transition, tr.midpoint = j, mid
            tr.start_offset, tr.end_offset = start - mid, end - mid
        transitions.append(tr)
    return HandStates(fps, pca, coords, speed, thresholds, transitions, states, objects, o)


# =====================================================================================
# recordings
# =====================================================================================
def angles_from_recording(path, source: str = "auto", anatomy=None) -> tuple[np.ndarray, float]:
    """Joint angles (F, 15, 3) radians and fps of a recording.

    source : "joints" (/hand/joints on every frame), "segments" (inverse kinematics of
        /hand/segments with ``anatomy``, default core.prior.recording_anatomy), or "auto"
        (joints when every frame has them, else segments)
    """
    from .handmodel import angles_from_dict
    from .recording import HAND_JOINTS, HAND_SEGMENTS, open_recording

    if source not in ("auto", "joints", "segments"):
        raise InvalidInputError(f"source must be 'auto', 'joints' or 'segments', not {source!r}")
    joints, segments, first_kp = [], [], None
    with open_recording(path) as rec:
        fps = rec.fps
        for frame in rec.iter_frames():
            joints.append(frame.hand_joints)
            segments.append(frame.hand_segments)
            if first_kp is None and frame.hand_keypoints is not None:
                first_kp = frame.hand_keypoints
        if not joints:
            raise InvalidInputError(f"{path}: the recording has no frames")
        have_joints = all(j is not None for j in joints)
        if source == "joints" or (source == "auto" and have_joints):
            if not have_joints:
                bad = next(i for i, j in enumerate(joints) if j is None)
                raise InvalidInputError(f"{path}: frame {bad} has no {HAND_JOINTS}; track the recording "
                                        "('hoi track') or use source='segments'")
            return np.stack([angles_from_dict(j) for j in joints]), fps
        if any(s is None for s in segments):
            bad = next(i for i, s in enumerate(segments) if s is None)
            raise InvalidInputError(f"{path}: frame {bad} has neither {HAND_JOINTS} nor {HAND_SEGMENTS}; "
                                    "track the hand first ('hoi track')")
        if anatomy is None:
            from .prior import recording_anatomy

            anatomy = recording_anatomy(rec, first_kp)
    from .kinematics import inverse_kinematics

    return inverse_kinematics(anatomy, np.stack(segments)).angles, fps


def iter_hand_states(path, object_transitions=None, source: str = "auto", anatomy=None, **options):
    """Job (design.md): hand states of a recording; yields (step, total, label), returns HandStates."""
    yield 0, 2, f"reading the hand of {path}"
    angles, fps = angles_from_recording(path, source, anatomy)
    yield 1, 2, f"{len(angles)} frames read; finding hand transitions"
    result = hand_states(angles, fps, object_transitions, **options)
    yield 2, 2, f"{len(result.transitions)} hand transitions, {len(result.states)} states"
    return result


def hand_states_from_recording(path, object_transitions=None, source: str = "auto", anatomy=None,
                               **options) -> HandStates:
    """Plain wrapper of :func:`iter_hand_states`."""
    from .jobs import run

    return run(iter_hand_states(path, object_transitions, source, anatomy, **options))


# =====================================================================================
# the picture (figure 6.6)
# =====================================================================================
def plot_hand_states(result: HandStates, path, title: str | None = None) -> None:
    """PNG: the first PCA coordinate (degrees) over frames with the transition intervals
    (shaded, arrows from start to end), the object transitions' midpoints (dashed) and the
    offsets; below it the PCA-space speed with the two thresholds (figure 6.6)."""
    from .plots import check_png_path, pyplot, save_png

    check_png_path(path)
    plt = pyplot()
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    frames = np.arange(result.frame_count)
    pc = np.degrees(result.coords[:, 0]) if result.coords.shape[1] else np.zeros(result.frame_count)
    ax.plot(frames, pc, color="black", lw=1.2, label="first principal component")
    lo, hi = (pc.min(), pc.max()) if len(pc) else (0.0, 1.0)
    span = max(hi - lo, 1.0)
    for o in result.object_transitions:
        for a_ in (ax, bx):
            a_.axvline(o["midpoint"], color="tab:blue", ls="--", lw=1)
        if "start" in o and "end" in o:
            ax.axvspan(o["start"], o["end"], color="tab:blue", alpha=0.08)
    for i, t in enumerate(result.transitions):
        ax.axvspan(t.start, t.end, color="tab:red", alpha=0.15)
        y0 = np.interp(t.start, frames, pc)
        y1 = np.interp(t.end, frames, pc)
        ax.annotate("", xy=(t.end, y1), xytext=(t.start, y0),
                    arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 1.6})
        if t.start_offset is not None:
            ax.text(0.5 * (t.start + t.end), hi + 0.06 * span * (1 + i % 2),
                    f"{t.start_offset:+.0f}..{t.end_offset:+.0f}", ha="center", fontsize=7, color="tab:red")
    ax.set_ylim(lo - 0.1 * span, hi + 0.25 * span)
    ax.set_ylabel("PC 1 (degrees)")
    expl = f", {100 * result.pca.explained[0]:.0f} % of the variance" if result.pca.n_components else ""
    ax.set_title(title or f"hand states: {len(result.transitions)} transitions{expl}; "
                          "red: hand transitions (offsets in frames to the object midpoint), blue: object")
    ax.title.set_fontsize(8)
    if len(result.speed):
        bx.plot(frames[:-1] + 0.5, np.degrees(result.speed), color="gray", lw=1)
    for level, ls in zip(result.thresholds, (":", "-.")):
        bx.axhline(np.degrees(level), color="tab:red", ls=ls, lw=0.8)
    bx.set_ylabel("speed (deg/s)")
    bx.set_xlabel("frame")
    fig.tight_layout()
    save_png(fig, path)


__all__ = ["DEFAULTS", "HANDSTATES_FORMAT", "HANDSTATES_FORMAT_VERSION", "N_FEATURES", "hand_features",
           "features_to_angles", "HandPCA", "fit_pca", "pca_speed", "transition_intervals", "HandState",
           "HandTransition", "HandStates", "assign_to_objects", "hand_states", "angles_from_recording",
           "iter_hand_states", "hand_states_from_recording", "plot_hand_states"]
