"""Intersection avoidance over a whole synthesized shot (ours; thesis 5.5's V4 carried to 6.3.3).

The thesis keeps the hand out of the object only where it synthesizes a grasp (the intersection
term V4 of equation 5.8 in the belief propagation of 5.5); between key poses its animation
(6.3.3) is interpolated or replayed from the demonstration and never checked, so whatever the
demonstration did (a thumb sunk into a keypad, a lid closing through a finger) and whatever the
interpolation adds is kept. Issue #6 asks for at most 2 mm of penetration over the whole shot.
This module removes it after synthesis, frame by frame, with the least change to the motion:

* **The hand's volume** is core.grasp.hand_volume (the swept spheres V4 uses) and the skin
  vertices outside them (``_volume``: the palm's flesh, the thumb's ball); a sphere of radius
  r whose centre has signed distance d to the object penetrates by max(0, r - d) (a skin point
  has r = 0).
* **The object** is a list of rigid :class:`Part` s, each a closed ObjectSurface in its own frame
  and its pose in the object's frame on every frame (an articulated object: the phone's lid
  moves with its hinge angle); the object's signed distance is the minimum over the parts (the
  union), its outward normal the normal of the nearest part.
* **Which frames**: those where some sphere penetrates by more than ``tolerance`` (0.3 mm), and
  those whose active contact wish's pad is more than ``wish_tolerance`` (1 mm) off its point (a
  contact key polished from its neighbour that did not reach: the contact term pulls it on; on
  phone_dial this saves the new grasp synthesis of core.synthesis's edit fallback, 0.3 s); the
  spheres are pushed ``margin`` 0.8 mm beyond the surface (the metric is measured on the skinned
  mesh, whose sampled vertices lie up to 5 mm apart, and its results vary by a few tenths of a
  millimetre between runs: see docs/animation.md).
* **All frames at once, Levenberg-Marquardt** over x = (palm translation (3), palm rotation
  vector about the palm's origin (3), the flexion and abduction angles of all 15 joints
  (JOINT_HAS_DOF)) per frame, from x = 0, minimising
  ``sum_k (w_pen (r_k - d_k))_+^2 + sum_wishes w_contact^2 |pad_s(x) - p|^2 + |W x|^2``
  plus the smoothness between consecutive solved frames (``w_smooth`` 30 times W, solved with
  the chain: a banded Cholesky), with w_pen 10 per mm, w_contact 30 per mm (an active contact
  wish keeps its segment's pad point, core.synthesis.pad_anchor, on the wish point), w_limit 1
  per degree beyond the soft joint ranges of hand-model.md widened by ``limit_margin_deg`` 20 (a
  guard, not the anatomy: a thumb pushed out of a keypad otherwise abducted its TM joint to -81
  degrees, where the flexion/abduction/twist decomposition flips; the demonstrated phone grip
  itself is up to 28 degrees outside), and the regularisation W: 1 per mm of palm translation, 1
  per degree of palm rotation, 1 per 20 degrees of joint angle (the scale of
  core.synthesis.polish_contacts). Each frame's step stays in a trust region (1 mm of palm
  translation and 2 degrees of rotation or joint angle, ``max_step`` / ``max_turn``, times a
  radius from 1/1000 to ``lm_radius`` 4): a step that leaves it is damped until it fits (the
  damping per frame, ``lm_fits`` 3 more solves at most, then cut short), so that it is the best
  step inside the region, not the Gauss-Newton step cut short (which moved along the weakly
  regularised joints only: its cut was 20 to 35 times on the phone, and 30 steps left the thumb
  in the keypad). Every step is measured: a chain of linked frames whose cost rose is put back
  and its region quartered; the region grows after good steps. Stops after ``iterations`` (8)
  or when no chain's cost is predicted to fall by more than ``stall`` (1/1000) of itself.
  The Jacobian of the penetration residual is the nearest surface normal times the sphere
  centre's derivative, the derivatives analytic (each joint DoF turns its segment's descendants
  about its world axis; the palm's rotation vector through SO(3)'s left Jacobian:
  ``_point_jacobian``, tested against central differences), one signed-distance and
  closest-point query per part per iteration for all frames at once.
* **Cost**: the volume's points are skinned by one sparse matrix product (``_skinning``:
  45 times faster than gathering the influences' poses), directly in each part's frame; only the
  points that start within ``reach`` (10 mm) of the surface are followed, and of those only the
  ones that may have come within their radius are queried again (:class:`_TrackedDistance`),
  with no ray-parity inside test where core.grasp's grid bound proves a point outside;
  the penetration before is measured once (its distances select the followed points) and after
  only where the hand moved. On phone_dial (275 frames, 99 solved, 2 parts): 0.25 s, was 1.9 s
  with 30 fixed-step iterations (and 0.07 to 0.03 s per contact key); a pad kept within 0.23 mm
  of its point; penetration 0.38 mm of the skinned mesh (was 0.41 mm on the same input).
* **No jumps**: a correction that starts or ends suddenly would be a step of a few degrees in
  the animation (issue #6 allows 5 at transition boundaries); around every run of corrected
  frames the correction is eased in and out over ``ramp`` frames (12, a cosine: a 30 degree
  correction then changes by at most 3.9 degrees a frame); a frame between two runs mixes their
  eased corrections linearly in time (:func:`_ease`; the larger one by magnitude, which this
  replaced, flipped sign between two runs and stepped the phone's thumb 8.8 degrees in a frame).
* **Soft ranges** (``w_range``, 0 by default, 1 per degree for core.synthesis's contact keys):
  a joint pushed beyond its soft range itself, or beyond the frame's own excess over it, pays
  w_range per degree, so that the solve clears the object with the other joints and the palm
  (phone_dial's keys without it: the thumb's IP straightened to -16..-28 degrees). Not on the
  shot: the replays' poses are out of range by themselves and need pushing further (with it on
  the shot, 1.6 mm of sphere penetration remained on the phone's opening replay).

Units: metres, radians in; millimetres and degrees in the report.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .anatomy import Anatomy
from .errors import InvalidInputError
from .grasp import hand_volume, signed_distance_lower_bound
from .handmodel import JOINT_HAS_DOF, N_JOINTS, N_SEGMENTS, SEGMENT_PARENT, joint_limits_deg
from .kinematics import HandPose, forward_kinematics


@dataclass(frozen=True)
class AvoidanceSettings:
    """Parameters of :func:`avoid_penetration` (module docstring): metres, frames."""

    tolerance: float = 0.0003
    iterations: int = 8
    ramp: int = 12
    w_pen: float = 10.0              # per mm of penetration
    w_contact: float = 30.0          # per mm of contact miss
    w_translation: float = 1.0       # per mm of palm translation
    w_rotation: float = 1.0          # per degree of palm rotation
    w_angle: float = 1.0 / 20.0      # per degree of joint angle
    w_limit: float = 1.0             # per degree outside the soft joint range widened by:
    limit_margin_deg: float = 20.0   # degrees (the sample phone grip's thumb is 28 beyond its range)
    w_range: float = 0.0             # per degree beyond the soft range itself (or the input's own excess)
    damping: float = 1e-3
    w_smooth: float = 30.0            # per unit of the regularisation, between consecutive frames
    reach: float = 0.010             # spheres farther than this from the surface are not queried, metres
    margin: float = 0.0008           # spheres are pushed this far beyond the surface, metres
    max_step: float = 0.001          # trust region per iteration: metres of palm translation
    max_turn: float = 0.035          # ... and radians of palm rotation or joint angle (2 degrees)
    converged: float = 1e-6          # stop when no parameter moves more than this, metres or radians
    lm_initial: float = 1.0          # Levenberg-Marquardt: initial damping, cost per trust region squared
    lm_fits: int = 3                 # ... at most this many more solves a step to fit its trust region
    lm_radius: float = 4.0           # ... the trust region grows up to this many max_step / max_turn
    stall: float = 1e-3              # stop when no chain's cost is predicted to fall by more than this share
    wish_tolerance: float = 0.001    # frames whose active wish's pad is farther off are solved too, metres

    def __post_init__(self):
        for name in ("tolerance", "reach", "w_smooth", "margin", "max_step", "max_turn", "w_limit", "limit_margin_deg", "w_range", "w_pen", "w_contact", "w_translation", "w_rotation", "w_angle", "damping", "converged", "lm_initial", "lm_radius", "stall"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise InvalidInputError(f"avoidance setting {name} must be a number >= 0, not {v!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise InvalidInputError(f"avoidance setting iterations must be an int >= 1, not {self.iterations!r}")
        if not (isinstance(self.lm_fits, int) and self.lm_fits >= 0):
            raise InvalidInputError(f"avoidance setting lm_fits must be an int >= 0, not {self.lm_fits!r}")
        if not (isinstance(self.wish_tolerance, (int, float)) and self.wish_tolerance >= 0):
            raise InvalidInputError(f"avoidance setting wish_tolerance must be a number >= 0 (inf: off), "
                                    f"not {self.wish_tolerance!r}")
        if not (isinstance(self.ramp, int) and self.ramp >= 0):
            raise InvalidInputError(f"avoidance setting ramp must be an int >= 0, not {self.ramp!r}")


@dataclass
class Part:
    """A rigid part of the object: its closed surface (core.graspmetrics.ObjectSurface, in the
    part's frame) and poses (F, 4, 4) part -> object per frame (None: the object's frame)."""

    surface: object
    poses: np.ndarray | None = None


#: the joint DoFs the avoidance may change: (joint, dof) with JOINT_HAS_DOF, flexion and abduction
_DOFS = [(j, d) for j in range(N_JOINTS) for d in (0, 1) if JOINT_HAS_DOF[j, d]]


_VOLUME_CACHE: dict = {}
#: skin vertices farther than this outside the swept spheres join the volume as points, metres
SKIN_EXCESS = 0.0005
#: ... thinned to one per cube of this edge, metres
SKIN_SPACING = 0.003
#: skin influences per point (core.handmesh keeps 4)
INFLUENCES = 4


def _volume(anatomy: Anatomy):
    """The hand's volume for the avoidance: influences (K, 4) segments, (K, 4, 3) local
    positions in them, (K, 4) weights, and radii (K,); a point is sum_i w_i T_{seg_i} local_i.

    The swept spheres of core.grasp.hand_volume, and the skinned mesh's vertices that lie outside
    them by more than SKIN_EXCESS in the rest pose (the palm's flesh reaches up to 6 mm beyond its
    plate of spheres, the thumb's metacarpal 4 mm; the fingers' under 1.2 mm), thinned to one per
    SKIN_SPACING cube (3 mm: at 5 mm a corner of the phone slipped 2.6 mm between them into the
    thumb's ball), as points of radius 0 skinned like the mesh (linear blend of their four
    largest weights: the palmar flesh of a flexed joint bulges out of the capsules, measured 4 mm
    at a middle finger's DIP), since the penetration metric of core.graspmetrics is measured on
    that mesh.
    """
    from .graspmetrics import _hand
    from .handmesh import skin_vertices

    key = (anatomy.side, anatomy.rest_keypoints.tobytes(), anatomy.thickness.tobytes())
    if key in _VOLUME_CACHE:
        return _VOLUME_CACHE[key]
    vol = hand_volume(anatomy)
    rest = forward_kinematics(anatomy, HandPose.rest())
    # spheres: one influence each (their segment, weight 1), padded to INFLUENCES
    seg = np.zeros((0, INFLUENCES), int)
    local = np.zeros((0, INFLUENCES, 3))
    weight = np.zeros((0, INFLUENCES))
    for s in range(N_SEGMENTS):
        k = len(vol[s][0])
        sg = np.zeros((k, INFLUENCES), int)
        sg[:, 0] = s
        lc = np.zeros((k, INFLUENCES, 3))
        lc[:, 0] = vol[s][0]
        w = np.zeros((k, INFLUENCES))
        w[:, 0] = 1.0
        seg, local, weight = np.concatenate([seg, sg]), np.concatenate([local, lc]), np.concatenate([weight, w])
    rad = np.concatenate([vol[s][1] for s in range(N_SEGMENTS)])
    # skin vertices outside the spheres, skinned as the mesh is (linear blend of their 4 segments)
    mesh, _ = _hand(anatomy)
    verts = skin_vertices(mesh, anatomy, rest)
    centres = np.concatenate([vol[s][0] @ rest[s, :3, :3].T + rest[s, :3, 3] for s in range(N_SEGMENTS)])
    from scipy.spatial import cKDTree

    near = cKDTree(centres).query(verts, k=8)[1]
    excess = (np.linalg.norm(verts[:, None] - centres[near], axis=2) - rad[near]).min(axis=1)
    out_idx = np.flatnonzero(excess > SKIN_EXCESS)
    _, keep = np.unique(np.floor(verts[out_idx] / SKIN_SPACING).astype(np.int64), axis=0, return_index=True)
    chosen = out_idx[np.sort(keep)]
    w_all = np.asarray(mesh.weights, float)[chosen]                      # (C, 16)
    top = np.argsort(w_all, axis=1)[:, ::-1][:, :INFLUENCES]
    w_top = np.take_along_axis(w_all, top, axis=1)
    w_top /= w_top.sum(axis=1, keepdims=True)
    v = verts[chosen]
    lc = np.einsum("cnji,cnj->cni", rest[top, :3, :3], v[:, None] - rest[top, :3, 3])   # rest-local per influence
    out = (np.concatenate([seg, top]), np.concatenate([local, lc]), np.concatenate([weight, w_top]),
           np.concatenate([rad, np.zeros(len(chosen))]))
    if len(_VOLUME_CACHE) >= 8:
        _VOLUME_CACHE.pop(next(iter(_VOLUME_CACHE)))
    _VOLUME_CACHE[key] = out
    return out


_SKIN_CACHE: dict = {}


def _skinning(volume):
    """The volume's linear blend skinning as one sparse matrix (3K, 16 * 12), CSR: row 3k + a is
    coordinate a of point k, column 12 s + 3 a + b the entry R[a, b] of segment s's rotation and
    12 s + 9 + a its translation t[a] (the layout of :func:`_pose_rows`). Cached per volume."""
    import scipy.sparse

    key = id(volume[0])
    hit = _SKIN_CACHE.get(key)
    if hit is not None and hit[0] is volume[0]:
        return hit[1]
    seg, local, weight, rad = volume
    rows, cols, vals = [], [], []
    for i in range(seg.shape[1]):
        k = np.flatnonzero(weight[:, i])
        s = seg[k, i]
        for a in range(3):
            for b in range(3):
                rows.append(3 * k + a), cols.append(12 * s + 3 * a + b), vals.append(weight[k, i] * local[k, i, b])
            rows.append(3 * k + a), cols.append(12 * s + 9 + a), vals.append(weight[k, i])
    out = scipy.sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                  shape=(3 * len(rad), 12 * N_SEGMENTS))
    if len(_SKIN_CACHE) >= 8:
        _SKIN_CACHE.pop(next(iter(_SKIN_CACHE)))
    _SKIN_CACHE[key] = (volume[0], out)
    return out


def _pose_rows(poses: np.ndarray) -> np.ndarray:
    """(..., 16, 4, 4) segment poses -> (B, 192): per segment its rotation's 9 entries (row-major)
    and its translation's 3, one row per pose of the leading axes."""
    lead = poses.shape[:-3]
    b = int(np.prod(lead)) if lead else 1
    p = poses.reshape(b, N_SEGMENTS, 4, 4)
    out = np.empty((b, N_SEGMENTS, 12))
    out[..., :9] = p[..., :3, :3].reshape(b, N_SEGMENTS, 9)
    out[..., 9:] = p[..., :3, 3]
    return out.reshape(b, 12 * N_SEGMENTS)


def _skinned(poses: np.ndarray, volume) -> np.ndarray:
    """The volume points (..., K, 3) skinned by segment poses (..., 16, 4, 4): one sparse
    matrix product (:func:`_skinning`; measured 45 times faster than gathering each point's four
    influence poses, 1.7 ms for 166 hand poses of 1573 points)."""
    k = len(volume[3])
    flat = _skinning(volume) @ _pose_rows(poses).T                     # (3K, B)
    return np.ascontiguousarray(flat.T).reshape(poses.shape[:-3] + (k, 3))


def _pair_skinning(volume, rows: np.ndarray, cols: np.ndarray, n: int):
    """The skinning of point cols[m] by pose rows[m] for M pairs as one sparse matrix (3M, 192 n):
    times _pose_rows(poses).ravel() of n poses it gives the (M, 3) points (M, 3) without skinning
    the points no pair asks for."""
    import scipy.sparse

    skin = _skinning(volume)
    pick = (3 * cols[:, None] + np.arange(3)[None]).ravel()             # (3M,) rows of the skinning
    sub = skin[pick]
    offset = np.repeat(np.repeat(rows, 3) * (12 * N_SEGMENTS), np.diff(sub.indptr))
    return scipy.sparse.csr_matrix((sub.data, sub.indices + offset, sub.indptr), shape=(len(pick), 12 * N_SEGMENTS * n))


def _in_parts(parts, frames: np.ndarray, poses: np.ndarray):
    """Per part, the segment poses (N, 16, 4, 4) (frame frames[i] for pose i) in the part's frame:
    None for a part in the object's frame."""
    out = []
    for part in parts:
        if part.poses is None:
            out.append(None)
            continue
        inv = np.linalg.inv(np.asarray(part.poses, float)[frames])        # (N, 4, 4) object -> part
        out.append(inv[:, None] @ poses)
    return out


def _apply(palm: np.ndarray, angles: np.ndarray, x: np.ndarray):
    """Poses with parameters x (..., 6 + D) applied: palm (..., 4, 4), angles (..., 15, 3)."""
    lead = x.shape[:-1]
    p = np.broadcast_to(palm, lead + (4, 4)).copy()
    rot = Rotation.from_rotvec(x[..., 3:6].reshape(-1, 3)).as_matrix().reshape(x.shape[:-1] + (3, 3))
    p[..., :3, :3] = rot @ p[..., :3, :3]
    p[..., :3, 3] = p[..., :3, 3] + x[..., :3]
    a = np.broadcast_to(angles, lead + (N_JOINTS, 3)).copy()
    for i, (j, d) in enumerate(_DOFS):
        a[..., j, d] += x[..., 6 + i]
    return p, a


def _blend(poses: np.ndarray, seg: np.ndarray, local: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Points sum_i w_i T_{seg_i} local_i: poses (..., 16, 4, 4) gathered per point -> (..., K, 3).

    poses : (M, ..., 16, 4, 4) with seg (M, 4), local (M, 4, 3), weight (M, 4) per row m, or
    (..., 16, 4, 4) with seg (K, 4) etc. for all points."""
    out = 0.0
    for i in range(seg.shape[-1]):
        r = poses[..., seg[..., i], :3, :3]
        c = poses[..., :3, 3][..., seg[..., i], :]
        out = out + weight[..., i, None] * (np.einsum("...kab,kb->...ka", r, local[..., i, :]) + c)
    return out


def _gathered(poses: np.ndarray, seg: np.ndarray, local: np.ndarray, weight: np.ndarray,
              rows: np.ndarray) -> np.ndarray:
    """Per-row points: row m is point (seg[m], local[m], weight[m]) skinned by poses[rows[m]]:
    poses (N, [J,] 16, 4, 4), seg (M, 4), local (M, 4, 3), weight (M, 4), rows (M,) -> (M, [J,] 3).

    (Indexing the poses per influence, never poses[rows] whole: that copy, (M, J, 16, 4, 4), was
    most of the avoidance's time.)"""
    out = 0.0
    extra = poses.ndim - 4            # 1 when there is a J axis
    for i in range(seg.shape[1]):
        if extra:
            t = poses[rows, :, seg[:, i]]                                  # (M, J, 4, 4)
            p = np.einsum("mjab,mb->mja", t[..., :3, :3], local[:, i]) + t[..., :3, 3]
            out = out + weight[:, i, None, None] * p
        else:
            t = poses[rows, seg[:, i]]                                     # (M, 4, 4)
            p = np.einsum("mab,mb->ma", t[:, :3, :3], local[:, i]) + t[:, :3, 3]
            out = out + weight[:, i, None] * p
    return out


def _ancestry() -> np.ndarray:
    """(16, 16) bool: [s, t] when segment s is t or one of its ancestors (s's joint moves t)."""
    out = np.eye(N_SEGMENTS, dtype=bool)
    for t in range(N_SEGMENTS):
        s = SEGMENT_PARENT[t]
        while s >= 0:
            out[s, t] = True
            s = SEGMENT_PARENT[s]
    return out


_MOVES = _ancestry()
#: the segment each avoided joint DoF rotates (joint j is the joint of segment j + 1)
_DOF_SEGMENT = np.array([j + 1 for j, _ in _DOFS])


def _dof_axes(anatomy: Anatomy, poses: np.ndarray, angles: np.ndarray):
    """World axes (N, D, 3) and pivots (N, D, 3) of the avoided DoFs (_DOFS) of N hand poses.

    poses : (N, 16, 4, 4) segment -> object; angles : (N, 15, 3) radians. A segment's rotation
    is parent · rest_local · Rx(flex) Rz(abd) Ry(twist) (core.transforms.joint_rotation), so
    flexion turns about the x axis of parent · rest_local and abduction about the z axis of
    that frame after Rx(flex), both about the segment's origin.
    """
    from .transforms import rot_x

    seg = _DOF_SEGMENT
    before = poses[:, SEGMENT_PARENT[seg], :3, :3] @ anatomy.rest_local[seg, :3, :3]     # (N, D, 3, 3)
    joint = seg - 1
    flexed = before @ rot_x(angles[:, joint, 0])
    dof = np.array([d for _, d in _DOFS])
    axes = np.where((dof == 0)[None, :, None], before[..., :, 0], flexed[..., :, 2])
    return axes, poses[:, seg][:, :, :3, 3]


def _left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors -> (N, 3, 3): d exp(phi + d phi) = [J d phi]x exp(phi) (SO(3)'s left
    Jacobian, I + (1 - cos t) / t^2 [phi]x + (t - sin t) / t^3 [phi]x^2 with t = |phi|)."""
    t = np.linalg.norm(rotvec, axis=1)
    k = np.zeros((len(rotvec), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -rotvec[:, 2], rotvec[:, 1], -rotvec[:, 0]
    k -= np.swapaxes(k, 1, 2)
    small = t < 1e-6
    ts = np.where(small, 1.0, t)
    a = np.where(small, 0.5, (1.0 - np.cos(ts)) / ts ** 2)
    b = np.where(small, 1.0 / 6.0, (ts - np.sin(ts)) / ts ** 3)
    return np.eye(3)[None] + a[:, None, None] * k + b[:, None, None] * (k @ k)


def _point_jacobian(poses, axes, pivots, spin, seg, local, weight, rows) -> np.ndarray:
    """(M, 6 + D, 3): derivatives of skinned points by x of :func:`_apply` (palm translation,
    palm rotation vector about the palm's origin, the avoided joint DoFs), analytically (the
    finite differences before cost a forward kinematics per parameter and most of the time).

    poses : (N, 16, 4, 4); axes, pivots : (N, D, 3) of :func:`_dof_axes`; spin : (N, 3, 3) the
    left Jacobians of the palm's rotation vectors x[3:6]; seg (M, 4), local (M, 4, 3), weight
    (M, 4) the points' influences, rows (M,) their pose. A point is sum_i w_i T_{seg_i} local_i;
    a DoF of segment s turns the influences of s and its descendants about its axis through its
    pivot: d q_i = axis x (q_i - pivot); the palm's rotation turns the whole hand about the
    palm's origin o: d q = (spin e_k) x (q - o).
    """
    m = len(rows)
    out = np.zeros((m, 6 + len(_DOFS), 3))
    out[:, 0], out[:, 1], out[:, 2] = np.eye(3)                                 # translation
    blended = np.zeros((m, 3))
    # sum_i w_i moves_i axis x (q_i - pivot) = axis x (sum_i w_i moves_i q_i - (sum_i w_i moves_i) pivot)
    moved = np.zeros((m, len(_DOFS), 3))
    share = np.zeros((m, len(_DOFS)))
    for i in range(seg.shape[1]):
        t = poses[rows, seg[:, i]]                                             # (M, 4, 4)
        q = np.einsum("mab,mb->ma", t[:, :3, :3], local[:, i]) + t[:, :3, 3]    # (M, 3)
        blended += weight[:, i, None] * q
        w = weight[:, i, None] * _MOVES[_DOF_SEGMENT[None, :], seg[:, i, None]]   # (M, D)
        moved += w[..., None] * q[:, None, :]
        share += w
    out[:, 6:] = _cross(axes[rows], moved - share[..., None] * pivots[rows])
    arm = blended - poses[rows, 0, :3, 3]
    out[:, 3:6] = _cross(np.swapaxes(spin[rows], 1, 2), arm[:, None, :])
    return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (3), broadcast (numpy's cross costs more in its axis handling
    than in the arithmetic for these sizes)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _points(anatomy, palm, angles, volume, extra=()):
    """Volume points (..., K, 3) and extra points [(segment, (3,) local)] (..., E, 3), object frame."""
    poses = forward_kinematics(anatomy, HandPose(palm, angles))         # (..., 16, 4, 4)
    centres = _skinned(poses, volume)
    if not extra:
        return centres, None
    es = np.array([s for s, _ in extra])
    el = np.array([p for _, p in extra])
    ext = np.einsum("...kij,kj->...ki", poses[..., es, :3, :3], el) + poses[..., :3, 3][..., es, :]
    return centres, ext


def _distance(parts, frames: np.ndarray, points: np.ndarray, reach):
    """Signed distance (M,) and outward normals (M, 3) of points (M, 3), point m on frame frames[m]
    (one query of :class:`_TrackedDistance`): exact where it is below ``reach`` (M,) or scalar,
    metres; beyond, a lower bound above ``reach``, the normal zero."""
    reach = np.broadcast_to(np.asarray(reach, float), (len(points),))
    return _TrackedDistance(parts, np.asarray(frames), reach)(np.asarray(points, float))


class _TrackedDistance:
    """Signed distances of the same points over iterations, computed only where they can matter.

    A point that has moved less since its last query than its distance to a part minus ``reach``
    (its radius and margin) can neither penetrate that part nor have crossed its surface: its
    distance is then reported as the last one minus the motion (a lower bound, still beyond
    ``reach``, so the point is not penetrating) without a query. The first call starts from a
    cheap lower bound of the signed distance (core.grasp.signed_distance_lower_bound: a 4 mm grid,
    trilinear, minus its error bound) and queries only the points that may be within ``reach`` or
    inside: on the sample shots most of the hand is centimetres away. Queried points get the closest
    point (distance and normal in one ray-casting call) and, where they may have crossed, an
    inside test (the occupancy tests of a many-shelled mesh dominate: the phone has 14 shells).
    Signed distance: minus the unsigned distance inside.
    """

    def __init__(self, parts, frames: np.ndarray, reach: np.ndarray):
        self.parts, self.frames, self.reach = parts, frames, np.asarray(reach, float)
        self.inside = self.slack = self.last = self.previous = self.normal = None

    def _local(self, part, rows: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Points (R, 3) of the rows ``rows`` in the part's frame."""
        if part.poses is None:
            return points
        pose = part.poses[self.frames[rows]]
        # R^T (p - t) as the row vector (p - t) R: one batched matmul (einsum was slower)
        return np.matmul((points - pose[:, :3, 3])[:, None, :], pose[:, :3, :3])[:, 0]

    def __call__(self, points: np.ndarray, local=None):
        """Signed distances (M,) and normals (M, 3) of ``points`` (M, 3) in the object's frame;
        ``local``: per part the same points in the part's frame (M, 3), or None (computed here)."""
        n_parts, m = len(self.parts), len(points)
        if local is None:
            local = [None] * n_parts
        first = self.previous is None
        if first:
            self.inside = np.zeros((n_parts, m), bool)
            self.slack = np.full((n_parts, m), -1.0)        # inside/outside test due at <= 0
            self.last = np.zeros((n_parts, m))               # unsigned distance at the last query
            self.moved = np.full((n_parts, m), np.inf)        # motion since the last query
            self.normal = np.zeros((n_parts, m, 3))
        else:
            step = np.linalg.norm(points - self.previous, axis=1)[None]
            self.slack -= step
            self.moved += step
        self.previous = points.copy()
        best = np.full(m, np.inf)
        normal = np.zeros((m, 3))
        for i, part in enumerate(self.parts):
            if first:
                # a cheap lower bound of the signed distance first (core.grasp's coarse grid of the
                # part): a point whose bound exceeds its reach is outside and out of reach, and is
                # not queried; its distance stays that bound, its inside test due once it has
                # moved by it
                here = self._local(part, np.arange(m), points) if local[i] is None else local[i]
                bound = signed_distance_lower_bound(part.surface, here)
                sure = np.zeros(m, bool) if bound is None else bound > self.reach
                self.last[i] = np.where(sure, bound, -np.inf) if bound is not None else -np.inf   # -inf: query
                self.moved[i] = 0.0
                # (a positive bound proves the point outside by that much: no inside test until it
                # has moved by it)
                self.slack[i] = np.where(bound > 0.0, bound, -1.0) if bound is not None else -1.0
            query = np.flatnonzero(self.inside[i] | (self.last[i] - self.moved[i] <= self.reach))
            if len(query):
                at = self._local(part, query, points[query]) if local[i] is None else local[i][query]
                rot = None if part.poses is None else part.poses[self.frames[query], :3, :3]
                diff = at - part.surface.closest_points(at)
                unsigned = np.linalg.norm(diff, axis=1)
                check = self.slack[i, query] <= 0.0
                if check.any():
                    self.inside[i, query[check]] = part.surface.contains(at[check])
                    self.slack[i, query[check]] = unsigned[check]
                nrm = np.where(unsigned[:, None] > 1e-12, diff / np.maximum(unsigned, 1e-12)[:, None], 0.0)
                nrm = np.where(self.inside[i, query][:, None], -nrm, nrm)
                if rot is not None:
                    nrm = np.einsum("mij,mj->mi", rot, nrm)
                self.last[i, query], self.moved[i, query], self.normal[i, query] = unsigned, 0.0, nrm
            d = np.where(self.inside[i], -self.last[i], self.last[i] - self.moved[i])
            take = d < best
            best = np.where(take, d, best)
            normal = np.where(take[:, None], self.normal[i], normal)
        return best, normal


def sphere_penetration(anatomy: Anatomy, palm, angles, parts, frames=None) -> np.ndarray:
    """(F,) metres: the deepest swept sphere's penetration max(0, r - d) on every frame.

    palm : (F, 4, 4) palm -> object; angles : (F, 15, 3) radians; parts : [Part]
    frames : (F,) the frames of the parts' poses these are (default 0..F-1)
    """
    return _sphere_distances(anatomy, palm, angles, parts, frames)[0]


def _sphere_distances(anatomy: Anatomy, palm, angles, parts, frames=None):
    """:func:`sphere_penetration` (F,) and what it measured: the signed distances (U, K) of the
    volume's points on the U distinct frames (exact where below the point's radius, else a lower
    bound above it) and each frame's distinct frame (F,)."""
    volume = _volume(anatomy)
    rad = volume[3]
    palm, angles = np.asarray(palm, float), np.asarray(angles, float)
    frames = np.arange(len(palm)) if frames is None else np.asarray(frames)
    # a hold repeats one pose of hand and parts over many frames: each distinct frame once
    columns = [palm.reshape(len(palm), -1), angles.reshape(len(palm), -1)]
    columns += [np.asarray(pt.poses)[frames].reshape(len(palm), -1) for pt in parts if pt.poses is not None]
    _, first, back = np.unique(_signature(columns), axis=0, return_index=True, return_inverse=True)
    poses = forward_kinematics(anatomy, HandPose(palm[first], angles[first]))   # (U, 16, 4, 4)
    centres = _skinned(poses, volume).reshape(-1, 3)
    local = [centres if q is None else _skinned(q, volume).reshape(-1, 3) for q in _in_parts(parts, frames[first], poses)]
    radius = np.tile(rad, len(first))
    d = np.min([_part_signed(part, at, radius) for part, at in zip(parts, local)], axis=0).reshape(len(first), len(rad))
    worst = np.maximum(rad[None] - d, 0.0).max(axis=1)
    return worst[back.reshape(-1)], d, back.reshape(-1)


def _part_signed(part: Part, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(M,) signed distances of points (M, 3) in the part's frame, metres: exact where they may be
    below ``radius`` (M,), elsewhere a lower bound above it (core.grasp.signed_distance_lower_bound).
    As :class:`_TrackedDistance`: the unsigned distance to the part's mesh, negative inside."""
    bound = signed_distance_lower_bound(part.surface, points)
    out = np.full(len(points), -np.inf) if bound is None else bound
    query = np.flatnonzero(out <= radius)
    if len(query):
        at = points[query]
        unsigned = part.surface.unsigned_distance(at)
        # (a positive bound proves the point outside: no inside test)
        test = np.flatnonzero(out[query] <= 0.0)
        if len(test):
            unsigned[test] = np.where(part.surface.contains(at[test]), -unsigned[test], unsigned[test])
        out[query] = unsigned
    return out


def _signature(columns) -> np.ndarray:
    """(F, C) int64 rows equal where the frames' values (columns of (F, c) arrays) agree to 1e-7."""
    return np.round(np.concatenate(columns, axis=1) / 1e-7).astype(np.int64)


def _weights(settings: AvoidanceSettings) -> np.ndarray:
    w = np.concatenate([np.full(3, settings.w_translation * 1e3), np.full(3, settings.w_rotation * np.degrees(1.0)),
                        np.full(len(_DOFS), settings.w_angle * np.degrees(1.0))])
    return w


def _solve(anatomy, palm, angles, frames, parts, wishes, settings, linked=None, start_distance=None):
    """Gauss-Newton over the frames ``frames`` (sorted) at once: x (N, 6 + D); ``linked`` (N - 1,)
    bool: frames i and i + 1 are neighbours in the smoothness term (default: consecutive);
    ``start_distance`` (N, K): the volume points' signed distances at x = 0 where below their radius
    and a lower bound elsewhere (:func:`_sphere_distances`; None: measured here)."""
    from .synthesis import pad_anchor

    volume = _volume(anatomy)
    seg, local, weight, rad = volume
    n, dim = len(frames), 6 + len(_DOFS)
    x = np.zeros((n, dim))
    base_p, base_a = palm[frames], angles[frames]
    extra = [(int(s), pad_anchor(anatomy, int(s))) for s, _, _ in wishes]
    extra_seg = np.array([e for e, _ in extra], int)
    extra_pts = np.array([q for _, q in extra], float).reshape(-1, 3)
    active = np.array([[w[1][f] for w in wishes] for f in frames], bool).reshape(n, len(wishes))
    target = np.array([[w[2][f] for w in wishes] for f in frames], float).reshape(n, len(wishes), 3)
    reg = _weights(settings)
    eye = np.eye(dim)
    dof_j = np.array([j for j, _ in _DOFS])
    dof_d = np.array([d for _, d in _DOFS])
    limits = np.radians(joint_limits_deg(anatomy.side))[dof_j, dof_d]          # (D, 2)
    widen = np.radians(settings.limit_margin_deg)
    lim_lo, lim_hi = limits[:, 0][None] - widen, limits[:, 1][None] + widen
    # the soft ranges themselves, never narrower than the frame's input (its own excess is kept)
    start_a = base_a[:, dof_j, dof_d]
    soft_lo, soft_hi = np.minimum(limits[:, 0][None], start_a), np.maximum(limits[:, 1][None], start_a)
    limit = np.concatenate([np.full(3, settings.max_step), np.full(3 + len(_DOFS), settings.max_turn)])
    # only spheres that start within ``reach`` of the surface are queried
    reach = settings.reach
    if start_distance is None:
        poses = forward_kinematics(anatomy, HandPose(base_p, base_a))
        start_distance, _ = _TrackedDistance(parts, np.repeat(frames, len(rad)), np.tile(rad + reach, n))(
            _skinned(poses, volume).reshape(-1, 3),
            [None if q is None else _skinned(q, volume).reshape(-1, 3) for q in _in_parts(parts, frames, poses)])
    # (a lower bound of the distance is enough: the set is then larger)
    near = (np.reshape(start_distance, (n, len(rad))) - rad[None]) < reach
    rows, cols = np.nonzero(near)
    pairs = _pair_skinning(volume, rows, cols, n)
    # neighbours in time among the solved frames (the smoothness term)
    linked = np.diff(frames) == 1 if linked is None else np.asarray(linked, bool)
    prev = np.r_[False, linked]
    nxt = np.r_[linked, False]
    count = (prev.astype(float) + nxt)[:, None]
    smooth = (settings.w_smooth * reg) ** 2
    tracked = _TrackedDistance(parts, frames[rows], rad[cols] + settings.margin)
    wished = active.any(axis=1)
    w_lim = settings.w_limit * np.degrees(1.0)
    w_range = settings.w_range * np.degrees(1.0)

    def evaluate(x):
        """The data terms' Gauss-Newton model at x: J^T J (N, dim, dim), J^T r (N, dim) and the
        cost sum r^2 (N,) per frame (penetration, contacts, joint ranges, regularisation)."""
        p0, a0 = _apply(base_p, base_a, x)
        poses0 = forward_kinematics(anatomy, HandPose(p0, a0))           # (N, 16, 4, 4)
        centre = (pairs @ _pose_rows(poses0).ravel()).reshape(-1, 3)          # (M, 3)
        in_parts = [None if q is None else (pairs @ _pose_rows(q).ravel()).reshape(-1, 3)
                    for q in _in_parts(parts, frames, poses0)]
        dn, normal = tracked(centre, in_parts)
        depth = rad[cols] + settings.margin - dn                         # (M,) metres
        on = np.flatnonzero(depth > 0)
        jtj = np.zeros((n, dim, dim))
        jtr = np.zeros((n, dim))
        cost = np.zeros(n)
        if len(on) or wished.any():
            axes, pivots = _dof_axes(anatomy, poses0, a0)
            spin = _left_jacobian(x[:, 3:6])
        if len(on):
            # derivatives only where a sphere penetrates: (A, dim, 3)
            r_on, c_on = rows[on], cols[on]
            dc = _point_jacobian(poses0, axes, pivots, spin, seg[c_on], local[c_on], weight[c_on], r_on)
            # residual w (r - d): d(d)/dx = normal . dc/dx
            r_m = settings.w_pen * 1e3 * depth[on]
            j_m = -settings.w_pen * 1e3 * np.einsum("mc,mjc->mj", normal[on], dc)
            # r_on is sorted (np.nonzero): each frame's rows padded into one block, J^T J per
            # frame by one batched matmul (a reduceat over the outer products was slower)
            starts = np.r_[0, np.flatnonzero(np.diff(r_on)) + 1]
            counts = np.diff(np.r_[starts, len(r_on)])
            group = np.repeat(np.arange(len(starts)), counts)
            block = np.zeros((len(starts), counts.max(), dim))
            block[group, np.arange(len(r_on)) - starts[group]] = j_m
            jtj[r_on[starts]] = np.swapaxes(block, 1, 2) @ block
            jtr[r_on[starts]] = np.add.reduceat(j_m * r_m[:, None], starts, axis=0)
            cost[r_on[starts]] = np.add.reduceat(r_m * r_m, starts)
        if extra and wished.any():
            w = np.flatnonzero(wished)
            base_pads = np.einsum("neab,eb->nea", poses0[w][:, extra_seg, :3, :3], extra_pts) \
                + poses0[w][..., :3, 3][:, extra_seg]                        # (W, E, 3)
            n_e = len(extra_seg)
            one = np.zeros((len(w) * n_e, INFLUENCES), int)
            one[:, 0] = np.tile(extra_seg, len(w))
            at = np.zeros((len(w) * n_e, INFLUENCES, 3))
            at[:, 0] = np.tile(extra_pts, (len(w), 1))
            only = np.zeros((len(w) * n_e, INFLUENCES))
            only[:, 0] = 1.0
            jac = _point_jacobian(poses0, axes, pivots, spin, one, at, only, np.repeat(w, n_e))   # (W E, dim, 3)
            dp = np.swapaxes(jac.reshape(len(w), n_e, dim, 3), 1, 2) * 1e3 * settings.w_contact  # (W, dim, E, 3)
            miss = (base_pads - target[w]) * 1e3 * settings.w_contact                      # (W, E, 3)
            miss = np.where(active[w][..., None], miss, 0.0)
            dp = np.where(active[w][:, None, :, None], dp, 0.0)
            jtj[w] += np.einsum("njec,niec->nji", dp, dp)
            jtr[w] += np.einsum("njec,nec->nj", dp, miss)
            cost[w] += np.einsum("nec,nec->n", miss, miss)
        # the soft joint ranges (hand-model.md): residual w_limit * excess (degrees), slope +-1
        angle_now = base_a[:, dof_j, dof_d] + x[:, 6:]                      # (N, D) radians
        over = np.maximum(angle_now - lim_hi, 0.0) - np.maximum(lim_lo - angle_now, 0.0)
        jtj[:, 6:, 6:] += np.einsum("nd,de->nde", (over != 0.0) * w_lim ** 2, np.eye(len(_DOFS)))
        jtr[:, 6:] += w_lim ** 2 * over
        cost += w_lim ** 2 * np.einsum("nd,nd->n", over, over)
        if w_range > 0:
            over = np.maximum(angle_now - soft_hi, 0.0) - np.maximum(soft_lo - angle_now, 0.0)
            jtj[:, 6:, 6:] += np.einsum("nd,de->nde", (over != 0.0) * w_range ** 2, np.eye(len(_DOFS)))
            jtr[:, 6:] += w_range ** 2 * over
            cost += w_range ** 2 * np.einsum("nd,nd->n", over, over)
        jtj += np.diag(reg ** 2)[None]
        jtr += (reg ** 2)[None] * x
        cost += np.einsum("nd,d->n", x * x, reg ** 2)
        return jtj, jtr, cost

    def half_smooth(x):
        """(N,) each frame's half of the smoothness cost (its links to its neighbours)."""
        return 0.5 * np.einsum("nd,d->n", _edge_sq(x, prev, nxt), smooth)

    solve = _chain_solver(n, dim, smooth, linked)
    prev_idx, nxt_idx = np.flatnonzero(prev), np.flatnonzero(nxt)

    # Levenberg-Marquardt with a damping per frame (``lam``, in units of cost per trust region
    # squared) and a trust region per frame (``radius``): a chain whose cost rose is put back where
    # it was and its region shrunk
    chain = np.cumsum(np.r_[True, ~linked]) - 1          # the linked chain of each frame
    length = np.bincount(chain)[chain]                    # its number of frames
    lam = np.full(n, settings.lm_initial)
    radius = np.ones(n)                     # each frame's trust region, in units of ``limit``
    metric = np.diag(1.0 / limit ** 2)[None]
    jtj, jtr, cost = evaluate(x)
    smooth_x = half_smooth(x)
    for _ in range(settings.iterations):
        # smoothness between linked frames: its gradient, and the step of the whole chain at once
        # (the system is block-tridiagonal; a per-frame (Jacobi) step oscillated, the thumb's IP
        # joint flipping by 60 degrees between frames)
        pull = np.zeros_like(x)
        pull[prev_idx] += x[prev_idx] - x[prev_idx - 1]
        pull[nxt_idx] += x[nxt_idx] - x[nxt_idx + 1]
        gh = jtr + smooth[None] * pull
        full = jtj + settings.damping * eye[None] + count[:, :, None] * np.diag(smooth)[None]
        lam = np.maximum(lam / 4.0, 1e-6)
        dx = -solve(full + lam[:, None, None] * metric, gh)
        # the trust region: the linear model holds for small motions only (a thumb turned by 15
        # degrees to clear 1 mm swings into the object elsewhere); a frame whose step leaves it is
        # damped until it fits (the steepest descent within it, not the Gauss-Newton step cut short)
        for _ in range(settings.lm_fits):
            over_f = (np.abs(dx) / limit[None]).max(axis=1) / radius
            if over_f.max() <= 1.0:
                break
            lam = lam * np.where(over_f > 1.0, 1.5 * over_f, 1.0)
            dx = -solve(full + lam[:, None, None] * metric, gh)
        size = (np.abs(dx) / limit[None]).max(axis=1)
        step = dx / np.maximum(size / radius, 1.0)[:, None]
        x_new = x + step
        smooth_new = half_smooth(x_new)
        # predicted decrease of each frame's cost: its data terms' quadratic model plus the exact
        # change of its half of the smoothness terms
        pred = -(2.0 * np.einsum("nd,nd->n", jtr, step) + np.einsum("nd,nde,ne->n", step, jtj, step)) \
            + smooth_x - smooth_new
        jtj_new, jtr_new, cost_new = evaluate(x_new)
        # a chain of linked frames is taken or refused as a whole (a frame refused alone broke the
        # chain: its neighbours pulled it on while it was put back, and the chain stalled), by its
        # gain ratio: the actual decrease of its cost over the predicted one
        actual = np.bincount(chain, cost + smooth_x - cost_new - smooth_new)[chain]
        pred = np.bincount(chain, pred)[chain]
        rho = actual / np.maximum(pred, 1e-12)
        keep = actual >= 0.0
        # the trust region: quartered after a refused step, halved after a poor one, doubled (up to
        # lm_radius) after a good one that used it
        radius = np.where(~keep, radius / 4.0, np.where(rho < 0.25, radius / 2.0, np.where(
            (rho > 0.75) & (size >= 0.7 * radius), np.minimum(2.0 * radius, settings.lm_radius), radius)))
        radius = np.maximum(radius, 1e-3)
        x = np.where(keep[:, None], x_new, x)
        jtj = np.where(keep[:, None, None], jtj_new, jtj)
        jtr = np.where(keep[:, None], jtr_new, jtr)
        cost = np.where(keep, cost_new, cost)
        # (a frame's half of the smoothness involves its own chain only: kept or put back with it)
        smooth_x = np.where(keep, smooth_new, smooth_x)
        # converged: every step below a micrometre and a microradian, or no chain's cost predicted
        # to fall by more than ``stall`` of itself (plus a hundredth per frame: 0.003 mm of contact
        # miss, 0.01 mm of penetration)
        total = np.bincount(chain, cost + smooth_x)[chain]
        if np.abs(step).max() < settings.converged or np.all(pred <= settings.stall * total + 0.01 * length):
            break
    return x


def _edge_sq(x: np.ndarray, prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """(N, dim): per frame the sum over its linked neighbours of (x_f - x_g)^2 per parameter."""
    out = np.zeros_like(x)
    i = np.flatnonzero(prev)
    out[i] += (x[i] - x[i - 1]) ** 2
    i = np.flatnonzero(nxt)
    out[i] += (x[i] - x[i + 1]) ** 2
    return out


def _block_tridiagonal_solve(diagonal: np.ndarray, coupling: np.ndarray, linked: np.ndarray,
                             rhs: np.ndarray) -> np.ndarray:
    """Solve the block-tridiagonal system: blocks ``diagonal`` (N, d, d) on the diagonal,
    -diag(``coupling``) (d,) between frames i and i + 1 where ``linked[i]`` (N - 1,), right-hand
    side (N, d). Returns (N, d). (:func:`_chain_solver` once for many systems of one shape.)"""
    return _chain_solver(len(rhs), rhs.shape[1], coupling, linked)(diagonal, rhs)


def _chain_solver(n: int, d: int, coupling: np.ndarray, linked: np.ndarray):
    """A solver ``(diagonal (n, d, d), rhs (n, d)) -> (n, d)`` of :func:`_block_tridiagonal_solve`'s
    systems with this coupling and these links, its band's index arithmetic done once.

    The matrix is banded with d sub- and super-diagonals (the couplings are diagonal blocks), so
    one LAPACK banded solve does it: measured 40 times faster than a block Thomas sweep in Python
    (1.5 ms a block) on the phone's 220 frames of 28 unknowns. It is symmetric positive definite
    (Gauss-Newton normal equations plus a graph Laplacian of the links plus damping): a banded
    Cholesky (scipy.linalg.solveh_banded, LAPACK pbsv, the upper band only), half the banded LU's
    time; the LU (solve_banded) where the factorisation fails.
    """
    from scipy.linalg import solve_banded, solveh_banded

    size = n * d
    blocks = np.arange(n)[:, None, None] * d
    rows = (blocks + np.arange(d)[None, :, None]).repeat(d, axis=2)
    cols = (blocks + np.arange(d)[None, None, :]).repeat(d, axis=1)
    upper_tri = np.broadcast_to(rows <= cols, (n, d, d))
    band_u = ((d + rows - cols)[upper_tri], cols[upper_tri])          # upper band of the Cholesky
    edges = np.flatnonzero(np.asarray(linked, bool))
    values = np.tile(-np.asarray(coupling, float), len(edges))
    upper = (edges[:, None] * d + np.arange(d)[None]).ravel()          # row of frame i, its column in i + 1

    def solve(diagonal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        ab = np.zeros((d + 1, size))
        ab[band_u] = diagonal[upper_tri]
        if len(edges):
            ab[0, upper + d] = values                                  # (row, row + d): above the diagonal
        try:
            return solveh_banded(ab, rhs.reshape(size), check_finite=False).reshape(n, d)
        except np.linalg.LinAlgError:
            pass
        ab = np.zeros((2 * d + 1, size))
        ab[d + rows - cols, cols] = diagonal
        if len(edges):
            ab[0, upper + d] = values
            ab[2 * d, upper] = values                                  # (row + d, row): below
        return solve_banded((d, d), ab, rhs.reshape(size)).reshape(n, d)

    return solve


def _ease(corrections: np.ndarray, fixed: np.ndarray, ramp: int) -> np.ndarray:
    """Corrections (F, dim) non-zero on ``fixed`` frames, eased in and out over ``ramp`` frames.

    An unfixed frame f takes the corrections c_L, c_R of the nearest fixed frames L before it and
    R after it, each eased by a cosine of its distance (w = 1 beside it, 0 from ramp + 1 on) and
    the two mixed linearly in time: (1 - h) w_L c_L + h w_R c_R with h = (f - L) / (R - L) (h = 0
    or 1 where there is only one). From one fixed frame to the next the correction thus changes
    continuously, and it fades to 0 away from them. (The larger correction per parameter, which
    this replaced, switched sign where two runs' corrections had opposite signs: the thumb's TM
    flexion stepped 8.8 degrees in one frame on phone_dial.)
    """
    out = corrections.copy()
    if ramp <= 0 or not fixed.any():
        return out
    idx = np.flatnonzero(fixed)
    free = np.flatnonzero(~fixed)
    pos = np.searchsorted(idx, free)
    has_l, has_r = pos > 0, pos < len(idx)
    left, right = idx[np.maximum(pos - 1, 0)], idx[np.minimum(pos, len(idx) - 1)]

    def eased(g, ok):
        dist = np.abs(free - g)
        return np.where(ok & (dist <= ramp), 0.5 + 0.5 * np.cos(np.pi * dist / (ramp + 1)), 0.0)

    h = np.where(has_l & has_r, (free - left) / np.maximum(right - left, 1), np.where(has_r, 1.0, 0.0))
    w_l, w_r = (1.0 - h) * eased(left, has_l), h * eased(right, has_r)
    out[free] = w_l[:, None] * corrections[left] + w_r[:, None] * corrections[right]
    return out


def avoid_penetration(anatomy: Anatomy, palm, angles, parts, wishes=(), settings: AvoidanceSettings | None = None):
    """The shot with its penetrations removed (module docstring).

    anatomy : the hand; palm : (F, 4, 4) palm -> object, metres; angles : (F, 15, 3) radians
    parts : [Part] (one Part(surface) for a rigid object)
    wishes : [(segment index, active (F,) bool, point (F, 3) object frame)]: contacts to keep
    Returns (palm (F, 4, 4), angles (F, 15, 3), info {"frames": corrected frame count,
    "before_mm": worst sphere penetration before, "after_mm": after, "worst_frame": int}).
    """
    settings = settings or AvoidanceSettings()
    palm = np.asarray(palm, float)
    angles = np.asarray(angles, float)
    if palm.ndim != 3 or palm.shape[1:] != (4, 4) or angles.shape != (len(palm), N_JOINTS, 3):
        raise InvalidInputError(f"avoid_penetration: palm must be (F, 4, 4) and angles (F, 15, 3), not "
                                f"{palm.shape} and {angles.shape}")
    if not parts:
        raise InvalidInputError("avoid_penetration needs the object's surface (at least one Part)")
    frames = len(palm)
    for i, part in enumerate(parts):
        if part.poses is not None and np.shape(part.poses) != (frames, 4, 4):
            raise InvalidInputError(f"avoid_penetration: part {i} has poses {np.shape(part.poses)}, expected "
                                    f"({frames}, 4, 4) part -> object")
    wishes = [(int(s), np.asarray(a, bool), np.asarray(p, float)) for s, a, p in wishes]
    before, measured, distinct = _sphere_distances(anatomy, palm, angles, parts)
    bad = before > settings.tolerance
    if wishes and np.isfinite(settings.wish_tolerance):
        # a frame whose active wish's pad is off its point is solved too (its contact term pulls the
        # pad on; a contact key polished from its neighbour that could not reach)
        from .synthesis import pad_anchor

        poses = forward_kinematics(anatomy, HandPose(palm, angles))
        for s, act, point in wishes:
            pad = np.einsum("fab,b->fa", poses[:, s, :3, :3], pad_anchor(anatomy, s)) + poses[:, s, :3, 3]
            bad |= act & (np.linalg.norm(pad - point, axis=1) > settings.wish_tolerance)
    if bad.any() and wishes:
        # frames with an active wish near a corrected frame are solved too (their wish kept), not
        # eased: an eased neighbour's correction would lift the pad off its point
        wished = np.any([a for _, a, _ in wishes], axis=0)
        idx = np.flatnonzero(bad)
        near = np.min(np.abs(np.arange(frames)[:, None] - idx[None]), axis=1) <= settings.ramp
        bad = bad | (wished & near)
    info = {"frames": int(bad.sum()), "before_mm": round(float(before.max()) * 1e3, 3),
            "after_mm": round(float(before.max()) * 1e3, 3), "worst_frame": int(np.argmax(before))}
    if not bad.any():
        return palm, angles, info
    corrections = np.zeros((frames, 6 + len(_DOFS)))
    # a run of identical frames (a hold: the hand fixed in object coordinates, the parts at rest)
    # is one unknown, solved once and copied to the run
    columns = [palm.reshape(frames, -1), angles.reshape(frames, -1)]
    columns += [np.asarray(pt.poses).reshape(frames, -1) for pt in parts if pt.poses is not None]
    columns += [np.c_[a, p] for _, a, p in wishes]
    signature = _signature(columns)
    same_prev = np.r_[False, np.all(signature[1:] == signature[:-1], axis=1)]
    # one node per run of identical bad frames, linked to the next node when adjacent in time
    starts = np.flatnonzero(bad & ~(same_prev & np.r_[False, bad[:-1]]))
    run_of = np.cumsum(np.isin(np.arange(frames), starts)) - 1
    bad_idx = np.flatnonzero(bad)
    ends = bad_idx[np.r_[np.flatnonzero(np.diff(run_of[bad_idx])), len(bad_idx) - 1]]   # each run's last frame
    linked = starts[1:] == ends[:-1] + 1
    solved = _solve(anatomy, palm, angles, starts, parts, wishes, settings, linked, measured[distinct[starts]])
    corrections[bad] = solved[run_of[bad]]
    corrections = _ease(corrections, bad, settings.ramp)
    new_palm, new_angles = _apply(palm, angles, corrections)
    # measured again where the hand moved
    after = before.copy()
    moved = np.flatnonzero(np.any(corrections != 0.0, axis=1))
    if len(moved):
        after[moved] = sphere_penetration(anatomy, new_palm[moved], new_angles[moved], parts, frames=moved)
    info.update(after_mm=round(float(after.max()) * 1e3, 3), worst_frame=int(np.argmax(after)))
    return new_palm, new_angles, info





def object_parts(object_model, articulation: dict | None, frames: int) -> list:
    """[Part] of a core.objects.ObjectModel: its fixed parts as one surface, and the parts moved
    by each articulation as one surface per articulation with its per-frame pose.

    articulation : {name: (F,) values (radians or metres)} or None (the rest pose)
    """
    from .graspmetrics import ObjectSurface

    articulation = {k: np.asarray(v, float).reshape(-1) for k, v in (articulation or {}).items()}
    groups: dict = {}
    for part in object_model.parts:
        groups.setdefault(part.articulation, []).append(part)
    out = []
    for name, members in groups.items():
        verts, faces, offset = [], [], 0
        for p in members:
            verts.append(np.asarray(p.vertices, float))
            faces.append(np.asarray(p.faces) + offset)
            offset += len(p.vertices)
        surface = ObjectSurface(np.concatenate(verts), np.concatenate(faces),
                                what=f"object {object_model.name!r} ({name or 'fixed'} parts)")
        if name is None:
            out.append(Part(surface))
            continue
        joint = object_model.articulations[name]
        values = articulation.get(name, np.full(frames, joint.rest))
        if len(values) != frames:
            raise InvalidInputError(f"object {object_model.name!r}: articulation {name!r} has {len(values)} "
                                    f"values for {frames} frames")
        out.append(Part(surface, np.stack([joint.transform(float(v)) for v in values])))
    return out
__all__ = ["AvoidanceSettings", "Part", "object_parts", "sphere_penetration", "avoid_penetration"]
