"""Authoring hand poses against an object's surface (for the scripted scenarios).

A small optimiser, used to author the key poses of ``core.scenarios``: given
contact wishes ("the index fingertip's pad on the handle, about here"), find
the palm pose and joint angles that

* put each contact point of the skinned synthetic hand on the object's
  surface (its signed distance 0) near its target,
* keep the skinned hand out of the object (penetration penalised),
* keep the fingers out of each other (their phalanges' axes apart),
* stay inside the soft joint ranges (``kinematics.limit_excess``, sigma 10
  degrees as in the soft-limit penalty) and near a given start pose.

It is ``scipy.optimize.least_squares`` (trust region reflective, finite
difference Jacobian) over the palm's 6 DoF and the real flexion/abduction
DoFs of the hand (twist held), on the residuals

    contact:     sdf(p_c) / 0.3 mm,  (p_c - target_c) / tolerance_c
    penetration: max(0, -sdf(v) + margin) / 0.5 mm  for skin vertices v near the object
    clearance:   max(0, 0.8 (r_a + r_b) - d_ab) / 0.5 mm  for phalanges a, b of two
                 neighbouring fingers, or of the thumb and a finger (axis distance d_ab)
    limits:      limit_excess / 10 degrees
    prior:       (angles - start) / 35 degrees, palm motion / (0.04 m, 30 degrees)

with the object's analytic signed distance (``ObjectModel.signed_distance``).
The vertices checked for penetration are chosen near the object and grown
over a few rounds. This is a tool for scripting ground truth, not the
thesis's grasp synthesis (that is ``core.grasp``, issue #5).

The palm term is a regulariser toward the start palm: the palm's motion in its
own frame, translation (3, metres) over its first scale and rotation vector (3,
radians, its norm the angle) over its second; ``palm_sigma`` replaces the loose
default so that a palm carried to a known place may give a little (a few mm and
degrees) to relieve the fingers instead of being held (``move_palm=False``).
core.scenarios uses (2 mm, 2 degrees) for the carried medium-cup grasps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .anatomy import Anatomy
from .errors import InvalidInputError
from .handmesh import HandMesh, hand_mesh, skin_vertices
from .handmetrics import CLEARANCE_PAIRS, clearance_shares
from .handmodel import JOINT_HAS_DOF, N_JOINTS, SEGMENT_NAMES, SOFT_LIMIT_SIGMA_DEG
from .kinematics import HandPose, forward_kinematics, limit_excess, pose_keypoints
from .transforms import invert_transform, make_transform, transform_points

CONTACT_SIGMA = 0.0003      # metres: the contact's distance to the surface
PENETRATION_SIGMA = 0.0005  # metres
PENETRATION_MARGIN = 0.0003  # keep skin this far outside
PRIOR_ANGLE_DEG = 35.0
#: two digits' phalanges keep their axes at least this share of their radii summed apart
#: (``core.handmetrics.clearance_shares``): 1 is two capsules touching; skin pressed against
#: skin gives a few millimetres (0.8 is about 3 mm on two 8 mm radii). Without it the scripted
#: grips put one finger inside another: the medium cup's index and middle 0.03 apart (coaxial),
#: the phone's 0.29-0.36
FINGER_CLEARANCE_SHARE = 0.8
PRIOR_PALM = (0.04, 30.0)   # metres, degrees

_MESH_CACHE: dict = {}


def cached_hand_mesh(anatomy: Anatomy) -> HandMesh:
    key = (anatomy.rest_keypoints.tobytes(), anatomy.thickness.tobytes(), anatomy.side)
    if key not in _MESH_CACHE:
        if len(_MESH_CACHE) > 16:
            _MESH_CACHE.clear()
        _MESH_CACHE[key] = hand_mesh(anatomy)
    return _MESH_CACHE[key]


def segment_index(name: str) -> int:
    if name not in SEGMENT_NAMES:
        raise InvalidInputError(f"unknown segment {name!r}; see shared/spec/hand-model.md")
    return SEGMENT_NAMES.index(name)


def surface_vertex(mesh: HandMesh, anatomy: Anatomy, segment: str, where: str = "pad") -> int:
    """Index of the skin vertex that stands for a contact on ``segment``.

    where : "pad" (the palmar side, +Z of the segment frame, at 65 % of its
    length; on the palm: its centre), "tip" (the distal end), "side_radial"
    / "side_ulnar" (+X / -X at mid length) or "back" (dorsal, -Z).
    """
    s = segment_index(segment)
    frames = anatomy.rest_frames
    local = transform_points(invert_transform(frames[s]), mesh.vertices)
    own = np.flatnonzero(mesh.weights[:, s] >= 0.5)
    if own.size == 0:
        raise InvalidInputError(f"segment {segment!r} has no skin vertices")
    length = anatomy.segment_lengths[s]
    q = local[own]
    if where == "tip":
        return int(own[np.argmax(q[:, 1])])
    y0 = (0.5 if s == 0 else 0.65) * length
    band = np.abs(q[:, 1] - y0) < max(0.15 * length, 0.003)
    if not np.any(band):
        band = np.ones(len(q), bool)
    direction = {"pad": 2, "back": 2, "side_radial": 0, "side_ulnar": 0}.get(where)
    if direction is None:
        raise InvalidInputError(f"unknown contact place {where!r}")
    sign = -1.0 if where in ("back", "side_ulnar") else 1.0
    if anatomy.side == "left" and where.startswith("side"):
        sign = -sign
    idx = np.flatnonzero(band)
    return int(own[idx[np.argmax(sign * q[idx, direction])]])


@dataclass
class Contact:
    """A wished contact: a place on a segment's skin, on the object's surface near ``target``.

    target : (3,) object-frame point or None (anywhere on the surface)
    tolerance : metres, how far from ``target`` the contact may slide
    on_surface : False to only pull the place toward ``target`` (e.g. a hover)
    """

    segment: str
    target: np.ndarray | None = None
    where: str = "pad"
    tolerance: float = 0.004
    on_surface: bool = True
    point: str = "skin"  # "skin" (a surface vertex) or "keypoint" (the segment's distal keypoint)


@dataclass
class GraspResult:
    pose: HandPose                # one pose, palm -> object frame
    contact_distance: dict        # segment -> |sdf| of its contact place, metres
    target_distance: dict         # segment -> distance to its target, metres
    penetration: float            # deepest skin vertex inside the object, metres (>= 0)
    limit_penalty: float
    cost: float
    info: dict = field(default_factory=dict)


def _free_mask(free: str | np.ndarray | None) -> np.ndarray:
    if free is None or (isinstance(free, str) and free == "all"):
        mask = JOINT_HAS_DOF.copy()
        mask[:, 2] = False        # no twist
        return mask
    return np.asarray(free, dtype=bool)


def capsule_points(anatomy: Anatomy, segment_poses: np.ndarray, per_segment: int = 6):
    """A coarse stand-in for the skin: points along every bone with their radii.

    Returns (points (N, 3), radii (N,), segment (N,)); the palm is a 4 x 3 grid
    of points in its plane (radius half its thickness) between wrist and MCPs.
    """
    pts, radii, seg = [], [], []
    kp_rest = anatomy.rest_keypoints
    lengths = anatomy.segment_lengths
    t = (np.arange(per_segment) + 0.5) / per_segment
    for s in range(1, len(SEGMENT_NAMES)):
        frame = segment_poses[s]
        r = 0.5 * anatomy.thickness[s]
        ys = t * lengths[s]
        if s in (3, 6, 9, 12, 15):        # fingertips: stop a radius short of the tip
            ys = t * max(lengths[s] - 0.9 * r, 0.3 * lengths[s])
        local = np.stack([np.zeros_like(ys), ys, np.zeros_like(ys)], 1)
        pts.append(local @ frame[:3, :3].T + frame[:3, 3])
        radii.append(np.full(len(ys), r))
        seg.append(np.full(len(ys), s))
    kp = kp_rest[[0, 5, 17]]
    grid = []
    for u in np.linspace(0.15, 0.85, 4):
        for v in np.linspace(0.2, 0.8, 3):
            a = kp[0] + u * (0.5 * (kp[1] + kp[2]) - kp[0])
            grid.append(a + (v - 0.5) * (kp[1] - kp[2]) * 0.9)
    skinning = segment_poses[0] @ invert_transform(anatomy.rest_frames[0])
    palm_pts = transform_points(skinning, np.array(grid))
    pts.append(palm_pts)
    radii.append(np.full(len(grid), 0.5 * anatomy.thickness[0]))
    seg.append(np.zeros(len(grid), int))
    return np.concatenate(pts), np.concatenate(radii), np.concatenate(seg)


def clearance_residuals(anatomy: Anatomy, segment_poses: np.ndarray) -> np.ndarray:
    """(P,) the clearance residuals of one pose's (16, 4, 4) segment poses: for every pair of
    ``core.handmetrics.CLEARANCE_PAIRS``, how far (metres) its axes are closer than
    FINGER_CLEARANCE_SHARE of the two radii summed, over PENETRATION_SIGMA; 0 where apart."""
    radii = 0.5 * (anatomy.thickness[CLEARANCE_PAIRS[:, 0]] + anatomy.thickness[CLEARANCE_PAIRS[:, 1]])
    shares = clearance_shares(anatomy, segment_poses)
    return np.maximum(0.0, FINGER_CLEARANCE_SHARE - shares) * radii / PENETRATION_SIGMA


def author_pose(anatomy: Anatomy, obj, contacts: list, palm0: np.ndarray, angles0: np.ndarray,
                articulation: dict | None = None, free_joints=None, move_palm: bool = True,
                parts=None, rounds: int = 3, max_nfev: int = 60, avoid: bool = True,
                prior_angles: np.ndarray | None = None, model: str = "skin",
                palm_sigma: tuple | None = None, keep_fingers_apart: bool = True) -> GraspResult:
    """Optimise a hand pose (palm in the object frame) for ``contacts`` on ``obj``.

    palm0 : (4, 4) start palm pose (object frame); angles0 : (15, 3) start angles
    free_joints : (15, 3) bool mask of the DoFs to optimise (default: every
        real flexion and abduction DoF)
    move_palm : optimise the palm's pose too
    parts : the object's parts the hand must not enter (default all)
    avoid : penalise penetration
    palm_sigma : (metres, degrees), the palm regulariser's scales (with ``move_palm``):
        the residuals translation / metres and rotation vector / degrees (in the palm's
        frame) pull the palm toward ``palm0``; default PRIOR_PALM (a loose 40 mm, 30
        degrees). A tight one (a few mm and degrees) lets the palm give a little to
        relieve the fingers while keeping it near a carried place.
    keep_fingers_apart : penalise phalanges of two digits closer than FINGER_CLEARANCE_SHARE
        of their radii summed (the clearance residual)
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    mesh = cached_hand_mesh(anatomy)
    mask = _free_mask(free_joints)
    angles0 = np.asarray(angles0, dtype=float)
    prior = angles0 if prior_angles is None else np.asarray(prior_angles, dtype=float)
    palm0 = np.asarray(palm0, dtype=float)
    n_ang = int(mask.sum())
    n_palm = 6 if move_palm else 0
    limits_sigma = np.radians(SOFT_LIMIT_SIGMA_DEG)
    palm_m, palm_deg = PRIOR_PALM if palm_sigma is None else (float(palm_sigma[0]), float(palm_sigma[1]))
    if not (palm_m > 0 and palm_deg > 0):
        raise InvalidInputError(f"palm_sigma must be two positive scales (metres, degrees), not {palm_sigma!r}")

    c_vertices = []
    for c in contacts:
        c_vertices.append(None if c.point == "keypoint" else surface_vertex(mesh, anatomy, c.segment, c.where))
    c_keypoints = [int(_distal_keypoint(segment_index(c.segment))) if c.point == "keypoint" else None
                   for c in contacts]

    def unpack(x):
        angles = angles0.copy()
        angles[mask] = x[n_palm:]
        if move_palm:
            delta = make_transform(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6])
            palm = palm0 @ delta
        else:
            palm = palm0
        return HandPose(palm, angles)

    def sdf(points):
        return obj.signed_distance(points, articulation, parts)

    all_vertices = mesh.vertices

    def skin(pose, idx):
        sub = HandMesh(all_vertices[idx], np.zeros((0, 3), int), mesh.weights[idx], mesh.side)
        return skin_vertices(sub, anatomy, forward_kinematics(anatomy, pose))

    contact_idx = np.array([v for v in c_vertices if v is not None], dtype=int)

    def prior_terms(pose, x, seg_poses):
        """Residuals shared by both stages: the fingers' clearance, soft limits, closeness to
        the start pose and palm."""
        terms = []
        if keep_fingers_apart:
            terms.append(clearance_residuals(anatomy, seg_poses))
        terms += [limit_excess(pose.angles, anatomy.side)[mask] / limits_sigma,
                  (pose.angles[mask] - prior[mask]) / np.radians(PRIOR_ANGLE_DEG)]
        if move_palm:
            terms += [x[:3] / np.radians(palm_deg), x[3:6] / palm_m]
        return terms

    def capsule_residuals(x):
        pose = unpack(x)
        seg_poses = forward_kinematics(anatomy, pose)
        res = []
        kp = None
        for c in contacts:
            s = segment_index(c.segment)
            if c.point == "keypoint":
                if kp is None:
                    kp = pose_keypoints(anatomy, pose)
                p = kp[_distal_keypoint(s)]
                gap = sdf(p[None])[0]
            else:
                frame = seg_poses[s]
                r = 0.5 * anatomy.thickness[s]
                if s == 0:
                    y = 0.5 * anatomy.segment_lengths[0]
                else:
                    y = (0.65 if c.where == "pad" else 0.5) * anatomy.segment_lengths[s]
                if c.where == "tip":
                    y = anatomy.segment_lengths[s] - r
                axis = frame[:3, :3] @ np.array([0.0, y, 0.0]) + frame[:3, 3]
                direction = {"pad": 2, "back": 2, "side_radial": 0, "side_ulnar": 0, "tip": 1}[c.where]
                sign = -1.0 if c.where in ("back", "side_ulnar") else 1.0
                p = axis + sign * r * frame[:3, direction]
                gap = sdf(axis[None])[0] - r
            if c.on_surface:
                res.append(np.array([gap]) / CONTACT_SIGMA)
            if c.target is not None:
                res.append((p - np.asarray(c.target)) / c.tolerance)
        if avoid:
            pts, radii, _ = capsule_points(anatomy, seg_poses)
            d = sdf(pts) - radii
            res.append(np.maximum(0.0, PENETRATION_MARGIN - d) / PENETRATION_SIGMA)
        res.extend(prior_terms(pose, x, seg_poses))
        return np.concatenate(res)

    def residuals(x, pen_idx):
        pose = unpack(x)
        res = []
        pts = skin(pose, np.concatenate([contact_idx, pen_idx]))
        cpts = pts[:len(contact_idx)]
        ppts = pts[len(contact_idx):]
        kp = pose_keypoints(anatomy, pose) if any(k is not None for k in c_keypoints) else None
        k = 0
        for c, vk in zip(contacts, c_keypoints):
            if vk is None:
                p = cpts[k]
                k += 1
            else:
                p = kp[vk]
            if c.on_surface:
                res.append(sdf(p[None])[0:1] / CONTACT_SIGMA)
            if c.target is not None:
                res.append((p - np.asarray(c.target)) / c.tolerance)
        if avoid and len(ppts):
            d = sdf(ppts)
            res.append(np.maximum(0.0, PENETRATION_MARGIN - d) / PENETRATION_SIGMA)
        res.extend(prior_terms(pose, x, forward_kinematics(anatomy, pose)))
        return np.concatenate(res)

    x = np.zeros(n_palm + n_ang)
    x[n_palm:] = angles0[mask]
    pen_idx = np.zeros(0, dtype=int)
    result = None
    if model in ("capsule", "both"):
        result = least_squares(capsule_residuals, x, method="trf", x_scale="jac",
                               max_nfev=max_nfev * 3, diff_step=1e-4)
        x = result.x
        if model == "capsule":
            rounds = 0
    for round_ in range(max(0, rounds)):
        if avoid:
            full = skin(unpack(x), np.arange(len(all_vertices)))
            d = sdf(full)
            if round_ == 0:   # a sparse cover of the skin near the object
                near = np.flatnonzero(d < 0.008)
                pen_idx = np.union1d(near[:: max(1, len(near) // 300)], np.flatnonzero(d < 0.001))
            else:             # then every vertex that is still inside
                inside = np.flatnonzero(d < PENETRATION_MARGIN)
                if inside.size == 0 and round_ > 0:
                    break
                pen_idx = np.union1d(pen_idx, inside)
        result = least_squares(residuals, x, args=(pen_idx,), method="trf", x_scale="jac",
                               max_nfev=max_nfev if round_ == 0 else max(5, max_nfev // 2),
                               diff_step=1e-4)
        x = result.x
    pose = unpack(x)
    return evaluate_pose(anatomy, obj, pose, contacts, articulation, parts,
                         cost=float(result.cost), nfev=int(result.nfev))


def _distal_keypoint(segment: int) -> int:
    from .handmodel import SEGMENT_KEYPOINTS

    return int(SEGMENT_KEYPOINTS[segment, 1])


def evaluate_pose(anatomy: Anatomy, obj, pose: HandPose, contacts: list, articulation=None,
                  parts=None, cost: float = float("nan"), nfev: int = 0) -> GraspResult:
    """Measure a pose: contact distances (|sdf| of each segment's skin, the least), target
    distances, the deepest penetration of the whole skinned hand, the limit penalty."""
    from .kinematics import limit_penalty

    mesh = cached_hand_mesh(anatomy)
    segments = forward_kinematics(anatomy, pose)
    verts = skin_vertices(mesh, anatomy, segments)
    d = obj.signed_distance(verts, articulation, parts)
    contact_distance, target_distance = {}, {}
    for c in contacts:
        s = segment_index(c.segment)
        own = mesh.weights[:, s] >= 0.5
        contact_distance[c.segment] = float(np.min(np.abs(d[own])))
        if c.target is not None:
            if c.point == "keypoint":
                p = pose_keypoints(anatomy, pose)[_distal_keypoint(s)]
            else:
                p = verts[surface_vertex(mesh, anatomy, c.segment, c.where)]
            target_distance[c.segment] = float(np.linalg.norm(p - np.asarray(c.target)))
    clearance = float(clearance_shares(anatomy, segments).min())
    return GraspResult(pose, contact_distance, target_distance, float(max(0.0, -d.min())),
                       float(limit_penalty(pose.angles, anatomy.side)), cost,
                       {"nfev": nfev, "finger_clearance": clearance})


def skinned_distance(anatomy: Anatomy, obj, pose: HandPose, articulation=None, parts=None) -> np.ndarray:
    """(V,) signed distance of every skinned hand vertex to the object (object-frame pose)."""
    mesh = cached_hand_mesh(anatomy)
    verts = skin_vertices(mesh, anatomy, forward_kinematics(anatomy, pose))
    return obj.signed_distance(verts, articulation, parts)


def rest_angles() -> np.ndarray:
    return np.zeros((N_JOINTS, 3))
