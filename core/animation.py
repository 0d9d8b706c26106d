"""Per-object training for hand animation synthesis (thesis 6.2, figures 6.4-6.6 and 6.9).

"Training, once per object": from one or more demonstrations (a hand manipulating the object,
tracked) this module learns what the synthesis of 6.3.3 needs and stores it in one versioned
model file (``.hoimodel``):

* the object's states and their transitions (6.2.2: ``core.objectstates``; articulation values
  where the recording has them, the distance matrix of equation 6.1 and its column deviation,
  figure 6.4, for the plots; rigid objects: the moving/still flag of 6.4),
* the hand's transition intervals around rapid change in its PCA space, expressed relative to the
  midpoint of the object transition they cause (6.2.3, figure 6.6: ``core.handstates``), so delays
  such as the camera's lens (the finger presses, the lens moves later) are learned,
* per object state the observed hand poses in object coordinates as a ``core.prior.HandPrior``
  (the prior for the key poses, 5.5 / 6.3.3), their mean joint angles and mean palm pose,
* per object transition the observed hand transition (joint angles and palm in object
  coordinates, frame by frame) that synthesis stretches to the artist's timing and blends
  (6.3.3, ``core.interpolation.blended_transition``).

Choices the thesis leaves open, and why:

* **Identity of states across demonstrations.** Articulated objects: a state is a combination of
  the articulations' extremes (``core.objectstates``: bit i = articulation i at its maximum), so
  the "lid open" of two recordings is one state even when their extremes differ a little; its
  ``articulation`` is the mean value over the state's frames of every demonstration (each
  demonstration the same weight). Rigid objects: "still" and "moving" (6.4's flag). An
  articulated object's motion is ignored (``moving`` None): the thesis's states of the camera and
  phone are their articulations. One demonstration's states come from articulation values when
  it has them, else from the motion; demonstrations of one object must agree on which.
* **States of one frame** (the pestle, figure 6.10, learned from a single frame): with
  ``single_state=True`` an object in which no transition is found gets one state "single"
  (``moving`` None); without it that is an error (a rigid object that never moves teaches no
  state change; the message says so). Fewer than 3 frames always give the single state.
* **The frames of a state's prior**: every frame whose object state is that state (transition
  frames excluded), the approach of the hand included: they are the "observed poses" of the
  state; the prior's own kernel bounds (core.prior MIN_SIGMA .. MAX_SIGMA, 5-30 mm) apply.
  Several demonstrations are pooled by ``build_prior`` (every demonstration the same weight).
  The contacts are tested on those frames (``core.prior``'s 3 mm threshold).
* **A transition's hand interval**: the union of the hand intervals that ``core.handstates``
  assigns to the object transition (nearest midpoint within 1 s): the camera's flex and the
  following rise are one interval from the flex's start to the rise's end; its pieces are kept
  in ``TransitionModel.hand_intervals_s``. An object transition without a hand interval takes the
  object transition's own span (the hand moves with the object).
* **Several observations of one transition** (the camera presses twice, two demonstrations):
  the replay and the offsets are those of the observation with the median hand duration (the
  lower median for an even count: the first of two), so one hesitant demonstration sets neither;
  the replay and the offsets come from the same observation so they agree. Every observation's
  offsets are kept (``observed_offsets_s``).
* **Doubtful: hand intervals after the object's change.** ``core.handstates`` assigns every hand
  interval within 1 s of a midpoint to it; on phone.mcap the move to the first key (frames
  68.7-85, the key pressed at 77) joins the lid's opening (midpoint 50.3), so that transition's
  hand interval ends 1.16 s after the midpoint. Dropping intervals that start after the object
  transition's end would also drop the cup's release (it starts 0.9 frames after the cup
  stops), so the union is kept; synthesis cuts the replay where a contact key pose follows.
* **Replay frames**: the recording's frames floor(start) .. ceil(end) of the hand interval (as
  ``core.handstates``); ``replay_first_s`` is the time of ``replay_angles[0]`` relative to the
  object transition's midpoint (replay[i] at replay_first_s + i / fps), up to a frame before
  ``hand_start_s``.
* **Mean palm pose**: mean translation; rotation the mean rotation matrix projected onto SO(3)
  by SVD (the chordal mean; the held poses of a state are within a few degrees of each other).
* **Joint angles**: ``/hand/joints`` where every frame has them, else inverse kinematics of
  ``/hand/segments`` with the recording's anatomy (``core.handstates.angles_from_recording``'s
  rule). The model's anatomy is the first demonstration's hand.
* **The model file**: an ``.npz`` (format MODEL_FORMAT, version MODEL_VERSION) with a JSON
  header (names, states, transitions' scalars, sources and the SHA-256 of each source file, anatomy)
  and arrays (mesh, priors, replays), written to a temporary file in the target folder and moved
  over it with os.replace. A source file is named relative to the model's folder
  (:func:`source_in_file`), so a model moves or is checked out with its recordings.
  The priors are stored field by field (the arrays of ``HandPrior.save``), so the model is one file.

Units: metres, radians, seconds (``*_s``), frames where named; poses are 4x4 (object frame where
named "in object coordinates").
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .anatomy import Anatomy
from .errors import FileFormatError, InvalidInputError
from .files import file_sha256, open_versioned_npz, write_atomic
from .handmodel import N_JOINTS
from .transforms import invert_transform

MODEL_FORMAT = "hoi.objectmodel"
MODEL_VERSION = 1
MODEL_SUFFIX = ".hoimodel"
SCENARIO_SOURCE = "scenario:"  # the prefix of a demonstration made from a core.scenarios script, not a file


# =====================================================================================
# the model
# =====================================================================================
@dataclass
class StateModel:
    """One object state.

    index : position in TrainedObject.states; name : e.g. "lid=0.000", "lid=2.800", "still"
    articulation : {name: value} radians or metres, the mean value in this state ({} rigid)
    moving : rigid objects: True while the object moves, False still; None otherwise
    prior : HandPrior of the observed hand poses in object coordinates in this state
    mean_angles : (15, 3) radians, the observed hand's mean joint angles in this state
    palm : (4, 4) the observed hand's mean palm pose in object coordinates (palm -> object)
    frames : observed frames pooled over the demonstrations
    """

    index: int
    name: str
    articulation: dict
    moving: bool | None
    prior: object
    mean_angles: np.ndarray
    palm: np.ndarray
    frames: int = 0


@dataclass
class TransitionModel:
    """One object transition and the hand transition that causes it.

    before, after : state indices; kind : "articulation" or "motion"
    object_duration_s : the observed object transition's length (start to end), seconds
    hand_start_s, hand_end_s : the hand transition's start and end relative to the object
        transition's midpoint, seconds (negative: before)
    replay_angles : (M, 15, 3) radians, the observed hand transition, frame by frame
    replay_palm : (M, 4, 4) palm -> object over the same frames
    replay_first_s : time of replay frame 0 relative to the midpoint, seconds (frame i at
        replay_first_s + i / fps)
    hand_intervals_s : (K, 2) the hand intervals making up the transition (start, end), seconds
        relative to the midpoint (the camera: the press's flex, then the rise)
    observed_offsets_s : (N, 2) (hand_start_s, hand_end_s) of every observation of this transition
    source : "<demonstration>:<midpoint frame>" of the observation kept
    """

    before: int
    after: int
    kind: str
    object_duration_s: float
    hand_start_s: float
    hand_end_s: float
    replay_angles: np.ndarray
    replay_palm: np.ndarray
    replay_first_s: float = 0.0
    hand_intervals_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    observed_offsets_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    source: str = ""


@dataclass
class TrainedObject:
    """A trained object (thesis 6.2): its mesh, states, transitions and the demonstrating hand.

    mesh_vertices : (V, 3) metres, object frame; mesh_faces : (T, 3) int
    articulation_names : sorted names of the articulations ([] for a rigid object)
    states : [StateModel]; transitions : [TransitionModel]
    anatomy : Anatomy of the demonstrating hand; fps : frames per second of the demonstrations
    sources : the demonstrations (file names or scenario names)
    analysis : [Analysis] of the training run (not saved; for plot_training)
    """

    name: str
    mesh_vertices: np.ndarray
    mesh_faces: np.ndarray
    articulation_names: list
    states: list
    transitions: list
    anatomy: Anatomy
    fps: float
    sources: list
    analysis: list = field(default_factory=list, repr=False, compare=False)

    # -- queries ------------------------------------------------------------------------
    def state_for(self, articulation: dict | None, moving: bool | None) -> int:
        """The index of the state an object with these articulation values (radians or metres)
        and moving flag is in: the nearest state by articulation (each articulation measured
        in units of the spread of the states' values), for rigid objects the state with this
        moving flag; a single-state model always answers 0."""
        if len(self.states) == 1:
            return 0
        if self.articulation_names:
            articulation = articulation or {}
            missing = [n for n in self.articulation_names if n not in articulation]
            if missing:
                raise InvalidInputError(f"object {self.name!r}: no value for articulation "
                                        f"{', '.join(missing)}; the model was trained with "
                                        f"{', '.join(self.articulation_names)}")
            cost = np.zeros(len(self.states))
            for n in self.articulation_names:
                values = np.array([s.articulation[n] for s in self.states], float)
                span = values.max() - values.min()
                try:
                    v = float(articulation[n])
                except (TypeError, ValueError):
                    raise InvalidInputError(f"object {self.name!r}: articulation {n} must be a number, "
                                            f"not {articulation[n]!r}") from None
                if not math.isfinite(v):
                    raise InvalidInputError(f"object {self.name!r}: articulation {n} is not finite ({v})")
                cost += np.abs(values - v) / (span if span > 0 else 1.0)
            return int(np.argmin(cost))
        if any(s.moving is None for s in self.states):
            raise InvalidInputError(f"object {self.name!r} was trained without articulation values (states from "
                                    "scans): its states cannot be chosen by articulation or motion; train it on "
                                    "recordings with /object/articulation (hoi track-object with state meshes)")
        if moving is None:
            raise InvalidInputError(f"object {self.name!r} is rigid: its states are still/moving; say "
                                    "whether it moves (moving=True or False)")
        for s in self.states:
            if s.moving == bool(moving):
                return s.index
        raise InvalidInputError(f"object {self.name!r}: no {'moving' if moving else 'still'} state was "
                                "observed in training")

    def transition(self, before: int, after: int) -> TransitionModel | None:
        """The learned transition from state ``before`` to ``after``, or None."""
        for t in self.transitions:
            if t.before == before and t.after == after:
                return t
        return None

    # -- files --------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the model (versioned .npz, atomically: temporary file, then os.replace)."""
        path = Path(path)
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise InvalidInputError(f"{path}: folder {folder} does not exist; create it or choose another path")
        stored = [source_in_file(str(source), folder) for source in self.sources]
        header = {
            "format": MODEL_FORMAT, "version": MODEL_VERSION, "name": self.name, "fps": float(self.fps),
            "articulation_names": list(self.articulation_names), "sources": stored,
            # what each demonstration file held when the model was trained: a copy or a checkout gives
            # a file a new time, and only a change of content makes the model stale (the sidebar)
            "source_digests": {name: file_sha256(source) for name, source in zip(stored, self.sources)
                               if os.path.isfile(str(source))},
            "anatomy": self.anatomy.to_dict(),
            "states": [{"index": s.index, "name": s.name,
                        "articulation": {k: float(v) for k, v in s.articulation.items()},
                        "moving": s.moving, "frames": int(s.frames)} for s in self.states],
            "transitions": [{"before": t.before, "after": t.after, "kind": t.kind,
                             "object_duration_s": float(t.object_duration_s),
                             "hand_start_s": float(t.hand_start_s), "hand_end_s": float(t.hand_end_s),
                             "replay_first_s": float(t.replay_first_s), "source": t.source}
                            for t in self.transitions],
        }
        arrays = {"format": np.array(MODEL_FORMAT), "format_version": np.array(MODEL_VERSION),
                  "header": np.array(json.dumps(header)),
                  "mesh_vertices": np.asarray(self.mesh_vertices, float),
                  "mesh_faces": np.asarray(self.mesh_faces, np.int64)}
        for s in self.states:
            arrays[f"state{s.index}_mean_angles"] = np.asarray(s.mean_angles, float)
            arrays[f"state{s.index}_palm"] = np.asarray(s.palm, float)
            arrays.update(_prior_arrays(s.prior, f"state{s.index}_prior_"))
        for i, t in enumerate(self.transitions):
            arrays[f"transition{i}_replay_angles"] = np.asarray(t.replay_angles, float)
            arrays[f"transition{i}_replay_palm"] = np.asarray(t.replay_palm, float)
            arrays[f"transition{i}_hand_intervals_s"] = np.asarray(t.hand_intervals_s, float).reshape(-1, 2)
            arrays[f"transition{i}_observed_offsets_s"] = np.asarray(t.observed_offsets_s, float).reshape(-1, 2)
        write_atomic(path, lambda fh: np.savez(fh, **arrays))

    @classmethod
    def load(cls, path) -> "TrainedObject":
        """Read a model written by :meth:`save`; another format or version -> FileFormatError."""
        path = Path(path)
        data, _ = open_versioned_npz(path, MODEL_FORMAT, MODEL_VERSION,
                                     "object model not found (train one with 'hoi train')",
                                     f"not an object model (a {MODEL_SUFFIX} written by 'hoi train')",
                                     "train the object again with 'hoi train'")
        with data:
            try:
                h = json.loads(str(data["header"]))
                anatomy = Anatomy.from_dict(h["anatomy"], f"{path} (anatomy)")
                states = []
                for s in h["states"]:
                    i = int(s["index"])
                    states.append(StateModel(i, str(s["name"]), {k: float(v) for k, v in s["articulation"].items()},
                                             None if s["moving"] is None else bool(s["moving"]),
                                             _prior_from(data, f"state{i}_prior_", f"{path} state {i}"),
                                             np.asarray(data[f"state{i}_mean_angles"], float).reshape(N_JOINTS, 3),
                                             np.asarray(data[f"state{i}_palm"], float).reshape(4, 4),
                                             int(s.get("frames", 0))))
                transitions = []
                for i, t in enumerate(h["transitions"]):
                    transitions.append(TransitionModel(
                        int(t["before"]), int(t["after"]), str(t["kind"]), float(t["object_duration_s"]),
                        float(t["hand_start_s"]), float(t["hand_end_s"]),
                        np.asarray(data[f"transition{i}_replay_angles"], float).reshape(-1, N_JOINTS, 3),
                        np.asarray(data[f"transition{i}_replay_palm"], float).reshape(-1, 4, 4),
                        float(t["replay_first_s"]),
                        np.asarray(data[f"transition{i}_hand_intervals_s"], float).reshape(-1, 2),
                        np.asarray(data[f"transition{i}_observed_offsets_s"], float).reshape(-1, 2),
                        str(t.get("source", ""))))
                model = cls(str(h["name"]), np.asarray(data["mesh_vertices"], float).reshape(-1, 3),
                            np.asarray(data["mesh_faces"], np.int64).reshape(-1, 3),
                            [str(n) for n in h["articulation_names"]], states, transitions, anatomy,
                            float(h["fps"]), [source_from_file(str(s), path.parent) for s in h["sources"]])
            except FileFormatError:
                raise
            except (KeyError, ValueError, TypeError, IndexError) as exc:
                raise FileFormatError(f"{path}: corrupt object model ({type(exc).__name__}: {exc}); train the "
                                      "object again with 'hoi train'") from None
        return model


def source_in_file(source: str, folder) -> str:
    """How a model file in ``folder`` names the demonstration ``source``: an existing file by its
    path relative to the folder (a model and its recordings can move or be checked out together),
    a scenario name ("scenario:...") or a file elsewhere as it is (another drive: absolute)."""
    if source.startswith(SCENARIO_SOURCE) or not os.path.isfile(source):
        return source
    try:
        return Path(os.path.relpath(os.path.abspath(source), os.path.abspath(folder))).as_posix()
    except ValueError:  # Windows: another drive has no relative path
        return os.path.abspath(source)


def source_from_file(stored: str, folder) -> str:
    """The demonstration a model file in ``folder`` names by ``stored`` (:func:`source_in_file`):
    a relative path is taken from the model's folder; absolute paths (models written before
    sources were stored relative) and scenario names stay as they are."""
    if stored.startswith(SCENARIO_SOURCE) or os.path.isabs(stored):
        return stored
    return os.path.normpath(os.path.join(os.path.abspath(folder), stored))


def _prior_arrays(prior, prefix: str) -> dict:
    """The arrays of core.prior.HandPrior.save, keys prefixed (none for a state without a prior:
    a state observed without the hand holding the object)."""
    if prior is None:
        return {}
    counts = np.array([len(c) for c in prior.contacts], np.int64)
    return {prefix + k: v for k, v in {
        "samples": prior.samples, "weights": prior.weights, "sequence_index": prior.sequence_index,
        "sequence_names": np.array(json.dumps(prior.sequence_names)),
        "anatomies": np.array(json.dumps([a.to_dict() for a in prior.anatomies])),
        "anatomy": np.array("" if prior.anatomy is None else prior.anatomy.to_json()),
        "contact_counts": counts,
        "contacts": np.concatenate([np.zeros((0, 3)), *prior.contacts]),
        "contact_weights": np.concatenate([np.zeros(0), *prior.contact_weights]),
        "contact_anchor": prior.contact_anchor, "mesh_vertices": prior.mesh_vertices,
        "mesh_faces": prior.mesh_faces, "sigma": prior.sigma, "contact_sigma": prior.contact_sigma,
        "rotation_scale": np.array(prior.rotation_scale), "contact_presence": prior.contact_presence}.items()}


def _prior_from(data, prefix: str, source: str):
    from .prior import HandPrior

    def get(key):
        return data[prefix + key]

    if prefix + "samples" not in data:
        return None
    counts = get("contact_counts")
    cuts = np.cumsum(counts)[:-1]
    anatomy_json = str(get("anatomy"))
    return HandPrior(
        samples=get("samples"), weights=get("weights"), sequence_index=get("sequence_index"),
        sequence_names=json.loads(str(get("sequence_names"))),
        anatomies=[Anatomy.from_dict(d, f"{source} (anatomy of sequence {i})")
                   for i, d in enumerate(json.loads(str(get("anatomies"))))],
        anatomy=Anatomy.from_json(anatomy_json, f"{source} (anatomy)") if anatomy_json else None,
        contacts=tuple(np.split(get("contacts"), cuts)), contact_weights=tuple(np.split(get("contact_weights"), cuts)),
        contact_anchor=get("contact_anchor"), mesh_vertices=get("mesh_vertices"), mesh_faces=get("mesh_faces"),
        sigma=get("sigma"), contact_sigma=get("contact_sigma"), rotation_scale=float(get("rotation_scale")),
        contact_presence=get("contact_presence"))


# =====================================================================================
# demonstrations
# =====================================================================================
@dataclass
class Demonstration:
    """One observed manipulation (local frames 0..F-1).

    name : file stem or scenario name; fps : frames per second; anatomy : the observed hand
    segments : (F, 16, 4, 4) segment -> camera, metres; object_pose : (F, 4, 4) object -> camera
    angles : (F, 15, 3) radians; timestamps_ns : (F,) int64
    articulation : {name: (F,)} radians or metres, or None
    mesh : (vertices (V, 3), faces (T, 3)) or None (object frame, metres)
    object_states : core.objectstates.ObjectStates of a recording, or None (computed from the
        poses and articulation values by :func:`states_from_arrays`)
    first_frame : the recording's frame index of local frame 0
    """

    name: str
    fps: float
    anatomy: Anatomy
    segments: np.ndarray
    object_pose: np.ndarray
    angles: np.ndarray
    timestamps_ns: np.ndarray
    articulation: dict | None = None
    mesh: tuple | None = None
    object_states: object = None
    first_frame: int = 0
    path: str = ""
    object_path: str | None = None


@dataclass
class Analysis:
    """The states found in one demonstration (for the plots and the model's construction).

    state : (F,) int, -1 in transitions (local frames); state_names; transitions : [Transition]
    (local frames); source : "articulation" | "motion" | "single"; object_states : ObjectStates
    or None; hand_states : HandStates or None (fewer than 3 frames)
    """

    demonstration: Demonstration
    state: np.ndarray
    state_names: list
    transitions: list
    source: str
    object_states: object = None
    hand_states: object = None


def _read_recording(path: str, object_path, mesh, start: int, stop):
    """Demonstration of a recording's frames start..stop (hand from path, object from path or
    from object_path paired by timestamp)."""
    from .handmodel import angles_from_dict
    from .prior import recording_anatomy
    from .recording import HAND_KEYPOINTS, HAND_SEGMENTS, OBJECT_POSE, open_recording

    if not Path(path).is_file():
        raise FileFormatError(f"{path}: recording not found")
    if object_path is not None and not Path(object_path).is_file():
        raise FileFormatError(f"{object_path}: object recording not found")
    stamps, cam, obj, joints, arts, first_kp, indices = [], [], [], [], [], None, []
    with open_recording(path) as rec:
        if not rec.channels.get(HAND_SEGMENTS):
            raise InvalidInputError(f"{path}: the recording has no {HAND_SEGMENTS}; track the hand first: "
                                    f"'hoi track {Path(path).name} -o TRACK.mcap'")
        own = bool(rec.channels.get(OBJECT_POSE)) and object_path is None
        if not own and object_path is None:
            raise InvalidInputError(f"{path}: the recording has no {OBJECT_POSE}; track the object with "
                                    f"'hoi track-object {Path(path).name} -o OBJECT.mcap' and give it "
                                    "(--object OBJECT.mcap)")
        fps = rec.fps
        if mesh is None:
            mesh = rec.object_mesh()
        for frame in rec.iter_frames(start, stop):
            if frame.hand_segments is None:
                raise InvalidInputError(f"{path}: frame {frame.index} has no {HAND_SEGMENTS}; every frame needs "
                                        "it (track the whole recording, or choose the tracked frames with --frames)")
            if own and frame.object_pose is None:
                raise InvalidInputError(f"{path}: frame {frame.index} has no {OBJECT_POSE}; every frame needs "
                                        "it (track the object over the whole recording, or choose frames)")
            indices.append(frame.index)
            stamps.append(frame.timestamp_ns)
            cam.append(frame.hand_segments)
            obj.append(frame.object_pose)
            joints.append(frame.hand_joints)
            arts.append(frame.articulation)
            if first_kp is None and frame.hand_keypoints is not None:
                first_kp = frame.hand_keypoints
        has_kp = bool(rec.channels.get(HAND_KEYPOINTS))
        anatomy = recording_anatomy(rec, first_kp if has_kp else None)
    if not indices:
        raise InvalidInputError(f"{path}: no frame in the range {start}:{'' if stop is None else stop}")
    stamps = np.asarray(stamps, np.int64)
    if object_path is not None:
        object_path = str(object_path)
        by_t, art_t = {}, {}
        with open_recording(object_path) as orec:
            if not orec.channels.get(OBJECT_POSE):
                raise InvalidInputError(f"{object_path}: the recording has no {OBJECT_POSE}; make it with "
                                        f"'hoi track-object REC.mcap -o OBJECT.mcap'")
            if mesh is None:
                mesh = orec.object_mesh()
            wanted = set(stamps.tolist())
            for f in orec.iter_frames():
                if f.timestamp_ns in wanted and f.object_pose is not None:
                    by_t[f.timestamp_ns] = f.object_pose
                    if f.articulation:
                        art_t[f.timestamp_ns] = f.articulation
        missing = [int(i) for i, t in zip(indices, stamps) if int(t) not in by_t]
        if missing:
            raise InvalidInputError(f"{object_path}: has no object pose for {len(missing)} of the {len(stamps)} "
                                    f"frames of {path} (first: frame {missing[0]}); track the object over "
                                    "the same frames (same capture)")
        obj = [by_t[int(t)] for t in stamps]
        if art_t:
            arts = [art_t.get(int(t)) for t in stamps]
    segments = np.stack(cam).astype(float)
    if all(j is not None for j in joints):
        angles = np.stack([angles_from_dict(j) for j in joints])
    else:
        from .kinematics import inverse_kinematics

        angles = inverse_kinematics(anatomy, segments).angles
    articulation = None
    names = sorted({k for a in arts if a for k in a})
    if names:
        articulation = {}
        for n in names:
            v = np.array([a.get(n, np.nan) if a else np.nan for a in arts], float)
            ok = np.isfinite(v)
            if ok.sum() >= 1 and not ok.all():
                v[~ok] = np.interp(np.flatnonzero(~ok), np.flatnonzero(ok), v[ok])
            if ok.any():
                articulation[n] = v
        articulation = articulation or None
    return Demonstration(Path(path).stem, float(fps), anatomy, segments, np.stack(obj).astype(float),
                         np.asarray(angles, float), stamps, articulation, mesh, None, int(indices[0]),
                         str(path), None if object_path is None else str(object_path))


def demonstration_from_scenario(scenario, frames=None, name: str | None = None) -> Demonstration:
    """A demonstration from a ``core.scenarios`` ground truth (no rendering).

    frames : None (all), a (start, stop) pair (stop exclusive) or a slice
    """
    from .kinematics import forward_kinematics

    if scenario.object is None or scenario.object_pose is None:
        raise InvalidInputError(f"scenario {scenario.name!r} has no object; train on an object scenario "
                                "(cup, phone, camera, pestle)")
    F = len(scenario.object_pose)
    if frames is None:
        sel = slice(0, F)
    elif isinstance(frames, slice):
        sel = frames
    else:
        try:
            a, b = frames
            sel = slice(int(a), None if b is None else int(b))
        except (TypeError, ValueError):
            raise InvalidInputError(f"frames={frames!r}: give (start, stop) or a slice") from None
    idx = np.arange(F)[sel]
    if len(idx) == 0 or (sel.step not in (None, 1)):
        raise InvalidInputError(f"scenario {scenario.name!r}: frames {frames!r} must be a non-empty range of "
                                f"0..{F - 1} with step 1")
    cam = forward_kinematics(scenario.anatomy, scenario.hand)[idx]
    art = None
    if scenario.articulation:
        art = {k: np.asarray(v, float)[idx] for k, v in scenario.articulation.items()}
    times = np.round(idx / scenario.fps * 1e9).astype(np.int64)
    return Demonstration(name or scenario.name, float(scenario.fps), scenario.anatomy, cam,
                         np.asarray(scenario.object_pose, float)[idx], np.asarray(scenario.hand.angles, float)[idx],
                         times, art, tuple(scenario.object.mesh()[:2]), None, int(idx[0]),
                         f"{SCENARIO_SOURCE}{scenario.name}")


def states_from_arrays(object_pose, times_s, articulation=None, settings=None):
    """Object states without scans (``core.objectstates``' articulation and motion parts).

    object_pose : (F, 4, 4) object -> camera; times_s : (F,) seconds
    articulation : {name: (F,)} or None
    Returns (state (F,) int, -1 in transitions; state_names; [Transition] in frames 0..F-1;
    source "articulation" | "motion"; articulation or None).
    """
    from .objectstates import StateSettings, articulation_distances, motion, segment

    settings = (settings or StateSettings()).check()
    poses = np.asarray(object_pose, float)
    F = len(poses)
    if articulation:
        values = {k: np.asarray(v, float) for k, v in articulation.items()}
        extremes = {k: (float(v.min()), float(v.max())) for k, v in values.items()}
        d, gap, names = articulation_distances(values, extremes)
        state, trans = segment(d, gap, settings.articulation_band, settings.min_run_frames, None, "articulation")
        return state, names, trans, "articulation", values
    moving, _, _, trans = motion(poses, np.asarray(times_s, float), settings)
    state = moving.astype(np.int64)
    for t in trans:
        state[(np.arange(F) > t.start) & (np.arange(F) < t.end)] = -1
    return state, ["still", "moving"], trans, "motion", None


def _local(transitions, offset):
    from .objectstates import Transition

    return [Transition(t.start - offset, t.end - offset, t.midpoint - offset, t.before, t.after, t.kind)
            for t in transitions]


def _iter_analyse(demo: Demonstration, scans, state_settings, hand_options, start, stop):
    """Job: the Analysis of one demonstration (object states, then hand states)."""
    from .handstates import hand_states

    F = len(demo.segments)
    ostates = None
    if F < 3:
        state, names, trans, source, art = np.zeros(F, np.int64), ["single"], [], "single", demo.articulation
    elif demo.path and not demo.path.startswith(SCENARIO_SOURCE):
        from .objectstates import iter_object_states

        job = iter_object_states(demo.path, demo.object_path, mesh=demo.mesh, start=start, stop=stop,
                                 settings=state_settings, scans=scans)
        while True:
            try:
                _, _, label = next(job)
            except StopIteration as done:
                ostates = done.value
                break
            yield f"{demo.name}: object states: {label}"
        if len(ostates.frames) != F or ostates.frames[0] != demo.first_frame:
            raise InvalidInputError(f"{demo.path}: the object states cover {len(ostates.frames)} frames, the hand "
                                    f"{F}; give an object recording with a pose on every hand frame")
        state = ostates.state.copy()
        names, source = list(ostates.state_names), ostates.source
        trans = _local(ostates.transitions, demo.first_frame)
        art = ostates.articulation
    else:
        state, names, trans, source, art = states_from_arrays(demo.object_pose, demo.timestamps_ns * 1e-9,
                                                              demo.articulation, state_settings)
    if art is not None:
        demo.articulation = art
    hs = None
    if F >= 3:
        yield f"{demo.name}: hand states"
        hs = hand_states(demo.angles, demo.fps, trans, **(hand_options or {}))
    return Analysis(demo, np.asarray(state, np.int64), names, trans, source, ostates, hs)


def _mean_pose(poses: np.ndarray) -> np.ndarray:
    """(N, 4, 4) -> (4, 4): mean translation, chordal mean rotation (SVD projection)."""
    out = np.eye(4)
    out[:3, 3] = poses[:, :3, 3].mean(axis=0)
    u, _, vt = np.linalg.svd(poses[:, :3, :3].mean(axis=0))
    d = np.sign(np.linalg.det(u @ vt))
    out[:3, :3] = u @ np.diag([1.0, 1.0, d]) @ vt
    return out


def _state_key(analysis: Analysis, s: int):
    if analysis.source == "articulation":
        return ("articulation", int(s))
    if analysis.source == "motion":
        return ("motion", bool(s))
    if analysis.source == "scans":
        return ("scans", int(s))
    return ("single",)


# =====================================================================================
# training
# =====================================================================================
def iter_train_object(hand_paths, object_paths=None, mesh=None, name: str | None = None, frames=None,
                      single_state: bool = False, scans: bool | None = None, state_settings=None,
                      hand_options: dict | None = None, prior_options: dict | None = None):
    """Job: train an object from demonstrations; yields (step, total, label), returns TrainedObject.

    hand_paths : recordings with /hand/segments (``hoi track``) and /object/pose (or given by
        object_paths), or :class:`Demonstration` objects (e.g. demonstration_from_scenario)
    object_paths : None or one object recording (``hoi track-object``) per hand path (None entries:
        the hand recording's own /object/pose)
    mesh : (vertices (V, 3), faces (T, 3)) object frame, metres; default the first demonstration's
        mesh ("object.ply" attachment)
    name : the object's name (default: the first demonstration's name, e.g. the recording's stem)
    frames : (start, stop) frames of every recording (stop exclusive, None = to the end); a
        Demonstration item is used as it is (choose its frames when making it)
    single_state : allow a model with one state when no transition is found (the pestle)
    scans : compute the distance matrix (equation 6.1) for recordings; None: where the
        recording has articulation values (core.objectstates' default)
    state_settings : core.objectstates.StateSettings; hand_options : core.handstates options;
    prior_options : core.prior.build_prior keywords (sigma_factor, ...)
    """
    from .prior import CONTACT_THRESHOLD, _make_sequence, build_prior

    items = list(hand_paths) if isinstance(hand_paths, (list, tuple)) else [hand_paths]
    if not items:
        raise InvalidInputError("no demonstration given; name at least one tracked recording")
    objects = [None] * len(items) if object_paths is None else list(object_paths)
    if len(objects) != len(items):
        raise InvalidInputError(f"{len(objects)} object recordings for {len(items)} hand recordings; give one "
                                "--object per recording, in the same order")
    start, stop = (0, None) if frames is None else frames
    try:
        start = int(start)
        stop = None if stop is None else int(stop)
    except (TypeError, ValueError):
        raise InvalidInputError(f"frames={frames!r}: give (start, stop) whole numbers") from None
    if start < 0 or (stop is not None and stop <= start):
        raise InvalidInputError(f"frames={frames!r}: expected 0 <= start < stop")
    total = 3 * len(items) + 2
    step = 0
    analyses = []
    for item, object_path in zip(items, objects):
        if isinstance(item, Demonstration):
            demo = item
        else:
            yield step, total, f"reading {Path(str(item)).name}"
            demo = _read_recording(str(item), object_path, mesh, start, stop)
        step += 1
        yield step, total, f"{demo.name}: {len(demo.segments)} frames"
        job = _iter_analyse(demo, scans, state_settings, hand_options, start, stop)
        while True:
            try:
                label = next(job)
            except StopIteration as done:
                analysis = done.value
                break
            yield step, total, label
        step += 2
        yield step, total, (f"{demo.name}: {len(analysis.transitions)} object transitions ({analysis.source}), "
                            f"{0 if analysis.hand_states is None else len(analysis.hand_states.transitions)} "
                            "hand transitions")
        analyses.append(analysis)

    # one source for every demonstration
    sources = {a.source for a in analyses if a.source != "single" or a.transitions}
    if not any(a.transitions for a in analyses):
        if not single_state:
            first = analyses[0]
            if first.source == "motion":
                raise InvalidInputError(
                    f"{first.demonstration.path or first.demonstration.name}: no state change found: the object "
                    "never moves (a rigid object that is only held still teaches no transition); record it being "
                    "moved, or learn a single state (single_state=True, --single-state)")
            if first.source == "single":
                raise InvalidInputError(
                    f"{first.demonstration.path or first.demonstration.name}: only {len(first.state)} frames, too "
                    "few to find a state change (at least 3); give more frames, or learn a single state "
                    "(single_state=True, --single-state)")
            raise InvalidInputError(
                f"{first.demonstration.path or first.demonstration.name}: no state change found "
                f"(states from {first.source}); record the object changing state, or learn a single state "
                "(single_state=True, --single-state)")
        for a in analyses:
            a.source = "single"
            a.state = np.zeros(len(a.state), np.int64)
            a.state_names = ["single"]
        sources = {"single"}
    elif len(sources) > 1:
        raise InvalidInputError(f"the demonstrations disagree on the object's states ({', '.join(sorted(sources))}): "
                                "train articulated and rigid demonstrations of one object separately")
    kind = sources.pop()
    short = [a.demonstration.name for a in analyses if a.source == "single"]
    if kind != "single" and short:
        raise InvalidInputError(f"{short[0]}: fewer than 3 frames, too short to find the object's states, while "
                                f"the other demonstrations have {kind} states; leave it out or give more frames")
    art_names = sorted(analyses[0].demonstration.articulation or {}) if kind == "articulation" else []
    if kind == "articulation":
        for a in analyses:
            if sorted(a.demonstration.articulation or {}) != art_names:
                raise InvalidInputError(f"{a.demonstration.name}: its articulations "
                                        f"{sorted(a.demonstration.articulation or {})} differ from "
                                        f"{analyses[0].demonstration.name}'s {art_names}")

    first = analyses[0].demonstration
    if mesh is None:
        mesh = first.mesh
        for a in analyses[1:]:
            other = a.demonstration.mesh
            if mesh is not None and other is not None and (
                    np.shape(other[0]) != np.shape(mesh[0]) or not np.allclose(other[0], mesh[0], atol=1e-6)):
                raise InvalidInputError(f"{a.demonstration.path or a.demonstration.name}: its object mesh differs "
                                        f"from {first.path or first.name}'s; a model is for one object: train "
                                        "one per object, or give the mesh they share (--mesh MESH.ply)")
    if mesh is None:
        raise InvalidInputError(f"{first.path or first.name}: no object mesh: the recording has no 'object.ply' "
                                "attachment; give the mesh (mesh=(vertices, faces), --mesh MESH.ply)")
    vertices = np.asarray(mesh[0], float)
    faces = np.asarray(mesh[1], np.int64)
    if vertices.ndim != 2 or vertices.shape[-1] != 3 or not len(vertices) or faces.ndim != 2 or not len(faces):
        raise InvalidInputError("the object mesh is empty or malformed: vertices (V, 3), faces (T, 3) needed")

    # states
    keys = sorted({_state_key(a, s) for a in analyses for s in np.unique(a.state) if s >= 0})
    index = {k: i for i, k in enumerate(keys)}
    states = []
    for k in keys:
        seqs, means, palms, arts, count = [], [], [], {n: [] for n in art_names}, 0
        for a in analyses:
            d = a.demonstration
            sel = np.flatnonzero([(s >= 0 and _state_key(a, s) == k) for s in a.state])
            if not len(sel):
                continue
            count += len(sel)
            seq = _make_sequence(f"{d.name}:{k}", d.anatomy, d.segments, d.object_pose, d.fps, vertices, faces,
                                 sel, CONTACT_THRESHOLD)
            seqs.append(seq)
            means.append(d.angles[sel].mean(axis=0))
            palms.append(_mean_pose(seq.segments[:, 0]))
            for n in art_names:
                arts[n].append(float(d.articulation[n][sel].mean()))
        prior = build_prior(seqs, mesh=(vertices, faces), **(prior_options or {}))
        palm = _mean_pose(np.stack(palms))
        art = {n: float(np.mean(v)) for n, v in arts.items()}
        if k[0] == "articulation":
            label = ", ".join(f"{n}={v:.3f}" for n, v in art.items())
            moving = None
        elif k[0] == "motion":
            label, moving = ("moving" if k[1] else "still"), bool(k[1])
        elif k[0] == "scans":
            label, moving = f"scan state {k[1]}", None
        else:
            label, moving = "single", None
        states.append(StateModel(index[k], label, art, moving, prior, np.mean(means, axis=0), palm, count))
    step += 1
    yield step, total, f"{len(states)} states: " + "; ".join(f"{s.name} ({s.frames} frames, {len(s.prior.samples)} "
                                                             "prior samples)" for s in states)

    # transitions
    observations = {}
    for a in analyses:
        d = a.demonstration
        F = len(d.segments)
        for j, tr in enumerate(a.transitions):
            kb = index[_state_key(a, tr.before)]
            ka = index[_state_key(a, tr.after)]
            hand = a.hand_states.for_object_transition(j) if a.hand_states is not None else []
            if hand:
                h0, h1 = min(t.start for t in hand), max(t.end for t in hand)
                pieces = [((t.start - tr.midpoint) / d.fps, (t.end - tr.midpoint) / d.fps) for t in hand]
            else:
                h0, h1 = tr.start, tr.end
                pieces = []
            lo, hi = max(0, int(math.floor(h0))), min(F - 1, int(math.ceil(h1)))
            palm = invert_transform(d.object_pose[lo:hi + 1]) @ d.segments[lo:hi + 1, 0]
            observations.setdefault((kb, ka, tr.kind), []).append(dict(
                start=(h0 - tr.midpoint) / d.fps, end=(h1 - tr.midpoint) / d.fps,
                duration=(tr.end - tr.start) / d.fps, angles=d.angles[lo:hi + 1].copy(), palm=palm,
                first=(lo - tr.midpoint) / d.fps, pieces=np.asarray(pieces, float).reshape(-1, 2),
                source=f"{d.name}:{tr.midpoint + d.first_frame:.1f}"))
    transitions = []
    for (kb, ka, kind_), obs in sorted(observations.items(), key=lambda kv: kv[0][:2]):
        order = sorted(range(len(obs)), key=lambda i: (obs[i]["end"] - obs[i]["start"], i))
        o = obs[order[(len(obs) - 1) // 2]]
        transitions.append(TransitionModel(kb, ka, kind_, o["duration"], o["start"], o["end"], o["angles"],
                                           o["palm"], o["first"], o["pieces"],
                                           np.array([[x["start"], x["end"]] for x in obs], float), o["source"]))
    model = TrainedObject(name or first.name, vertices, faces, art_names, states, transitions, first.anatomy,
                          float(first.fps), [a.demonstration.path or a.demonstration.name for a in analyses],
                          analyses)
    yield total, total, (f"{len(transitions)} transitions" + (": " if transitions else "") + "; ".join(
        f"{states[t.before].name} -> {states[t.after].name}: hand {t.hand_start_s:+.2f}..{t.hand_end_s:+.2f} s"
        for t in transitions))
    return model


def train_object(hand_paths, object_paths=None, mesh=None, **options) -> TrainedObject:
    """:func:`iter_train_object` without progress (same arguments)."""
    from .jobs import run

    return run(iter_train_object(hand_paths, object_paths, mesh, **options))


# =====================================================================================
# pictures
# =====================================================================================
def plot_state_poses(model: TrainedObject, state: int, path, max_poses: int = 40) -> None:
    """PNG of the hand poses observed in one object state, in object coordinates (figure 6.9):
    up to ``max_poses`` of the state prior's samples (evenly spaced) as stick skeletons over
    points of the object mesh's surface (at most 4000), in three views (object x-y, x-z, y-z), metres -> millimetres."""
    from .kinematics import keypoints_from_segments
    from .plots import check_png_path, pyplot, save_png

    if not isinstance(model, TrainedObject):
        raise InvalidInputError(f"plot_state_poses needs a TrainedObject, not {type(model).__name__}")
    if not (isinstance(state, (int, np.integer)) and 0 <= state < len(model.states)):
        raise InvalidInputError(f"state {state!r}: object {model.name!r} has states 0..{len(model.states) - 1}")
    check_png_path(path)
    s = model.states[state]
    samples = s.prior.samples
    pick = np.unique(np.linspace(0, len(samples) - 1, min(max_poses, len(samples))).round().astype(int))
    anatomies = s.prior.anatomies
    kps = np.stack([keypoints_from_segments(anatomies[int(s.prior.sequence_index[i])], samples[i])
                    for i in pick]) * 1000.0                       # (n, 21, 3) mm
    from .prior import contact_candidates

    verts = contact_candidates(model.mesh_vertices, model.mesh_faces) * 1000.0      # surface points, mm
    if len(verts) > 4000:
        verts = verts[np.random.default_rng(0).choice(len(verts), 4000, replace=False)]
    chains = [[0, 1 + 4 * f, 2 + 4 * f, 3 + 4 * f, 4 + 4 * f] for f in range(5)] + [[1, 5, 9, 13, 17]]
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(11, 4), dpi=100)
    colours = plt.get_cmap("viridis")
    for ax, (a, b) in zip(axes, ((0, 1), (0, 2), (1, 2))):
        ax.scatter(verts[:, a], verts[:, b], s=1, color="0.7", lw=0)
        for n, kp in enumerate(kps):
            c = colours(n / max(len(kps) - 1, 1))
            for chain in chains:
                ax.plot(kp[chain, a], kp[chain, b], color=c, lw=0.7, alpha=0.7)
        ax.set_xlabel("xyz"[a] + " (mm)")
        ax.set_ylabel("xyz"[b] + " (mm)")
        ax.set_aspect("equal", adjustable="datalim")
    fig.suptitle(f"{model.name}: hand poses observed in state {s.name!r} ({len(pick)} of {len(samples)}, "
                 "object coordinates, fig. 6.9; colour: time)", fontsize=9)
    fig.tight_layout()
    save_png(fig, path)


def plot_training(model_or_analysis, folder) -> list:
    """PNGs of a training run into ``folder`` (created if its parent exists): per state of a
    model the observed hand poses in object coordinates (figure 6.9, ``NAME_stateI_poses.png``);
    per demonstration of the training run the distance matrix (figure 6.4a, where scans were
    computed, ``DEMO_distance_matrix.png``), the column deviation (figure 6.4b,
    ``DEMO_column_std.png``; without scans the object's speed, ``DEMO_object_speed.png``) and
    the hand's PCA curve with its intervals (figure 6.6, ``DEMO_hand_states.png``).
    model_or_analysis : a TrainedObject (a model read from a file has no run: its state plots
    only), an Analysis or a list of them. Returns the paths written."""
    from .handstates import plot_hand_states
    from .objectstates import plot_column_std, plot_distance_matrix

    model = model_or_analysis if isinstance(model_or_analysis, TrainedObject) else None
    if model is not None:
        analyses = model.analysis
    elif isinstance(model_or_analysis, Analysis):
        analyses = [model_or_analysis]
    else:
        analyses = list(model_or_analysis)
        if not all(isinstance(a, Analysis) for a in analyses):
            raise InvalidInputError("plot_training takes a TrainedObject, an Analysis or a list of Analysis")
    if not analyses and model is None:
        raise InvalidInputError("no training analysis to plot")
    folder = Path(folder)
    if not folder.is_dir():
        if not folder.parent.is_dir():
            raise InvalidInputError(f"{folder}: its folder {folder.parent} does not exist; create it first")
        folder.mkdir()
    out = []
    if model is not None:
        for s in model.states:
            p = folder / f"{model.name}_state{s.index}_poses.png"
            plot_state_poses(model, s.index, p)
            out.append(p)
    for n, a in enumerate(analyses):
        stem = a.demonstration.name if sum(x.demonstration.name == a.demonstration.name for x in analyses) == 1 \
            else f"{a.demonstration.name}_{n}"
        if a.object_states is not None:
            if a.object_states.distances is not None:
                p = folder / f"{stem}_distance_matrix.png"
                plot_distance_matrix(a.object_states, p)
                out.append(p)
            p = folder / (f"{stem}_column_std.png" if a.object_states.column_std is not None
                          else f"{stem}_object_speed.png")
            plot_column_std(a.object_states, p)
            out.append(p)
        if a.hand_states is not None:
            p = folder / f"{stem}_hand_states.png"
            plot_hand_states(a.hand_states, p, title=f"{stem}: hand states (fig. 6.6), "
                             f"{len(a.hand_states.transitions)} transitions; blue: object midpoints")
            out.append(p)
    return out


__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "MODEL_SUFFIX", "StateModel", "TransitionModel", "TrainedObject",
           "Demonstration", "Analysis", "demonstration_from_scenario", "states_from_arrays", "iter_train_object",
           "train_object", "plot_state_poses", "plot_training"]
