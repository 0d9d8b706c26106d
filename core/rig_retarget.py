"""A HOI hand's motion on another rig's hand bones (thesis 5.4.1 retargeting).

The thesis retargets a pose from one hand to another by keeping the
fingertips where they are, laying the fingers out backwards with the new
hand's segment lengths and placing the palm rigidly to close the gaps
(``core.retarget.retarget_pose``). Here the other hand is a character's
armature (Mixamo, Unreal, Rigify names or a user mapping) with its own rest
pose, bone rolls, axes and proportions. Plain math, no Blender:

1. **The target's anatomy** from the rig's rest pose: 21 keypoints in world
   metres, each segment's proximal keypoint the head of its bone and each
   fingertip the end of the finger's last bone (``hoi_addon.foreign_rig``),
   fitted by ``core.fitting.fit_anatomy`` without Hamilton & Dunsmuir's
   rectification, so the anatomy's fingertips are the rig's. The fit's pose
   gives the segment frames of the rig's rest pose, ``S0_s`` (world).
2. **The motion**: the HOI pose in world (:func:`pose_in_world`), retargeted
   onto that anatomy, gives the segment frames ``S_s(f)``.
3. **Bones follow their segments rigidly.** A bone is one rigid body with
   its segment, whatever its roll and axes, so it moves by the segment's
   world motion ``M_s = S_s S0_s^-1``: with ``W`` the armature object's world
   matrix and ``B_s`` the bone's rest matrix (armature space), the bone's
   wished pose matrix is ``P_s = W^-1 M_s W B_s``.
4. **Blender's bone chain.** A pose-bone's matrix is
   ``P = P_parent (B_parent^-1 B) basis`` (inherited rotation and scale, local
   location). With ``A_s`` the bone's *anchor*, ``P_m C_s`` for ``m`` the
   nearest mapped ancestor (``C_s`` constant: the rest matrices and the fixed
   basis of unmapped bones between) or a fixed matrix for the hand bone (its
   parent's current pose), the keyed basis is ``basis_s = A_s^-1 P_s``
   (:func:`solve_bases`). Where a location cannot be keyed (a connected bone)
   or is not wanted (the hand bone when only rotations are keyed) the basis
   keeps its rotation only; the fingers are then carried along with the
   palm so that the hand keeps its shape around the wrist that the
   character's arm decides.

Conventions: 4x4 matrices act on column vectors; world and armature
positions in metres (an armature object's uniform scale is allowed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anatomy import Anatomy
from .errors import InvalidInputError
from .fitting import fit_anatomy
from .handmodel import FINGER_SEGMENTS, TIP_KEYPOINTS
from .kinematics import HandPose, forward_kinematics, keypoints_from_segments
from .retarget import retarget_pose
from .transforms import invert_transform

#: relative tolerance on a world matrix's axes being orthogonal and equally long
SIMILARITY_TOLERANCE = 1e-5


def similarity_parts(matrix: np.ndarray, what: str = "object") -> tuple[np.ndarray, float, np.ndarray]:
    """(4, 4) rotation * uniform scale + translation -> (rotation (3, 3), scale, translation (3,)).

    Raises InvalidInputError naming ``what`` for a non-uniform scale, shear,
    mirroring or a degenerate matrix: a hand's proportions would change with
    its orientation.
    """
    m = np.asarray(matrix, dtype=float)
    linear = m[:3, :3]
    scales = np.linalg.norm(linear, axis=0)
    scale = float(scales.mean())
    if not np.isfinite(scale) or scale < 1e-9:
        raise InvalidInputError(f"{what}: its transform has zero scale")
    rotation = linear / scale
    if (np.abs(scales - scale).max() > SIMILARITY_TOLERANCE * scale
            or np.abs(rotation.T @ rotation - np.eye(3)).max() > SIMILARITY_TOLERANCE
            or np.linalg.det(rotation) < 0):
        raise InvalidInputError(
            f"{what}: its transform scales unevenly, shears or mirrors (scale {np.round(scales, 6).tolist()}); "
            "apply the scale (Object > Apply > Scale) or give it one uniform scale")
    return rotation, scale, m[:3, 3].copy()


def pose_in_world(world: np.ndarray, anatomy: Anatomy, pose: HandPose,
                  what: str = "hand") -> tuple[Anatomy, HandPose]:
    """A HOI rig's pose (armature space) as a pose of the hand it shows in world.

    world : (4, 4) the rig object's world matrix (rotation, uniform scale,
        translation); pose : palm (F, 4, 4) in armature space, metres.
    Returns the anatomy scaled by the object's scale and the pose with its
    palm in world (rigid) and its root offsets scaled.
    """
    rotation, scale, _ = similarity_parts(world, what)
    palm = np.asarray(world, dtype=float) @ pose.palm
    palm[..., :3, :3] = palm[..., :3, :3] / scale  # keep the rotation, drop the scale
    return anatomy.scaled(scale), HandPose(palm, pose.angles, pose.root_offsets * scale)


@dataclass
class RigHand:
    """A character's hand seen as a HOI hand.

    anatomy : the fitted anatomy (metres, the rig's own segment lengths)
    rest_segments : (16, 4, 4) segment frames of the rig's rest pose in world
    residual : (21,) metres, fitted keypoints' distance from the rig's
    """

    anatomy: Anatomy
    rest_segments: np.ndarray
    residual: np.ndarray


def fit_rig_hand(keypoints: np.ndarray, side: str, source: str = "rig") -> RigHand:
    """Fit the anatomy of a rig's rest hand (keypoints (21, 3), world metres).

    No phalanx rectification: the segments keep the rig's lengths, so the
    fingertips that the retargeting preserves are the rig's fingertips.
    """
    fit = fit_anatomy(keypoints, side, rectify=False, source=source)
    return RigHand(fit.anatomy, forward_kinematics(fit.anatomy, fit.pose), fit.residual)


def retarget_segments(source: Anatomy, pose: HandPose, target: RigHand) -> tuple[np.ndarray, np.ndarray]:
    """The target's segment frames (F, 16, 4, 4) for the source's world pose (F frames), and
    the retargeted fingertips (F, 5, 3), metres (thesis 5.4.1: the source's own)."""
    retargeted = retarget_pose(pose, source, target.anatomy)
    segments = forward_kinematics(target.anatomy, retargeted)
    tips = keypoints_from_segments(target.anatomy, segments)[..., TIP_KEYPOINTS, :]
    return segments, tips


def wished_bone_poses(segments: np.ndarray, rest_segments: np.ndarray, world: np.ndarray,
                      bone_rest: np.ndarray) -> np.ndarray:
    """Armature-space pose matrices (F, 16, 4, 4) of bones that move with their segments.

    segments : (F, 16, 4, 4) wished segment frames, world
    rest_segments : (16, 4, 4) the segment frames of the rig's rest pose, world
    world : (4, 4) the armature object's world matrix (similarity)
    bone_rest : (16, 4, 4) each segment's bone rest matrix (``Bone.matrix_local``)

    P_s = W^-1 (S_s S0_s^-1) W B_s: the world motion of the segment from its
    rest frame, seen in armature space, applied to the bone's rest matrix.
    Rigid whatever the bone's roll and axes, and whatever W's scale.
    """
    motion = segments @ invert_transform(rest_segments)  # (F, 16, 4, 4) rigid, world
    w = np.asarray(world, dtype=float)
    return np.linalg.inv(w) @ motion @ w @ np.asarray(bone_rest, dtype=float)


def solve_order(anchor_parent: np.ndarray) -> list[int]:
    """Segment indices with every anchor parent before its children."""
    parent = [int(p) for p in anchor_parent]
    order, done = [], set()
    while len(order) < len(parent):
        ready = [s for s in range(len(parent)) if s not in done and (parent[s] < 0 or parent[s] in done)]
        if not ready:
            raise InvalidInputError("the mapped bones' parents form a loop")
        order.extend(ready)
        done.update(ready)
    return order


@dataclass
class BoneSolution:
    """Result of :func:`solve_bases`.

    basis : (F, 16, 4, 4) each bone's ``matrix_basis`` to key
    poses : (F, 16, 4, 4) the armature-space pose matrices these bases give
    dropped : (F, 16) the length of the location that could not be keyed per bone
        (armature units: metres times the armature object's scale)
    """

    basis: np.ndarray
    poses: np.ndarray
    dropped: np.ndarray


def solve_bases(wished: np.ndarray, anchor_parent: np.ndarray, links: np.ndarray,
                keep_location: np.ndarray, palm: int = 0) -> BoneSolution:
    """Bases that put each mapped bone at its wished armature-space pose.

    wished : (F, 16, 4, 4) wished pose matrices (armature space)
    anchor_parent : (16,) int, the nearest mapped ancestor of each bone, -1 for none
    links : (16, 4, 4) with a mapped ancestor m, the constant ``C_s`` of
        ``anchor = P_m C_s``; without one, the fixed anchor itself
    keep_location : (16,) bool, whether the basis may translate
    palm : the index of the hand bone: where its location is not kept, every
        other bone's wished pose is carried by the palm's actual motion, so
        the hand keeps its shape around the wrist the arm puts it at

    A bone's anchor uses the *actual* poses of its ancestors (not their
    wished ones), so a dropped location never accumulates down a finger.
    """
    wished = np.array(wished, dtype=float)
    n_frames = wished.shape[0]
    basis = np.empty_like(wished)
    poses = np.empty_like(wished)
    dropped = np.zeros((n_frames, len(links)))
    keep = np.asarray(keep_location, dtype=bool)
    anchor_parent = np.asarray(anchor_parent)
    for s in solve_order(anchor_parent):
        m = int(anchor_parent[s])
        anchor = poses[:, m] @ links[s] if m >= 0 else np.broadcast_to(links[s], (n_frames, 4, 4))
        b = np.linalg.inv(anchor) @ wished[:, s]
        if not keep[s]:
            dropped[:, s] = np.linalg.norm(b[:, :3, 3], axis=-1)
            b[:, :3, 3] = 0.0
        basis[:, s] = b
        poses[:, s] = anchor @ b
        if s == palm and not keep[s]:
            carry = poses[:, s] @ invert_transform(wished[:, s])  # (F, 4, 4) rigid, armature space
            others = [t for t in range(len(links)) if t != s]
            wished[:, others] = carry[:, None] @ wished[:, others]
    return BoneSolution(basis, poses, dropped)


def fingertips_of(poses: np.ndarray, world: np.ndarray, bone_rest: np.ndarray,
                  rest_tips: np.ndarray) -> np.ndarray:
    """(F, 5, 3) world fingertips of a posed rig.

    poses : (F, 16, 4, 4) bone pose matrices (armature space)
    bone_rest : (16, 4, 4) rest matrices; rest_tips : (5, 3) armature-space
    fingertips of the rest pose (each moves with its finger's last bone)
    """
    distal = FINGER_SEGMENTS[:, 2]
    local = np.einsum("fij,fj->fi", np.linalg.inv(bone_rest[distal]),
                      np.c_[rest_tips, np.ones(5)])  # (5, 4) in the distal bones' frames
    arm = np.einsum("Ffij,fj->Ffi", poses[:, distal], local)
    return np.einsum("ij,Ffj->Ffi", np.asarray(world, dtype=float), arm)[..., :3]


__all__ = ["similarity_parts", "pose_in_world", "RigHand", "fit_rig_hand",
           "retarget_segments", "wished_bone_poses", "solve_order", "solve_bases", "BoneSolution",
           "fingertips_of"]
