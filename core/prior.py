"""The object-dependent hand pose prior (thesis 5.2-5.4.1 and 5.3, equations 5.1, 5.2, 5.7).

Training (5.3): a hand is tracked while it manipulates an object whose mesh
and per-frame pose are known. ``sequence_from_scenario`` (ground truth of
``core.scenarios``) and ``sequence_from_recording`` (tracked recordings with
``/hand/segments`` and ``/object/pose``) map every segment pose into the
object's frame, select the frames in which the hand firmly holds the object
(``firm_grasp_frames``, the velocity criterion of figure 5.8) and collect the
contact points of every segment. ``build_prior`` pools several sequences into
a :class:`HandPrior`: per segment a Parzen-Rosenblatt estimate with a 6D
Gaussian kernel (eq. 5.2), the segments independent (eq. 5.1), and a 3D
kernel estimate over the contact points (the sum inside eq. 5.7).
``HandPrior.retargeted`` carries the samples over to another hand (5.4.1,
``core.retarget``), ``HandPrior.warped`` onto another object (5.4.2 through a
``core.warp.MeshWarp``).

Choices the thesis leaves open (and why):

* **6D distance.** Position in metres plus orientation as the *chordal*
  rotation distance scaled by ``rotation_scale`` metres per radian:
  ``d^2 = |t - t_i|^2 + s^2 * |R - R_i|_F^2 / 2 = |t - t_i|^2 + s^2 (2 sin(theta/2))^2``
  with theta the angle of the relative rotation. For small angles
  ``2 sin(theta/2) = theta`` (1 % off at 28 degrees, 10 % at 90 degrees); it is an
  exact Euclidean embedding (``[t, s * vec(R) / sqrt(2)]``, 12 numbers), so
  the nearest-neighbour heuristic runs on a ``scipy.spatial.cKDTree`` and the
  Parzen sum of N queries against M samples is two matrix products (BLAS)
  and one ``logsumexp``. The kernel's normalisation is eq. 5.2's 6D constant
  ``(2 pi sigma^2)^-3`` (the rotation manifold is three-dimensional).
* **rotation_scale = 0.02 m per radian** (ROTATION_SCALE): turning a phalanx
  by one radian about its proximal joint moves its far end by its length,
  20-45 mm; 20 mm, the distal phalanges' length, makes a degree of
  orientation count like a third of a millimetre, so a sample's position
  dominates and the fingertips' orientation still matters.
* **sigma** per segment: the maximum over samples of the distance to the
  nearest *other* sample (the maximum nearest-neighbour heuristic), times
  ``sigma_factor`` (thesis: 10), kept within [``min_sigma``, ``max_sigma``] =
  [5, 30] mm (MIN_SIGMA, MAX_SIGMA). Near-repeated poses count once (one per
  cell of a 1 mm grid in the 12D embedding, MERGE_TOLERANCE): ground-truth
  sequences hold the same pose in every firmly held frame, creeping by a
  fraction of a millimetre at the hold's ends, and with the repeats the
  nearest-neighbour distances measure the frame rate, not the spread. The
  floor serves a single such sequence (no spread at all); 5 mm is below the
  tracker's error on the cup sample (7.4 mm, docs/benchmarks.md), the
  accuracy training data has. The cap: the thesis applied its factor to
  densely sampled tracked frames, and so do we get centimetre kernels from
  the tracked cup sample (``hoi track`` + ``hoi track-object``: 16-28 mm,
  within the bounds); on sparse ground truth the largest gap between two
  sequences' held poses (6-18 mm for seven persons on the big cup) times 10
  would give kernels of 6-18 cm, wider than the cup, and a kernel wider than
  the handle (openings of 20-45 mm) no longer says where on it the hand
  goes. Measured (benchmarks/bench_prior.py): seven persons per cup give
  30 mm for nearly every segment, one ground-truth sequence 5 mm. The tracker widens a
  prior's kernels to at least ``HandTrackSettings.prior_min_sigma`` (15 mm, about the smallest a
  tracked prior has; :meth:`HandPrior.widened`); grasp synthesis keeps them.
* **Sample weights** (5.5): every sequence carries the same total weight
  1/K, shared equally by its frames.
* **Contacts.** A segment's surface is the tracker's primitive
  (``core.handpatches.tracker_shapes``): the distance of a point to it is
  approximated by its distance to the capsule axis ``[y0, y1]`` on the
  segment's Y axis minus the mean of the two radii (exact for a round
  capsule, within half the radii's difference, about 0.5 mm, for the
  elliptic one). The palm has no primitive there and collects no contacts
  (its contacts are not used by the synthesis, eq. 5.7 is for the distal
  phalanges). The object's points: its mesh vertices when the mesh is finer
  than CONTACT_SPACING (1.5 mm mean edge), else the vertices plus
  ``trimesh.sample.sample_surface`` points, one per CONTACT_SPACING^2 of area
  (fixed seed, so the same mesh gives the same points). A point is a contact
  of segment s if it is within ``contact_threshold`` (3 mm) of s's surface in
  any selected frame; the pooled points are the segment's contacts.
* **contact_sigma**: the maximum nearest-neighbour distance among a
  segment's pooled contact points times ``contact_sigma_factor`` = 2
  (CONTACT_SIGMA_FACTOR; the thesis names the heuristic for sigma_c without
  a factor): the points are about CONTACT_SPACING apart, so sigma_c is a few
  millimetres, the size of the warp's residual error the term exists to fix.
  Contact points are weighted like the samples: each sequence the same total.
* **contact_presence**: the share of the sequences in which a segment touched the object. The
  contact density is the mixture ``pi * kernel sum + (1 - pi) * u``, u uniform over the object's
  bounding box grown by CONTACT_FREE_MARGIN (3 cm): every sequence counts equally, also those in
  which the segment touched nothing. Pooling only the observed points (the thesis's wording)
  lets six two-finger demonstrations penalise a middle finger kept out of a tiny handle as if
  no demonstration had done so.
* **contact_anchor**: the mean observed contact point of a segment in its
  own frame (over every selected frame and every contact point of that
  frame; a prior averages its sequences' anchors, each sequence alike). Retargeting scales it with the new hand: its Y coordinate keeps its
  distance from the segment's distal end for distal phalanges (the fingertip
  positions are what retargeting keeps) and scales with the length for the
  others; X and Z scale with the radii. Warping keeps it (it lives in the
  segment's frame).
* **Retargeting** keeps sigma and the contacts: mapping all samples to one
  hand removes the between-hands spread, and a sigma recomputed on that
  would make the transferred prior narrower, the opposite of the thesis's
  remark that the heuristic was already too restrictive.
* **Temporal segmentation** (figure 5.8): see :func:`firm_grasp_frames`;
  contacts narrow its runs (a firm frame has some finger segment in contact).
* **Tracked recordings**: ``hoi track`` writes only the hand; the object's
  poses then come from a second recording (``hoi track-object``'s result,
  ``object_path=`` / ``--object``), paired by timestamp. The hand's anatomy:
  the "hand_anatomy.json" attachment, else fitted to the first frame's
  /hand/keypoints (core.fitting).
* **Speed**: the candidate points are made once per mesh (cached), the
  contacts are tested only on the frames the velocity criterion keeps, and
  frames repeating an earlier one (10 micrometres) reuse its result.

File format: a versioned ``.npz`` (PRIOR_FORMAT, PRIOR_VERSION) written
atomically, with the samples, weights, sequence names, the source anatomies
(as anatomy JSON), the object mesh and the kernel widths.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree
from scipy.special import logsumexp

from .anatomy import Anatomy
from .errors import FileFormatError, InvalidInputError
from .files import open_versioned_npz, write_atomic
from .handmodel import FINGER_SEGMENTS, N_SEGMENTS, SEGMENT_NAMES
from .transforms import invert_transform

PRIOR_FORMAT = "hoi.prior"
PRIOR_VERSION = 1

ROTATION_SCALE = 0.02          # metres per radian in the 6D distance
SIGMA_FACTOR = 10.0            # thesis 5.2.2
MIN_SIGMA = 0.005              # metres
MAX_SIGMA = 0.03               # metres
MERGE_TOLERANCE = 0.001        # metres (6D embedding): near-repeated poses count once for sigma
CONTACT_THRESHOLD = 0.003      # metres
CONTACT_SPACING = 0.0015       # metres between the object's contact candidate points
CONTACT_SIGMA_FACTOR = 2.0
MIN_CONTACT_SIGMA = 0.001      # metres
CONTACT_FREE_MARGIN = 0.03     # metres around the object: where a hand that touches nothing goes

#: temporal segmentation thresholds (firm_grasp_frames)
SMOOTH_S = 0.15                # Gaussian smoothing of the trajectories, seconds (sigma)
HAND_STILL_SPEED = 0.03        # m/s: a hand segment moving slower in object coordinates is "with the object"
HAND_STILL_TURN = 0.6          # rad/s: likewise for its turning
OBJECT_MOVING_SPEED = 0.03     # m/s: the object moves (camera frame)
OBJECT_MOVING_TURN = 0.3       # rad/s
MIN_FIRM_FRAMES = 3

_DISTAL = FINGER_SEGMENTS[:, 2]
_CANDIDATES: dict = {}         # contact candidate points per mesh (a few meshes)
_EMPTY3 = np.zeros((0, 3))


# =====================================================================================
# small helpers
# =====================================================================================
def _poses(poses, what: str, lead: int | None = None) -> np.ndarray:
    a = np.asarray(poses, dtype=float)
    if a.ndim < 2 or a.shape[-2:] != (4, 4):
        raise InvalidInputError(f"{what} must be 4x4 transforms (..., 4, 4), not shape {a.shape}")
    if lead is not None and a.ndim != lead + 2:
        raise InvalidInputError(f"{what} must have shape {'(N, ' * lead}4, 4), not {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{what} contain NaN or infinite values")
    return a


def _embed(poses: np.ndarray, rotation_scale: float) -> np.ndarray:
    """(N, 4, 4) -> (N, 12) Euclidean embedding [t, s * vec(R) / sqrt(2)] of the 6D distance."""
    n = len(poses)
    return np.concatenate([poses[:, :3, 3], poses[:, :3, :3].reshape(n, 9) * (rotation_scale / np.sqrt(2.0))],
                          axis=1)


def _max_nn(points: np.ndarray) -> float:
    """Largest distance of a point to its nearest other point (0 for fewer than 2 points)."""
    if len(points) < 2:
        return 0.0
    d, _ = cKDTree(points).query(points, k=2)
    return float(np.max(d[:, 1]))


def _merged(points: np.ndarray, tolerance: float = MERGE_TOLERANCE) -> np.ndarray:
    """One point per cell of a ``tolerance`` grid (the cell's first point): near-repeats merged."""
    if len(points) < 2:
        return points
    _, first = np.unique(np.floor(points / tolerance).astype(np.int64), axis=0, return_index=True)
    return points[np.sort(first)]


def _check_anatomy(anatomy, what="anatomy") -> Anatomy:
    if not isinstance(anatomy, Anatomy):
        raise InvalidInputError(f"{what} must be an Anatomy, not {type(anatomy).__name__}")
    return anatomy


def _same_anatomy(a: Anatomy, b: Anatomy) -> bool:
    return (a.side == b.side and np.array_equal(a.rest_keypoints, b.rest_keypoints)
            and np.array_equal(a.thickness, b.thickness))


def _capsules(anatomy: Anatomy):
    """Per segment (y0, y1, mean radius) of the tracker's primitive, (16,) each, metres.

    The primitive without its taper (a round capsule of the joint's radius): the contact
    threshold and the segments' diameters of 5.2-5.5 were measured with it (docs/benchmarks.md)."""
    from .handpatches import tracker_shapes

    shapes = tracker_shapes(anatomy, tapered=False)
    return np.array(shapes.y0), np.array(shapes.y1), 0.5 * (np.array(shapes.radius_x) + np.array(shapes.radius_z))


def contact_candidates(vertices: np.ndarray, faces: np.ndarray, spacing: float = CONTACT_SPACING) -> np.ndarray:
    """The object's points tested for contact: (P, 3) object frame, metres.

    The vertices, plus ``trimesh.sample.sample_surface`` points (one per
    spacing^2 of area, seed 0) when the mesh's mean edge is longer than ``spacing``.
    """
    import trimesh

    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise InvalidInputError(f"object mesh vertices must be a non-empty (V, 3) array, not shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InvalidInputError(f"object mesh faces must be a non-empty (T, 3) array, not shape {f.shape}")
    key = (v.tobytes(), f.tobytes(), float(spacing))
    if key in _CANDIDATES:
        return _CANDIDATES[key]
    mesh = trimesh.Trimesh(v, f, process=False)
    if len(mesh.edges_unique) and float(np.mean(mesh.edges_unique_length)) <= spacing:
        points = v.copy()
    else:
        count = int(np.ceil(mesh.area / spacing ** 2))
        samples, _ = trimesh.sample.sample_surface(mesh, count, seed=0)
        points = np.concatenate([v, np.asarray(samples, dtype=float)])
    points.setflags(write=False)
    if len(_CANDIDATES) >= 8:
        _CANDIDATES.clear()
    _CANDIDATES[key] = points
    return points


def segment_contacts(anatomy: Anatomy, segment_poses: np.ndarray, points: np.ndarray,
                     threshold: float = CONTACT_THRESHOLD):
    """Contacts of every segment with ``points`` in every frame.

    segment_poses : (F, 16, 4, 4) segment -> object, metres
    points : (P, 3) object frame, metres
    Returns a list of 16 lists (one per segment) of (frame, point indices (k,) int)
    pairs for the frames with contacts (the palm's list is empty), and
    ``local``: the same structure's points in the segment's frame (k, 3).
    """
    poses = _poses(segment_poses, "segment poses", 2)
    pts = np.asarray(points, dtype=float)
    y0, y1, radius = _capsules(anatomy)
    tree = cKDTree(pts)
    out = [[] for _ in range(N_SEGMENTS)]
    local_out = [[] for _ in range(N_SEGMENTS)]
    if len(pts) == 0:
        return out, local_out
    segs = np.arange(1, N_SEGMENTS)
    # a ball around each capsule's centre that holds every candidate
    mid = 0.5 * (y0 + y1)
    centres = poses[:, 1:, :3, 3] + poses[:, 1:, :3, 1] * mid[1:, None]   # (F, 15, 3)
    reach = 0.5 * (y1 - y0)[segs] + radius[segs] + threshold
    if len(poses) == 0:
        return out, local_out
    # frames repeating an earlier one (a held ground-truth pose, to 10 micrometres) reuse its result
    keys = np.round(poses[:, :, :3, :] * 1e5).astype(np.int64).reshape(len(poses), -1)
    _, first, which = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    which = np.asarray(which).reshape(-1)
    balls = tree.query_ball_point(centres[first], np.broadcast_to(reach, (len(first), len(segs))))
    done: dict = {}
    for fi in range(len(poses)):
        u = int(which[fi])
        if u in done:
            for s, idx, local in done[u]:
                out[s].append((fi, idx))
                local_out[s].append(local)
            continue
        done[u] = found = []
        lists = balls[u]
        for j, s in enumerate(segs):
            idx = np.asarray(lists[j], dtype=np.int64)
            if len(idx) == 0:
                continue
            T = poses[fi, s]
            local = (pts[idx] - T[:3, 3]) @ T[:3, :3]
            y = np.clip(local[:, 1], y0[s], y1[s])
            d = np.sqrt(local[:, 0] ** 2 + (local[:, 1] - y) ** 2 + local[:, 2] ** 2) - radius[s]
            keep = d <= threshold
            if np.any(keep):
                out[s].append((fi, idx[keep]))
                local_out[s].append(local[keep])
                found.append((s, idx[keep], local[keep]))
    return out, local_out


# =====================================================================================
# training sequences
# =====================================================================================
@dataclass
class TrainingSequence:
    """One observed manipulation, in the object's frame.

    name : the sequence's name (file stem or scenario description)
    anatomy : the hand that was observed
    segments : (F, 16, 4, 4) float, segment -> object, metres (only the selected, firmly held frames)
    frames : (F,) int, the source frame index of each
    contacts : tuple of 16 arrays (n_s, 3), object frame, metres: object points within the
        contact threshold of the segment's surface, pooled over the frames (palm: empty)
    contact_anchor : (16, 3) metres, segment frame: the mean observed contact point of each
        segment in its own frame (NaN rows where it never touched)
    mesh_vertices : (V, 3), mesh_faces : (T, 3) the object's mesh (object frame), or None
    """

    name: str
    anatomy: Anatomy
    segments: np.ndarray
    frames: np.ndarray
    contacts: tuple
    contact_anchor: np.ndarray | None = None
    mesh_vertices: np.ndarray | None = None
    mesh_faces: np.ndarray | None = None
    contact_threshold: float = CONTACT_THRESHOLD

    def __post_init__(self):
        self.segments = _poses(self.segments, f"sequence {self.name!r}: segment poses", 2)
        if self.segments.shape[1:] != (N_SEGMENTS, 4, 4):
            raise InvalidInputError(f"sequence {self.name!r}: segments must be (F, 16, 4, 4), "
                                    f"not {self.segments.shape}")
        self.frames = np.asarray(self.frames, dtype=np.int64).reshape(-1)
        if len(self.frames) != len(self.segments):
            raise InvalidInputError(f"sequence {self.name!r}: {len(self.frames)} frame indices for "
                                    f"{len(self.segments)} frames of segment poses")
        if len(self.contacts) != N_SEGMENTS:
            raise InvalidInputError(f"sequence {self.name!r}: contacts must hold 16 arrays, one per segment")
        self.contacts = tuple(np.asarray(c, dtype=float).reshape(-1, 3) for c in self.contacts)
        if self.contact_anchor is None:
            self.contact_anchor = np.full((N_SEGMENTS, 3), np.nan)


def _make_sequence(name, anatomy, cam, obj_pose, fps, vertices, faces, frames, threshold) -> TrainingSequence:
    """The training sequence of (F, 16, 4, 4) camera-frame segment poses ``cam`` and (F, 4, 4)
    object poses: object coordinates, the frame selection (firm_grasp_frames when ``frames``
    is None), the contacts of the selected frames."""
    if not (np.isfinite(threshold) and threshold > 0):
        raise InvalidInputError(f"contact_threshold must be a positive number of metres, not {threshold!r}")
    seg_obj = invert_transform(obj_pose)[:, None] @ cam
    points = contact_candidates(vertices, faces)
    if frames is None:
        # contact only narrows the velocity criterion's runs: test contacts on those frames alone
        loose = np.flatnonzero(firm_grasp_frames(cam, obj_pose, fps))
        lists, local = segment_contacts(anatomy, seg_obj[loose], points, threshold)
        touched = np.zeros(len(cam), bool)
        for s in range(1, N_SEGMENTS):
            for fi, _ in lists[s]:
                touched[loose[fi]] = True
        mask = firm_grasp_frames(cam, obj_pose, fps, in_contact=touched)
        if not mask.any():
            raise InvalidInputError(
                f"sequence {name!r}: no firmly held frame found (the hand never moves with the object "
                f"while touching it); give the frame range by hand (frames=(A, B), --frames A:B)")
        idx = np.flatnonzero(mask)
        keep = [[(fi, i) for fi, i in lists[s] if mask[loose[fi]]] for s in range(N_SEGMENTS)]
        keep_local = [[p for (fi, _), p in zip(lists[s], local[s]) if mask[loose[fi]]]
                      for s in range(N_SEGMENTS)]
    else:
        idx = _frame_selection(frames, len(cam), f"sequence {name!r}")
        keep, keep_local = segment_contacts(anatomy, seg_obj[idx], points, threshold)
    contacts, anchor = [], np.full((N_SEGMENTS, 3), np.nan)
    for s in range(N_SEGMENTS):
        if keep[s]:
            contacts.append(points[np.unique(np.concatenate([i for _, i in keep[s]]))])
            anchor[s] = np.concatenate(keep_local[s]).mean(axis=0)
        else:
            contacts.append(_EMPTY3)
    return TrainingSequence(name, anatomy, seg_obj[idx], idx, tuple(contacts), anchor,
                            np.asarray(vertices, float), np.asarray(faces, np.int64), float(threshold))


def _frame_selection(frames, count: int, what: str) -> np.ndarray:
    """A manual selection: (start, stop) pair, slice, or index/bool array -> sorted indices."""
    if isinstance(frames, slice):
        idx = np.arange(count)[frames]
    elif isinstance(frames, tuple) and len(frames) == 2 and all(
            v is None or isinstance(v, (int, np.integer)) for v in frames):
        idx = np.arange(count)[slice(frames[0], frames[1])]
    else:
        a = np.asarray(frames)
        if a.dtype == bool:
            if a.shape != (count,):
                raise InvalidInputError(f"{what}: a frame mask needs {count} values, not {a.shape}")
            idx = np.flatnonzero(a)
        else:
            idx = a.astype(np.int64).reshape(-1)
            if len(idx) and (idx.min() < 0 or idx.max() >= count):
                raise InvalidInputError(f"{what}: frames must lie in 0..{count - 1}, "
                                        f"not {idx.min()}..{idx.max()}")
            idx = np.unique(idx)
    if len(idx) == 0:
        raise InvalidInputError(f"{what}: the frame selection {frames!r} holds no frame "
                                f"(the sequence has {count} frames)")
    return idx


def sequence_from_scenario(scenario, frames=None, contact_threshold: float = CONTACT_THRESHOLD,
                           name: str | None = None) -> TrainingSequence:
    """A training sequence from a ``core.scenarios`` ground truth (no rendering).

    frames : None (firm_grasp_frames selects), a (start, stop) pair (stop exclusive), a
        slice, a (F,) bool mask or frame indices
    contact_threshold : metres
    """
    from .kinematics import forward_kinematics

    if scenario.object is None or scenario.object_pose is None:
        raise InvalidInputError(f"scenario {scenario.name!r} has no object; use an object scenario (cup)")
    cam = forward_kinematics(scenario.anatomy, scenario.hand)              # (F, 16, 4, 4) camera
    vertices, faces = scenario.object.mesh()[:2]
    name = name or f"{scenario.name}:{scenario.object.name}"
    return _make_sequence(name, scenario.anatomy, cam, np.asarray(scenario.object_pose, float), scenario.fps,
                          vertices, faces, frames, contact_threshold)


def recording_anatomy(recording, first_keypoints=None) -> Anatomy:
    """The hand of a recording: its "hand_anatomy.json" attachment, else fitted
    (core.fitting.fit_anatomy) to ``first_keypoints`` (21, 3), its first frame's keypoints."""
    from .fitting import fit_anatomy
    from .recording import ANATOMY_ATTACHMENT, HAND_KEYPOINTS

    data = recording.attachment(ANATOMY_ATTACHMENT)
    if data is not None:
        return Anatomy.from_json(data.decode("utf-8", "replace"),
                                 f"{recording.path} (attachment {ANATOMY_ATTACHMENT})")
    if first_keypoints is None:
        raise InvalidInputError(
            f"{recording.path}: no hand anatomy: the recording has neither a {ANATOMY_ATTACHMENT!r} "
            f"attachment nor {HAND_KEYPOINTS} to fit one to; track it with 'hoi track' (which stores both)")
    return fit_anatomy(first_keypoints, recording.hand_side, source=f"{recording.path} {HAND_KEYPOINTS}").anatomy


def _read_track(path: str, want_hand: bool, want_object: bool):
    """Per frame of a recording: timestamps (F,) int64, hand segments (F, 16, 4, 4) or None,
    object poses (F, 4, 4) or None, the first frame's keypoints or None (every frame must have
    what is asked for)."""
    from .recording import HAND_SEGMENTS, OBJECT_POSE, open_recording

    stamps, cam, obj, first_kp = [], [], [], None
    with open_recording(path) as rec:
        for frame in rec.iter_frames():
            for wanted, value, topic in ((want_hand, frame.hand_segments, HAND_SEGMENTS),
                                         (want_object, frame.object_pose, OBJECT_POSE)):
                if wanted and value is None:
                    raise InvalidInputError(f"{path}: frame {frame.index} has no {topic}; every frame needs it "
                                            "(track the whole recording, or cut it to the tracked frames)")
            stamps.append(frame.timestamp_ns)
            if want_hand:
                cam.append(frame.hand_segments)
            if want_object:
                obj.append(frame.object_pose)
            if first_kp is None and frame.hand_keypoints is not None:
                first_kp = frame.hand_keypoints
    return (np.asarray(stamps, np.int64), np.stack(cam) if want_hand else None,
            np.stack(obj) if want_object else None, first_kp)


def sequence_from_recording(path, mesh=None, frames=None, contact_threshold: float = CONTACT_THRESHOLD,
                            anatomy: Anatomy | None = None, object_path=None) -> TrainingSequence:
    """A training sequence from a recording with ``/hand/segments`` (``hoi track``) and
    ``/object/pose`` (ground truth, or ``hoi track-object``'s result given as ``object_path``).

    mesh : (vertices (V, 3), faces (T, 3)) object frame, metres; default the "object.ply"
        attachment of the recording (or of ``object_path``)
    frames : as in :func:`sequence_from_scenario`, indices of the recording's frames
    anatomy : the hand; default :func:`recording_anatomy`
    object_path : a recording with ``/object/pose`` (e.g. ``hoi track-object``'s output) whose
        frames pair with this one's by timestamp; needed when ``path`` has no ``/object/pose``
        (``hoi track`` writes only the hand)
    """
    from .recording import HAND_KEYPOINTS, HAND_SEGMENTS, OBJECT_POSE, open_recording

    path = str(path)
    if not Path(path).is_file():
        raise FileFormatError(f"{path}: recording not found")
    if object_path is not None and not Path(object_path).is_file():
        raise FileFormatError(f"{object_path}: object recording not found")
    with open_recording(path) as rec:
        if not rec.channels.get(HAND_SEGMENTS):
            raise InvalidInputError(f"{path}: the recording has no {HAND_SEGMENTS}; track the hand first: "
                                    f"'hoi track {Path(path).name} -o TRACK.mcap'")
        own_object = bool(rec.channels.get(OBJECT_POSE))
        if not own_object and object_path is None:
            raise InvalidInputError(
                f"{path}: the recording has no {OBJECT_POSE}; track the object with 'hoi track-object REC.mcap "
                f"-o OBJECT.mcap' and give it (--object OBJECT.mcap)")
        if mesh is None:
            mesh = rec.object_mesh()
        has_kp = bool(rec.channels.get(HAND_KEYPOINTS))
        fps = rec.fps
        stamps, cam, obj, first_kp = _read_track(path, True, own_object and object_path is None)
        if anatomy is None:
            anatomy = recording_anatomy(rec, first_kp if has_kp else None)
    if object_path is not None:
        object_path = str(object_path)
        with open_recording(object_path) as orec:
            if not orec.channels.get(OBJECT_POSE):
                raise InvalidInputError(f"{object_path}: the recording has no {OBJECT_POSE}; make it with "
                                        "'hoi track-object'")
            if mesh is None:
                mesh = orec.object_mesh()
        o_stamps, _, o_poses, _ = _read_track(object_path, False, True)
        common, ih, io = np.intersect1d(stamps, o_stamps, return_indices=True)
        if len(common) == 0:
            raise InvalidInputError(f"{path} and {object_path}: no frame with the same timestamp; were they "
                                    "tracked from the same capture?")
        if len(common) < len(stamps):
            raise InvalidInputError(f"{object_path}: has the object's pose for only {len(common)} of the "
                                    f"{len(stamps)} frames of {path}; track the object over the same frames")
        obj = o_poses[io[np.argsort(ih)]]
    if mesh is None:
        raise InvalidInputError(f"{path}: no object mesh: the recording has no 'object.ply' attachment; "
                                "give the mesh (--mesh MESH.ply)")
    vertices = np.asarray(mesh[0], float)
    faces = np.asarray(mesh[1], np.int64)
    if vertices.ndim != 2 or vertices.shape[-1] != 3 or len(vertices) == 0 or faces.ndim != 2 or len(faces) == 0:
        raise InvalidInputError(f"{path}: the object mesh is empty (no vertices or no triangles)")
    return _make_sequence(Path(path).stem, anatomy, cam, obj, fps, vertices, faces, frames, contact_threshold)


def sequence_from_poses(name: str, anatomy: Anatomy, segment_poses, object_poses, fps: float, mesh,
                        frames=None, contact_threshold: float = CONTACT_THRESHOLD) -> TrainingSequence:
    """A training sequence from per-frame poses in one fixed frame (e.g. a Blender scene's world).

    segment_poses : (F, 16, 4, 4) segment -> that frame, metres (a tracked hand)
    object_poses : (F, 4, 4) object -> that frame, rigid, metres (a tracked object)
    fps : frames per second (the velocity criterion of :func:`firm_grasp_frames`)
    mesh : (vertices (V, 3), faces (T, 3)) object frame, metres
    frames : as in :func:`sequence_from_scenario` (indices into the F frames); None: the firmly
        held frames
    """
    cam = _poses(segment_poses, f"sequence {name!r}: segment poses", 2)
    obj = _poses(object_poses, f"sequence {name!r}: object poses", 1)
    if cam.shape[1:] != (N_SEGMENTS, 4, 4) or len(obj) != len(cam):
        raise InvalidInputError(f"sequence {name!r}: segment poses (F, 16, 4, 4) and object poses (F, 4, 4) "
                                f"for the same frames, not {cam.shape} and {obj.shape}")
    if not (np.isfinite(fps) and fps > 0):
        raise InvalidInputError(f"sequence {name!r}: fps must be a positive number, not {fps!r}")
    vertices = np.asarray(mesh[0], float)
    faces = np.asarray(mesh[1], np.int64)
    if vertices.ndim != 2 or vertices.shape[-1] != 3 or len(vertices) == 0 or faces.ndim != 2 or len(faces) == 0:
        raise InvalidInputError(f"sequence {name!r}: the object mesh is empty (no vertices or no triangles)")
    return _make_sequence(name, _check_anatomy(anatomy), cam, obj, float(fps), vertices, faces, frames,
                          contact_threshold)


# =====================================================================================
# temporal segmentation (5.3, figure 5.8)
# =====================================================================================
def _axis_speeds(rotations: np.ndarray, fps: float) -> np.ndarray:
    """(F, ..., 3, 3) smoothed rotations -> (F, ...) turning speed of the Y axis (the segment's
    direction), rad/s; the twist about it, which the tracker hardly observes, is left out."""
    d = np.gradient(rotations[..., :, 1], axis=0) * fps
    return np.linalg.norm(d, axis=-1)


def _intervals(mask: np.ndarray):
    """Runs of True in a (F,) bool mask as (start, stop) pairs, stop exclusive."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(m))
    return list(zip(edges[0::2], edges[1::2]))


def firm_grasp_frames(hand_segments, object_pose, fps: float, in_contact=None,
                      smooth_s: float = SMOOTH_S, hand_speed: float = HAND_STILL_SPEED,
                      hand_turn: float = HAND_STILL_TURN, object_speed: float = OBJECT_MOVING_SPEED,
                      object_turn: float = OBJECT_MOVING_TURN, min_frames: int = MIN_FIRM_FRAMES) -> np.ndarray:
    """The frames in which the hand firmly holds the object (thesis 5.3, figure 5.8).

    hand_segments : (F, 16, 4, 4) segment -> camera, metres
    object_pose : (F, 4, 4) object -> camera, metres
    fps : frames per second
    in_contact : optional (F,) bool, some segment within the contact threshold of the object
    Returns (F,) bool.

    The hand's velocity relative to the object's (figure 5.8): every segment's
    pose in object coordinates is smoothed over time (Gaussian, sigma
    ``smooth_s`` = 0.15 s, against tracking noise), then differentiated; the
    hand is *with the object* where all segments but the two fastest (a
    tracker's outliers) move slower than ``hand_speed`` (0.03 m/s) and turn
    their direction (Y axis; the twist, which the tracker hardly observes, is
    left out) slower than ``hand_turn`` (0.6 rad/s) in object coordinates. The
    fingers count as well as the palm: fingers closing around a still palm are
    not yet a firm grasp. The object *moves* where its origin moves faster
    than ``object_speed`` (0.03 m/s) or its Y axis turns faster than
    ``object_turn`` (0.3 rad/s, camera frame, smoothed alike). The firm frames
    are the runs of "with the object" (and in contact, if given) that contain
    at least one frame where the object moves: a held interval is taken whole,
    with the still frames before the lift and after the put-down. Runs shorter
    than ``min_frames`` are dropped.

    The thresholds come from the cup sample (sample_scenes/recordings/cup.mcap):
    tracked by ``hoi track`` and ``hoi track-object``, the held hand's third
    fastest segment moves at 6-21 mm/s and turns at 0.2-0.5 rad/s in object
    coordinates (ground truth: 0), while closing and opening fingers turn at
    1-3 rad/s and the lifted cup moves at up to 0.14 m/s. Measured: ground truth
    and tracking both select frames 73-136 (the script holds 75-134); white
    noise of 4 mm and 4 degrees per segment and frame moves the ends by at most
    one frame.
    """
    cam = _poses(hand_segments, "hand segment poses", 2)
    obj = _poses(object_pose, "object poses", 1)
    if cam.shape[1:] != (N_SEGMENTS, 4, 4):
        raise InvalidInputError(f"hand segment poses must be (F, 16, 4, 4), not {cam.shape}")
    if len(obj) != len(cam):
        raise InvalidInputError(f"{len(cam)} frames of hand poses but {len(obj)} object poses")
    if not (np.isfinite(fps) and fps > 0):
        raise InvalidInputError(f"fps must be a positive number, not {fps!r}")
    n = len(cam)
    if n < 3:
        return np.zeros(n, bool)
    sigma = max(smooth_s * fps, 1e-6)
    rel = invert_transform(obj)[:, None] @ cam                         # (F, 16, 4, 4) object frame
    rel_s = gaussian_filter1d(rel, sigma, axis=0, mode="nearest")
    obj_s = gaussian_filter1d(obj, sigma, axis=0, mode="nearest")
    v_rel = np.linalg.norm(np.gradient(rel_s[:, :, :3, 3], axis=0), axis=-1) * fps        # (F, 16)
    w_rel = _axis_speeds(rel_s[:, :, :3, :3], fps)                                           # (F, 16)
    # the third fastest segment: every segment but two (tracking outliers) must be still
    third = min(2, N_SEGMENTS - 1)
    v_hand = np.sort(v_rel, axis=1)[:, -1 - third]
    w_hand = np.sort(w_rel, axis=1)[:, -1 - third]
    with_object = (v_hand < hand_speed) & (w_hand < hand_turn)
    if in_contact is not None:
        near = np.asarray(in_contact, bool).reshape(-1)
        if near.shape != (n,):
            raise InvalidInputError(f"in_contact needs {n} values, not {near.shape}")
        with_object &= near
    v_obj = np.linalg.norm(np.gradient(obj_s[:, :3, 3], axis=0), axis=-1) * fps
    w_obj = _axis_speeds(obj_s[:, :3, :3], fps)
    moving = (v_obj > object_speed) | (w_obj > object_turn)
    out = np.zeros(n, bool)
    for a, b in _intervals(with_object):
        if b - a >= min_frames and moving[a:b].any():
            out[a:b] = True
    return out


# =====================================================================================
# the prior
# =====================================================================================
@dataclass
class HandPrior:
    """Object-dependent hand pose prior (eq. 5.1, 5.2) with its contact points (eq. 5.7).

    samples : (M, 16, 4, 4) segment -> object, metres
    weights : (M,) float, sums to 1, every sequence the same total
    sequence_index : (M,) int; sequence_names : list[str]
    anatomies : list[Anatomy] (one per sequence, the hand each sample was observed with)
    anatomy : Anatomy | None (the one hand all samples are for after retargeted(); else None)
    contacts : tuple of 16 arrays (Nc_s, 3) object frame, metres
    contact_weights : tuple of 16 (Nc_s,) float, each sums to 1 (or is empty)
    contact_anchor : (16, 3) metres, segment frame (NaN rows where the segment never touched)
    mesh_vertices : (V, 3) metres; mesh_faces : (T, 3) int, the object mesh of the samples
    sigma : (16,) 6D kernel width per segment (metres, rotation scaled by rotation_scale)
    contact_sigma : (16,) metres (NaN where no contacts)
    rotation_scale : float, metres per radian in the 6D distance
    contact_presence : (16,) float in 0..1, the share of the sequences (by weight) in which the
        segment touched the object (None: 1 for every segment with contacts); see
        :meth:`contact_log_density`
    """

    samples: np.ndarray
    weights: np.ndarray
    sequence_index: np.ndarray
    sequence_names: list
    anatomies: list
    anatomy: Anatomy | None
    contacts: tuple
    contact_weights: tuple
    contact_anchor: np.ndarray
    mesh_vertices: np.ndarray
    mesh_faces: np.ndarray
    sigma: np.ndarray
    contact_sigma: np.ndarray
    rotation_scale: float = ROTATION_SCALE
    contact_presence: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        self.samples = _poses(self.samples, "prior samples", 2)
        if self.samples.shape[1:] != (N_SEGMENTS, 4, 4) or len(self.samples) == 0:
            raise InvalidInputError(f"prior samples must be (M, 16, 4, 4) with M >= 1, not {self.samples.shape}")
        m = len(self.samples)
        self.weights = np.asarray(self.weights, float).reshape(-1)
        self.sequence_index = np.asarray(self.sequence_index, np.int64).reshape(-1)
        if self.weights.shape != (m,) or self.sequence_index.shape != (m,):
            raise InvalidInputError(f"prior: weights and sequence_index need {m} values each")
        self.sequence_names = list(self.sequence_names)
        self.anatomies = list(self.anatomies)
        if len(self.anatomies) != len(self.sequence_names):
            raise InvalidInputError("prior: one anatomy per sequence name is needed")
        if self.sequence_index.min() < 0 or self.sequence_index.max() >= len(self.sequence_names):
            raise InvalidInputError("prior: sequence_index points past the sequence names")
        self.contacts = tuple(np.asarray(c, float).reshape(-1, 3) for c in self.contacts)
        self.contact_weights = tuple(np.asarray(w, float).reshape(-1) for w in self.contact_weights)
        if len(self.contacts) != N_SEGMENTS or len(self.contact_weights) != N_SEGMENTS:
            raise InvalidInputError("prior: contacts and contact_weights need 16 arrays each")
        self.contact_anchor = np.asarray(self.contact_anchor, float).reshape(N_SEGMENTS, 3)
        self.mesh_vertices = np.asarray(self.mesh_vertices, float).reshape(-1, 3)
        self.mesh_faces = np.asarray(self.mesh_faces, np.int64).reshape(-1, 3)
        self.sigma = np.asarray(self.sigma, float).reshape(N_SEGMENTS)
        self.contact_sigma = np.asarray(self.contact_sigma, float).reshape(N_SEGMENTS)
        self.rotation_scale = float(self.rotation_scale)
        if self.contact_presence is None:
            self.contact_presence = np.array([1.0 if len(c) else 0.0 for c in self.contacts])
        self.contact_presence = np.asarray(self.contact_presence, float).reshape(N_SEGMENTS)
        if not np.all((self.contact_presence >= 0) & (self.contact_presence <= 1)):
            raise InvalidInputError("prior: contact_presence must lie in 0..1")

    # -- densities --------------------------------------------------------------
    def _segment(self, segment) -> int:
        if isinstance(segment, str):
            if segment not in SEGMENT_NAMES:
                raise InvalidInputError(f"unknown segment {segment!r}; choose one of {', '.join(SEGMENT_NAMES)}")
            return SEGMENT_NAMES.index(segment)
        s = int(segment)
        if not 0 <= s < N_SEGMENTS:
            raise InvalidInputError(f"segment index must lie in 0..15, not {segment!r}")
        return s

    def _embedding(self, s: int):
        key = ("embed", s)
        if key not in self._cache:
            e = _embed(self.samples[:, s], self.rotation_scale)
            self._cache[key] = (e, np.einsum("ij,ij->i", e, e), np.log(np.maximum(self.weights, 1e-300)))
        return self._cache[key]

    def log_density(self, segment, poses) -> np.ndarray:
        """log p_prior(x_s) of eq. 5.2 for N poses of one segment.

        segment : index (0..15) or name; poses : (N, 4, 4) segment -> object, metres
        Returns (N,) float (natural log; -inf never, very far poses get large negative values).
        """
        s = self._segment(segment)
        q = _poses(poses, "query poses", 1)
        e, e2, logw = self._embedding(s)
        sigma = self.sigma[s]
        eq = _embed(q, self.rotation_scale)
        q2 = np.einsum("ij,ij->i", eq, eq)
        out = np.empty(len(q))
        chunk = max(1, 4_000_000 // max(len(e), 1))
        for a in range(0, len(q), chunk):
            d2 = q2[a:a + chunk, None] + e2[None, :] - 2.0 * eq[a:a + chunk] @ e.T
            np.maximum(d2, 0.0, out=d2)
            out[a:a + chunk] = logsumexp(logw[None, :] - d2 / (2.0 * sigma ** 2), axis=1)
        return out - 3.0 * np.log(2.0 * np.pi * sigma ** 2)

    def sample_log_densities(self) -> np.ndarray:
        """(M, 16) log p_prior of every sample under its own segment's density (eq. 5.2): how
        typical each observed pose is of the prior, what thesis figure 5.12 colours its samples by
        (red low, green high; ``hoi_addon.prior_view``). A sample's own kernel is part of its sum,
        as in the figure's "probability with respect to the density defined by the prior itself"."""
        return np.stack([self.log_density(s, self.samples[:, s]) for s in range(N_SEGMENTS)], axis=1)

    def contact_log_density(self, segment, points) -> np.ndarray:
        """log of eq. 5.7's kernel sum over segment ``segment``'s contact points.

        points : (N, 3) object frame, metres. Returns (N,) float; -inf for a segment without contacts.

        Where only some of the training sequences saw the segment touch the object (its
        ``contact_presence`` pi < 1), the density is the mixture pi * kernel sum + (1 - pi) * u,
        u uniform over the object's bounding box grown by CONTACT_FREE_MARGIN: every sequence
        counts equally (5.5), also the ones in which this segment touched nothing. The thesis
        pools the observed contact points, which lets six two-finger demonstrations outvote
        the one that keeps the middle finger out of a tiny handle whatever it costs (figure 5.17).
        """
        s = self._segment(segment)
        p = np.asarray(points, float)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise InvalidInputError(f"contact query points must be a finite (N, 3) array, not shape {p.shape}")
        c, w = self.contacts[s], self.contact_weights[s]
        if len(c) == 0:
            return np.full(len(p), -np.inf)
        sc = self.contact_sigma[s]
        key = ("contact", s)
        if key not in self._cache:
            self._cache[key] = (np.einsum("ij,ij->i", c, c), np.log(np.maximum(w, 1e-300)))
        c2, logw = self._cache[key]
        out = np.empty(len(p))
        chunk = max(1, 4_000_000 // len(c))
        p2 = np.einsum("ij,ij->i", p, p)
        for a in range(0, len(p), chunk):
            d2 = np.maximum(p2[a:a + chunk, None] + c2[None, :] - 2.0 * p[a:a + chunk] @ c.T, 0.0)
            out[a:a + chunk] = logsumexp(logw[None, :] - d2 / (2.0 * sc ** 2), axis=1)
        out -= 1.5 * np.log(2.0 * np.pi * sc ** 2)
        presence = float(self.contact_presence[s])
        if presence < 1.0:
            out = np.logaddexp(np.log(max(presence, 1e-300)) + out,
                               np.log1p(-presence) - np.log(self._free_volume()))
        return out

    def _free_volume(self) -> float:
        """m^3: the volume of the uniform "touched nothing" part of the contact density."""
        if len(self.mesh_vertices) == 0:
            return 1.0
        extent = np.ptp(self.mesh_vertices, axis=0) + 2.0 * CONTACT_FREE_MARGIN
        return float(np.prod(extent))

    # -- info -----------------------------------------------------------------------
    @property
    def sample_lengths(self) -> np.ndarray:
        """(M, 16) metres: each sample's segment lengths (its own hand's, or ``anatomy``'s)."""
        if self.anatomy is not None:
            return np.broadcast_to(self.anatomy.segment_lengths, (len(self.samples), N_SEGMENTS)).copy()
        per_seq = np.stack([a.segment_lengths for a in self.anatomies])
        return per_seq[self.sequence_index]

    def samples_per_sequence(self) -> np.ndarray:
        """(K,) int number of samples of every sequence."""
        return np.bincount(self.sequence_index, minlength=len(self.sequence_names))

    def _replace(self, **changes) -> "HandPrior":
        fields = {k: getattr(self, k) for k in (
            "samples", "weights", "sequence_index", "sequence_names", "anatomies", "anatomy", "contacts",
            "contact_weights", "contact_anchor", "mesh_vertices", "mesh_faces", "sigma", "contact_sigma",
            "rotation_scale", "contact_presence")}
        fields.update(changes)
        return HandPrior(**fields)

    def widened(self, min_sigma: float) -> "HandPrior":
        """This prior with every 6D kernel at least ``min_sigma`` metres wide (the others as
        they are); the tracker's ``HandTrackSettings.prior_min_sigma``."""
        if not (np.isfinite(min_sigma) and min_sigma > 0):
            raise InvalidInputError(f"a prior's kernel width must be a positive number of metres, not {min_sigma!r}")
        return self._replace(sigma=np.maximum(self.sigma, float(min_sigma)))

    # -- transfer ---------------------------------------------------------------------
    def retargeted(self, anatomy: Anatomy) -> "HandPrior":
        """The prior for another hand (thesis 5.4.1): every sample's hand through
        inverse kinematics (its own anatomy), ``core.retarget.retarget_pose`` (fingertips
        kept) and forward kinematics of ``anatomy``. Samples already of ``anatomy`` stay
        as they are. sigma and the contacts are kept, the contact anchors scaled (see the
        module docstring)."""
        from .kinematics import forward_kinematics, inverse_kinematics
        from .retarget import retarget_pose

        target = _check_anatomy(anatomy)
        samples = self.samples.copy()
        current = [self.anatomy] * len(self.anatomies) if self.anatomy is not None else list(self.anatomies)
        for k, source in enumerate(current):
            rows = np.flatnonzero(self.sequence_index == k)
            if len(rows) == 0 or _same_anatomy(source, target):
                continue
            pose = inverse_kinematics(source, self.samples[rows])
            samples[rows] = forward_kinematics(target, retarget_pose(pose, source, target))
        # contact anchors: the weighted mean source hand -> the target hand
        w_seq = np.bincount(self.sequence_index, self.weights, minlength=len(current))
        src_len = np.einsum("k,ks->s", w_seq, np.stack([a.segment_lengths for a in current]))
        src_rad = np.einsum("k,ks->s", w_seq, np.stack([_capsules(a)[2] for a in current]))
        tgt_len, tgt_rad = target.segment_lengths, _capsules(target)[2]
        anchor = self.contact_anchor.copy()
        scale_r = np.where(src_rad > 0, tgt_rad / np.where(src_rad > 0, src_rad, 1.0), 1.0)
        anchor[:, 0] *= scale_r
        anchor[:, 2] *= scale_r
        y = anchor[:, 1]
        distal = np.zeros(N_SEGMENTS, bool)
        distal[_DISTAL] = True
        anchor[:, 1] = np.where(distal, y - src_len + tgt_len, y * tgt_len / src_len)
        anchor[0] = self.contact_anchor[0]
        return self._replace(samples=samples, anatomy=target, contact_anchor=anchor)

    def warped(self, warp) -> "HandPrior":
        """The prior on another object (thesis 5.4.2): samples through
        ``warp.warp_poses`` (three points per pose, the segment's length given),
        contacts through ``warp.warp_points``, the mesh := the warp's target mesh."""
        m = len(self.samples)
        flat = self.samples.reshape(m * N_SEGMENTS, 4, 4)
        lengths = self.sample_lengths.reshape(m * N_SEGMENTS)
        poses = np.asarray(warp.warp_poses(flat, lengths), float)
        if poses.shape != flat.shape:
            raise InvalidInputError(f"warp_poses returned shape {poses.shape}, expected {flat.shape}")
        contacts = tuple(np.asarray(warp.warp_points(c), float).reshape(-1, 3) if len(c) else _EMPTY3
                         for c in self.contacts)
        return self._replace(samples=poses.reshape(self.samples.shape), contacts=contacts,
                             mesh_vertices=np.asarray(warp.target_vertices, float),
                             mesh_faces=np.asarray(warp.target_faces, np.int64))

    # -- files --------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the prior as a versioned .npz, atomically (temporary file, then os.replace)."""
        path = Path(path)
        counts = np.array([len(c) for c in self.contacts], np.int64)
        arrays = {
            "format": np.array(PRIOR_FORMAT), "format_version": np.array(PRIOR_VERSION),
            "samples": self.samples, "weights": self.weights, "sequence_index": self.sequence_index,
            "sequence_names": np.array(json.dumps(self.sequence_names)),
            "anatomies": np.array(json.dumps([a.to_dict() for a in self.anatomies])),
            "anatomy": np.array("" if self.anatomy is None else self.anatomy.to_json()),
            "contact_counts": counts,
            "contacts": np.concatenate([_EMPTY3, *self.contacts]),
            "contact_weights": np.concatenate([np.zeros(0), *self.contact_weights]),
            "contact_anchor": self.contact_anchor, "mesh_vertices": self.mesh_vertices,
            "mesh_faces": self.mesh_faces, "sigma": self.sigma, "contact_sigma": self.contact_sigma,
            "rotation_scale": np.array(self.rotation_scale), "contact_presence": self.contact_presence,
        }
        write_atomic(path, lambda fh: np.savez(fh, **arrays))

    @classmethod
    def load(cls, path) -> "HandPrior":
        """Read a prior written by :meth:`save`; another format or version -> FileFormatError."""
        path = Path(path)
        data, files = open_versioned_npz(path, PRIOR_FORMAT, PRIOR_VERSION, "prior file not found",
                                         "not a prior file (a .npz written by 'hoi prior build')",
                                         "rebuild it with 'hoi prior build'")
        with data:
            try:
                counts = data["contact_counts"]
                cuts = np.cumsum(counts)[:-1]
                anatomy_json = str(data["anatomy"])
                prior = cls(
                    samples=data["samples"], weights=data["weights"], sequence_index=data["sequence_index"],
                    sequence_names=json.loads(str(data["sequence_names"])),
                    anatomies=[Anatomy.from_dict(d, f"{path} (anatomy of sequence {i})")
                               for i, d in enumerate(json.loads(str(data["anatomies"])))],
                    anatomy=Anatomy.from_json(anatomy_json, f"{path} (anatomy)") if anatomy_json else None,
                    contacts=tuple(np.split(data["contacts"], cuts)),
                    contact_weights=tuple(np.split(data["contact_weights"], cuts)),
                    contact_anchor=data["contact_anchor"], mesh_vertices=data["mesh_vertices"],
                    mesh_faces=data["mesh_faces"], sigma=data["sigma"], contact_sigma=data["contact_sigma"],
                    rotation_scale=float(data["rotation_scale"]),
                    contact_presence=data["contact_presence"] if "contact_presence" in files else None)
            except (KeyError, ValueError, TypeError) as exc:
                raise FileFormatError(f"{path}: corrupt prior file ({exc}); rebuild it with 'hoi prior build'") \
                    from None
        return prior


def build_prior(sequences, sigma_factor: float = SIGMA_FACTOR, rotation_scale: float = ROTATION_SCALE,
                min_sigma: float = MIN_SIGMA, max_sigma: float = MAX_SIGMA,
                contact_sigma_factor: float = CONTACT_SIGMA_FACTOR, mesh=None) -> HandPrior:
    """Pool training sequences into a HandPrior (eq. 5.2 with equal sequence weights).

    sequences : list[TrainingSequence], all on the same object mesh (checked unless
        ``mesh=(vertices, faces)`` is given, which then is the prior's mesh)
    sigma_factor : factor on the maximum nearest-neighbour distance (thesis: 10)
    rotation_scale : metres per radian in the 6D distance
    min_sigma, max_sigma : metres, the kernel width's bounds (see the module docstring)
    contact_sigma_factor : factor on the contacts' maximum nearest-neighbour distance
    """
    sequences = list(sequences)
    if not sequences:
        raise InvalidInputError("build_prior needs at least one training sequence")
    if max_sigma < min_sigma:
        raise InvalidInputError(f"max_sigma ({max_sigma} m) is below min_sigma ({min_sigma} m)")
    for name, value in (("sigma_factor", sigma_factor), ("rotation_scale", rotation_scale),
                        ("min_sigma", min_sigma), ("max_sigma", max_sigma),
                        ("contact_sigma_factor", contact_sigma_factor)):
        if not (np.isfinite(value) and value > 0):
            raise InvalidInputError(f"{name} must be a positive number, not {value!r}")
    for seq in sequences:
        if not isinstance(seq, TrainingSequence):
            raise InvalidInputError(f"build_prior takes TrainingSequence objects, not {type(seq).__name__}")
        if len(seq.segments) == 0:
            raise InvalidInputError(f"sequence {seq.name!r} has no frames")
        if seq.anatomy.side != sequences[0].anatomy.side:
            raise InvalidInputError(f"sequence {seq.name!r} is a {seq.anatomy.side} hand, "
                                    f"{sequences[0].name!r} a {sequences[0].anatomy.side} one; mirror one first")
    if mesh is None:
        first = sequences[0]
        for seq in sequences[1:]:
            a, b = first.mesh_vertices, seq.mesh_vertices
            if (a is None) != (b is None) or (a is not None and (a.shape != b.shape or not np.allclose(a, b, atol=1e-6))):
                raise InvalidInputError(
                    f"sequences {first.name!r} and {seq.name!r} were observed on different object meshes; a prior "
                    "is for one object: build one per object (or give mesh=(vertices, faces) if their "
                    "frames agree)")
    k = len(sequences)
    samples = np.concatenate([s.segments for s in sequences])
    index = np.concatenate([np.full(len(s.segments), i) for i, s in enumerate(sequences)])
    weights = np.concatenate([np.full(len(s.segments), 1.0 / (k * len(s.segments))) for s in sequences])
    sigma = np.empty(N_SEGMENTS)
    for s in range(N_SEGMENTS):
        sigma[s] = min(max(sigma_factor * _max_nn(_merged(_embed(samples[:, s], rotation_scale))),
                           min_sigma), max_sigma)
    contacts, cweights = [], []
    csigma = np.full(N_SEGMENTS, np.nan)
    anchor = np.full((N_SEGMENTS, 3), np.nan)
    for s in range(N_SEGMENTS):
        parts = [(i, q.contacts[s]) for i, q in enumerate(sequences) if len(q.contacts[s])]
        if not parts:
            contacts.append(_EMPTY3)
            cweights.append(np.zeros(0))
            continue
        pts = np.concatenate([p for _, p in parts])
        w = np.concatenate([np.full(len(p), 1.0 / len(p)) for _, p in parts])
        contacts.append(pts)
        cweights.append(w / w.sum())
        csigma[s] = max(contact_sigma_factor * _max_nn(pts), MIN_CONTACT_SIGMA)
        anchors = [(seq.contact_anchor[s], 1.0) for seq in sequences if np.all(np.isfinite(seq.contact_anchor[s]))]
        if anchors:
            anchor[s] = np.mean([a for a, _ in anchors], axis=0)
    if mesh is None:
        mesh = (sequences[0].mesh_vertices, sequences[0].mesh_faces)
    vertices = np.zeros((0, 3)) if mesh[0] is None else np.asarray(mesh[0], float)
    faces = np.zeros((0, 3), np.int64) if mesh[1] is None else np.asarray(mesh[1], np.int64)
    presence = np.array([sum(1 for q in sequences if len(q.contacts[s])) / k for s in range(N_SEGMENTS)])
    return HandPrior(samples, weights, index, [s.name for s in sequences], [s.anatomy for s in sequences],
                     None, tuple(contacts), tuple(cweights), anchor, vertices, faces, sigma, csigma,
                     rotation_scale, presence)


def iter_build_prior(paths, mesh=None, frames=None, contact_threshold: float = CONTACT_THRESHOLD,
                     object_paths=None, **options):
    """Job (design.md): build a prior from recordings, yielding ``(step, total, label)`` once
    per sequence (label: its name, firmly held frames, contact segments) and returning the
    HandPrior.

    paths : recordings with /hand/segments and /object/pose
    mesh : (vertices, faces) for all recordings, default each recording's "object.ply"
    frames : a manual (start, stop) for every recording, default firm_grasp_frames
    object_paths : None, or one recording with /object/pose per path (None entries allowed)
    options : build_prior's keywords (sigma_factor, ...)
    """
    paths = [str(p) for p in paths]
    if not paths:
        raise InvalidInputError("no recording given; name at least one tracked recording")
    objects = [None] * len(paths) if object_paths is None else list(object_paths)
    if len(objects) != len(paths):
        raise InvalidInputError(f"{len(objects)} object recordings for {len(paths)} hand recordings; "
                                "give one --object per recording, in the same order")
    sequences = []
    total = len(paths) + 1
    for i, (path, object_path) in enumerate(zip(paths, objects)):
        seq = sequence_from_recording(path, mesh=mesh, frames=frames, contact_threshold=contact_threshold,
                                      object_path=object_path)
        sequences.append(seq)
        touched = [SEGMENT_NAMES[s] for s in range(N_SEGMENTS) if len(seq.contacts[s])]
        yield i + 1, total, (f"{Path(path).name}: {len(seq.frames)} frames ({seq.frames.min()}-{seq.frames.max()}), "
                             f"contacts on {', '.join(touched) if touched else 'no segment'}")
    if mesh is None:
        first = sequences[0]
        for seq, path in zip(sequences[1:], paths[1:]):
            if (seq.mesh_vertices.shape != first.mesh_vertices.shape
                    or not np.allclose(seq.mesh_vertices, first.mesh_vertices, atol=1e-6)):
                raise InvalidInputError(f"{path}: its object mesh differs from {paths[0]}'s; a prior is for "
                                        "one object: give the mesh they share (--mesh MESH.ply)")
    prior = build_prior(sequences, **options)
    yield total, total, f"prior: {len(prior.samples)} samples from {len(sequences)} sequences"
    return prior


# =====================================================================================
# synthetic training data (core.scenarios ground truth)
# =====================================================================================
def training_sequences(cup: str, persons: list, seeds=None, handle_fingers=None, grip_variation: bool = True,
                       contact_threshold: float = CONTACT_THRESHOLD) -> list:
    """Training sequences of the cup scenario's ground truth (no rendering), one per person.

    cup : "cup_big" | "cup_medium" | "cup_tiny"
    persons : list of ints (indices into ``core.scenarios.persons(max + 1)``, 0 the default
        hand) or of Anatomy objects
    seeds : one seed per person (its grip variation), or one for all; default 0, 1, 2, ...
        (so seven sequences of one person, ``persons=[3] * 7``, differ)
    handle_fingers : None (the cup's default), 1 or 2 fingers through the handle
    grip_variation : vary the held grip per seed (``core.scenarios.cup_grip_variation``)
    Returns one TrainingSequence per person, frames selected by firm_grasp_frames, named
    ``"<cup>:person<i>:seed<s>"`` (``":1_finger"`` appended for handle_fingers=1).
    """
    from .scenarios import make_scenario, persons as make_persons

    people = list(persons)
    if not people:
        raise InvalidInputError("training_sequences needs at least one person")
    if all(isinstance(p, (int, np.integer)) for p in people):
        if min(people) < 0:
            raise InvalidInputError(f"training_sequences: person indices must be >= 0, not {min(people)}")
        pool = make_persons(int(max(people)) + 1)
        hands = [pool[int(p)] for p in people]
        labels = [f"person{int(p)}" for p in people]
    else:
        hands = [_check_anatomy(p, "person") for p in people]
        labels = [f"person{i}" for i in range(len(hands))]
    if seeds is None:
        seeds = list(range(len(hands)))
    elif np.isscalar(seeds):
        seeds = [int(seeds)] * len(hands)
    else:
        seeds = [int(v) for v in seeds]
    if len(seeds) != len(hands):
        raise InvalidInputError(f"training_sequences: {len(seeds)} seeds for {len(hands)} persons")
    options = {"cup": cup, "grip_variation": bool(grip_variation)}
    if handle_fingers is not None:
        options["handle_fingers"] = int(handle_fingers)
    suffix = f":{int(handle_fingers)}_finger" if handle_fingers is not None else ""
    out = []
    for hand, label, seed in zip(hands, labels, seeds):
        scenario = make_scenario("cup", anatomy=hand, seed=seed, **options)
        out.append(sequence_from_scenario(scenario, contact_threshold=contact_threshold,
                                          name=f"{cup}:{label}:seed{seed}{suffix}"))
    return out
