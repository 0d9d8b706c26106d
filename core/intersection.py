"""Intersection avoidance over a whole synthesized shot (ours; thesis 5.5's V4 carried to 6.3.3).

The thesis keeps the hand out of the object only where it synthesizes a grasp (the intersection
term V4 of equation 5.8 in the belief propagation of 5.5); between key poses its animation
(6.3.3) is interpolated or replayed from the demonstration and never checked, so whatever the
demonstration did (a thumb sunk into a keypad, a lid closing through a finger) and whatever the
interpolation adds is kept. Issue #6 asks for at most 2 mm of penetration over the whole shot.
This module removes it after synthesis, frame by frame, with the least change to the motion:

* **The hand's volume** is core.grasp.hand_volume (the swept spheres V4 uses); a sphere of radius
  r whose centre has signed distance d to the object penetrates by max(0, r - d).
* **The object** is a list of rigid :class:`Part` s, each a closed ObjectSurface in its own frame
  and its pose in the object's frame on every frame (an articulated object: the phone's lid
  moves with its hinge angle); the object's signed distance is the minimum over the parts (the
  union), its outward normal the normal of the nearest part.
* **Which frames**: those where some sphere penetrates by more than ``tolerance`` (0.5 mm).
* **Per frame, Gauss-Newton** (Levenberg-damped, ``iterations`` 15, each step inside a trust region of
  1 mm of palm translation and 2 degrees of rotation or joint angle) over x = (palm translation
  (3), palm rotation vector about the palm's origin (3), the flexion and abduction angles of all
  15 joints (JOINT_HAS_DOF)), from x = 0, minimising
  ``sum_k (w_pen (r_k - d_k))_+^2 + sum_wishes w_contact^2 |pad_s(x) - p|^2 + |W x|^2``
  with w_pen 10 per mm, w_contact 10 per mm (an active contact wish keeps its segment's pad
  point, core.synthesis.pad_anchor, on the wish point), and the regularisation W: 1 per mm of
  palm translation, 1 per degree of palm rotation, 1 per 20 degrees of joint angle (the scale of
  core.synthesis.polish_contacts). The Jacobian of the penetration residual is the nearest
  surface normal times the sphere centre's derivative, the derivatives by finite differences of
  the forward kinematics (all frames and all parameters in one batched call, one signed-distance
  and closest-point query per part per iteration for all frames at once).
* **No jumps**: a correction that starts or ends suddenly would be a step of a few degrees in
  the animation (issue #6 allows 5 at transition boundaries); around every run of corrected
  frames the correction is eased in and out over ``ramp`` frames (12, a cosine: a 30 degree correction
  then changes by at most 3.9 degrees a frame), taking, on a
  frame near several runs, the larger of the eased corrections per parameter by magnitude.

Units: metres, radians in; millimetres and degrees in the report.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .anatomy import Anatomy
from .errors import InvalidInputError
from .grasp import hand_volume
from .handmodel import JOINT_HAS_DOF, N_JOINTS, N_SEGMENTS
from .kinematics import HandPose, forward_kinematics


@dataclass(frozen=True)
class AvoidanceSettings:
    """Parameters of :func:`avoid_penetration` (module docstring): metres, frames."""

    tolerance: float = 0.0005
    iterations: int = 15
    ramp: int = 12
    w_pen: float = 10.0              # per mm of penetration
    w_contact: float = 10.0          # per mm of contact miss
    w_translation: float = 1.0       # per mm of palm translation
    w_rotation: float = 1.0          # per degree of palm rotation
    w_angle: float = 1.0 / 20.0      # per degree of joint angle
    damping: float = 1e-3
    w_smooth: float = 3.0            # per unit of the regularisation, between consecutive frames
    reach: float = 0.015             # spheres farther than this from the surface are not queried, metres
    margin: float = 0.0002           # spheres are pushed this far beyond the surface, metres
    max_step: float = 0.001          # trust region per iteration: metres of palm translation
    max_turn: float = 0.035          # ... and radians of palm rotation or joint angle (2 degrees)
    step: float = 1e-4               # finite-difference step, metres or radians

    def __post_init__(self):
        for name in ("tolerance", "reach", "w_smooth", "margin", "max_step", "max_turn", "w_pen", "w_contact", "w_translation", "w_rotation", "w_angle", "damping", "step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise InvalidInputError(f"avoidance setting {name} must be a number >= 0, not {v!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise InvalidInputError(f"avoidance setting iterations must be an int >= 1, not {self.iterations!r}")
        if not (isinstance(self.ramp, int) and self.ramp >= 0):
            raise InvalidInputError(f"avoidance setting ramp must be an int >= 0, not {self.ramp!r}")
        if self.step <= 0:
            raise InvalidInputError("avoidance setting step must be > 0")


@dataclass
class Part:
    """A rigid part of the object: its closed surface (core.graspmetrics.ObjectSurface, in the
    part's frame) and poses (F, 4, 4) part -> object per frame (None: the object's frame)."""

    surface: object
    poses: np.ndarray | None = None


#: the joint DoFs the avoidance may change: (joint, dof) with JOINT_HAS_DOF, flexion and abduction
_DOFS = [(j, d) for j in range(N_JOINTS) for d in (0, 1) if JOINT_HAS_DOF[j, d]]


def _volume(anatomy: Anatomy):
    """Concatenated swept spheres: segment (K,), local centres (K, 3), radii (K,)."""
    vol = hand_volume(anatomy)
    seg = np.concatenate([np.full(len(vol[s][0]), s) for s in range(N_SEGMENTS)])
    pts = np.concatenate([vol[s][0] for s in range(N_SEGMENTS)])
    rad = np.concatenate([vol[s][1] for s in range(N_SEGMENTS)])
    return seg, pts, rad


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


def _points(anatomy, palm, angles, seg, pts, extra=()):
    """Sphere centres (..., K, 3) and extra points [(segment, (3,) local)] (..., E, 3), object frame."""
    poses = forward_kinematics(anatomy, HandPose(palm, angles))         # (..., 16, 4, 4)
    r, t = poses[..., seg, :3, :3], poses[..., :3, 3][..., seg, :]
    centres = np.einsum("...kij,kj->...ki", r, pts) + t
    if not extra:
        return centres, None
    es = np.array([s for s, _ in extra])
    el = np.array([p for _, p in extra])
    ext = np.einsum("...kij,kj->...ki", poses[..., es, :3, :3], el) + poses[..., :3, 3][..., es, :]
    return centres, ext


def _distance(parts, frames: np.ndarray, points: np.ndarray):
    """Signed distance (M,) and outward normals (M, 3) of points (M, 3), point m on frame frames[m]."""
    best = np.full(len(points), np.inf)
    normal = np.zeros((len(points), 3))
    if not len(points):
        return best, normal
    for part in parts:
        if part.poses is None:
            local, rot = points, None
        else:
            pose = part.poses[frames]                                   # (M, 4, 4) part -> object
            rot = pose[:, :3, :3]
            local = np.einsum("mji,mj->mi", rot, points - pose[:, :3, 3])
        d = part.surface.signed_distance(local)
        diff = local - part.surface.closest_points(local)
        norm = np.linalg.norm(diff, axis=1, keepdims=True)
        nrm = np.where(norm > 1e-12, diff / np.maximum(norm, 1e-12), 0.0)
        nrm = np.where((d < 0)[:, None], -nrm, nrm)                      # outward also from inside
        if rot is not None:
            nrm = np.einsum("mij,mj->mi", rot, nrm)
        take = d < best
        best = np.where(take, d, best)
        normal = np.where(take[:, None], nrm, normal)
    return best, normal


def sphere_penetration(anatomy: Anatomy, palm, angles, parts) -> np.ndarray:
    """(F,) metres: the deepest swept sphere's penetration max(0, r - d) on every frame.

    palm : (F, 4, 4) palm -> object; angles : (F, 15, 3) radians; parts : [Part]
    """
    seg, pts, rad = _volume(anatomy)
    palm, angles = np.asarray(palm, float), np.asarray(angles, float)
    centres, _ = _points(anatomy, palm, angles, seg, pts)                # (F, K, 3)
    frames = np.repeat(np.arange(len(palm)), len(seg))
    d, _ = _distance(parts, frames, centres.reshape(-1, 3))
    return np.maximum(rad[None] - d.reshape(len(palm), len(seg)), 0.0).max(axis=1)


def _weights(settings: AvoidanceSettings) -> np.ndarray:
    w = np.concatenate([np.full(3, settings.w_translation * 1e3), np.full(3, settings.w_rotation * np.degrees(1.0)),
                        np.full(len(_DOFS), settings.w_angle * np.degrees(1.0))])
    return w


def _solve(anatomy, palm, angles, frames, parts, wishes, settings, linked=None):
    """Gauss-Newton over the frames ``frames`` (sorted) at once: x (N, 6 + D); ``linked`` (N - 1,)
    bool: frames i and i + 1 are neighbours in the smoothness term (default: consecutive)."""
    from .synthesis import pad_anchor

    seg, pts, rad = _volume(anatomy)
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
    limit = np.concatenate([np.full(3, settings.max_step), np.full(3 + len(_DOFS), settings.max_turn)])
    # only spheres that start within ``reach`` of the surface are queried
    p0, a0 = _apply(base_p, base_a, x)
    c0, _ = _points(anatomy, p0, a0, seg, pts)
    reach = settings.reach
    d0, _ = _distance(parts, np.repeat(frames, len(seg)), c0.reshape(-1, 3))
    near = (d0.reshape(n, len(seg)) - rad[None]) < reach
    rows, cols = np.nonzero(near)
    # neighbours in time among the solved frames (the smoothness term)
    linked = np.diff(frames) == 1 if linked is None else np.asarray(linked, bool)
    prev = np.r_[False, linked]
    nxt = np.r_[linked, False]
    count = (prev.astype(float) + nxt)[:, None]
    smooth = (settings.w_smooth * reg) ** 2
    for _ in range(settings.iterations):
        # x and its finite-difference neighbours: (N, 1 + dim, dim)
        trial = np.repeat(x[:, None, :], dim + 1, axis=1)
        trial[:, 1:, :] += settings.step * eye[None]
        p, a = _apply(base_p[:, None], base_a[:, None], trial)
        poses = forward_kinematics(anatomy, HandPose(p, a))             # (N, 1+dim, 16, 4, 4)
        sel = poses[rows, :, seg[cols]]                                  # (M, 1+dim, 4, 4)
        centres = np.einsum("mjab,mb->mja", sel[..., :3, :3], pts[cols]) + sel[..., :3, 3]
        dn, normal = _distance(parts, frames[rows], centres[:, 0])
        depth = rad[cols] + settings.margin - dn                         # (M,) metres
        on = depth > 0
        dc = (centres[:, 1:] - centres[:, :1]) / settings.step          # (M, dim, 3)
        # residual w (r - d): d(d)/dx = normal . dc/dx
        r_m = np.where(on, settings.w_pen * 1e3 * depth, 0.0)
        j_m = np.where(on[:, None], -settings.w_pen * 1e3 * np.einsum("mc,mjc->mj", normal, dc), 0.0)
        jtj = np.zeros((n, dim, dim))
        jtr = np.zeros((n, dim))
        if len(rows):
            # rows are sorted (np.nonzero): sums per frame by reduceat over the row starts
            starts = np.r_[0, np.flatnonzero(np.diff(rows)) + 1]
            jtj[rows[starts]] = np.add.reduceat(j_m[:, :, None] * j_m[:, None, :], starts, axis=0)
            jtr[rows[starts]] = np.add.reduceat(j_m * r_m[:, None], starts, axis=0)
        if extra:
            pads = np.einsum("njeab,eb->njea", poses[:, :, extra_seg, :3, :3], extra_pts) \
                + poses[..., :3, 3][:, :, extra_seg]                    # (N, 1+dim, E, 3)
            miss = (pads[:, 0] - target) * 1e3 * settings.w_contact            # (N, E, 3)
            dp = (pads[:, 1:] - pads[:, :1]) / settings.step * 1e3 * settings.w_contact   # (N, dim, E, 3)
            miss = np.where(active[..., None], miss, 0.0)
            dp = np.where(active[:, None, :, None], dp, 0.0)
            jtj += np.einsum("njec,niec->nji", dp, dp)
            jtr += np.einsum("njec,nec->nj", dp, miss)
        jtj += np.diag(reg ** 2)[None] + settings.damping * eye[None]
        jtr += (reg ** 2)[None] * x
        # smoothness, linearised with the neighbours' current values (block Jacobi)
        jtj += count[:, :, None] * np.diag(smooth)[None]
        pull = np.zeros_like(x)
        pull[prev] += x[prev] - x[np.flatnonzero(prev) - 1]
        pull[nxt] += x[nxt] - x[np.flatnonzero(nxt) + 1]
        jtr += smooth[None] * pull
        dx = -np.linalg.solve(jtj, jtr[..., None])[..., 0]
        # a trust region: the linear model holds for small motions only (a thumb turned by 15
        # degrees to clear 1 mm swings into the object elsewhere)
        scale = np.maximum(np.abs(dx) / limit[None], 1.0).max(axis=1, keepdims=True)
        x = x + dx / scale
    return x


def _ease(corrections: np.ndarray, fixed: np.ndarray, ramp: int) -> np.ndarray:
    """Corrections (F, dim) non-zero on ``fixed`` frames, eased in and out over ``ramp`` frames."""
    out = corrections.copy()
    if ramp <= 0 or not fixed.any():
        return out
    idx = np.flatnonzero(fixed)
    for f in np.flatnonzero(~fixed):
        near = idx[np.abs(idx - f) <= ramp]
        if not len(near):
            continue
        best = np.zeros(corrections.shape[1])
        for g in near:
            w = 0.5 + 0.5 * np.cos(np.pi * abs(f - g) / (ramp + 1))
            c = w * corrections[g]
            best = np.where(np.abs(c) > np.abs(best), c, best)
        out[f] = best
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
    before = sphere_penetration(anatomy, palm, angles, parts)
    bad = before > settings.tolerance
    info = {"frames": int(bad.sum()), "before_mm": round(float(before.max()) * 1e3, 3),
            "after_mm": round(float(before.max()) * 1e3, 3), "worst_frame": int(np.argmax(before))}
    if not bad.any():
        return palm, angles, info
    corrections = np.zeros((frames, 6 + len(_DOFS)))
    # a run of identical frames (a hold: the hand fixed in object coordinates, the parts at rest)
    # is solved at its first and last frame only (they keep their neighbours in time) and copied
    columns = [palm.reshape(frames, -1), angles.reshape(frames, -1)]
    columns += [np.asarray(pt.poses).reshape(frames, -1) for pt in parts if pt.poses is not None]
    columns += [np.c_[a, p] for _, a, p in wishes]
    signature = np.round(np.concatenate(columns, axis=1) / 1e-7).astype(np.int64)
    same_prev = np.r_[False, np.all(signature[1:] == signature[:-1], axis=1)]
    # one node per run of identical bad frames, linked to the next node when adjacent in time
    starts = np.flatnonzero(bad & ~(same_prev & np.r_[False, bad[:-1]]))
    run_of = np.cumsum(np.isin(np.arange(frames), starts)) - 1
    ends = np.array([np.flatnonzero(bad & (run_of == i))[-1] for i in range(len(starts))])
    linked = starts[1:] == ends[:-1] + 1
    solved = _solve(anatomy, palm, angles, starts, parts, wishes, settings, linked)
    corrections[bad] = solved[run_of[bad]]
    corrections = _ease(corrections, bad, settings.ramp)
    new_palm, new_angles = _apply(palm, angles, corrections)
    after = sphere_penetration(anatomy, new_palm, new_angles, parts)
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
