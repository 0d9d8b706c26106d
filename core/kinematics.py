"""Forward and inverse kinematics of the 16-segment hand, soft joint limits, mirroring.

A hand pose is the palm's pose, one (flex, abd, twist) triple per joint and,
optionally, a small offset of each finger's root from its attachment on the
palm. The offsets carry the gaps that the tracker's soft proximity
constraints allow (thesis 4.2.3, 4.3.3) and that retargeting leaves between
palm and fingers (5.4.1); they are zero for a closed kinematic chain.

Forward kinematics (the synthetic hand's skeleton of thesis 3.5.2, in the
segment frames of shared/spec/hand-model.md):

    T_palm = palm pose
    T_s    = T_parent(s) @ Offset_s @ L_s @ Rot(angles_s),  Rot = Rx(flex) Rz(abd) Ry(twist)

with L_s the rest transform of segment s in its parent's frame and Offset_s
a translation in the palm frame (roots only). The inverse recovers palm pose,
angles and root offsets from 16 segment poses; it is exact for poses made by
the forward map, and for the tracker's independent segment poses it keeps
every relative orientation (positions of non-root segments then follow the
chain).

Soft limits (thesis 4.3.3, figure 4.8): inside a joint's range the
probability is 1, outside it falls off as a Gaussian of the distance to the
range with sigma 10 degrees; the penalty is its negative logarithm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .anatomy import Anatomy
from .errors import InvalidInputError
from .handmodel import (
    N_JOINTS, N_SEGMENTS, ROOT_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_PARENT,
    SOFT_LIMIT_SIGMA_DEG, TIP_KEYPOINTS, FINGER_SEGMENTS, joint_limits_deg,
)
from .transforms import decompose_joint_rotation, invert_transform, joint_rotation, transform_points

_MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])


@dataclass
class HandPose:
    """A pose of one hand, optionally over F frames (leading axis).

    palm : (..., 4, 4) palm-to-world (or camera, object) transform, metres
    angles : (..., 15, 3) radians, (flex, abd, twist) per joint in JOINT_NAMES order
    root_offsets : (..., 5, 3) metres in the palm frame, per finger root
        (thumb_mc, index_pp, ..., little_pp); zeros for a closed chain
    """

    palm: np.ndarray
    angles: np.ndarray
    root_offsets: np.ndarray = field(default=None)

    def __post_init__(self):
        self.palm = np.asarray(self.palm, dtype=float)
        self.angles = np.asarray(self.angles, dtype=float)
        if self.palm.shape[-2:] != (4, 4):
            raise InvalidInputError(f"palm pose must be (..., 4, 4), not {self.palm.shape}")
        if self.angles.shape[-2:] != (N_JOINTS, 3):
            raise InvalidInputError(f"joint angles must be (..., 15, 3), not {self.angles.shape}")
        lead = self.angles.shape[:-2]
        if self.palm.shape[:-2] != lead:
            raise InvalidInputError(
                f"palm poses {self.palm.shape[:-2]} and joint angles {lead} cover different frames")
        if self.root_offsets is None:
            self.root_offsets = np.zeros(lead + (5, 3))
        self.root_offsets = np.asarray(self.root_offsets, dtype=float)
        if self.root_offsets.shape != lead + (5, 3):
            raise InvalidInputError(f"root offsets must be {lead + (5, 3)}, not {self.root_offsets.shape}")

    @classmethod
    def rest(cls, frames: int | None = None) -> "HandPose":
        """The flat rest pose at the origin (one pose, or ``frames`` copies)."""
        lead = () if frames is None else (frames,)
        return cls(np.broadcast_to(np.eye(4), lead + (4, 4)).copy(), np.zeros(lead + (N_JOINTS, 3)))

    def __len__(self) -> int:
        if self.angles.ndim < 3:
            raise TypeError("a single HandPose has no length")
        return self.angles.shape[0]

    def __getitem__(self, index) -> "HandPose":
        return HandPose(self.palm[index], self.angles[index], self.root_offsets[index])


def forward_kinematics(anatomy: Anatomy, pose: HandPose) -> np.ndarray:
    """Segment poses of ``pose``: (..., 16, 4, 4) segment-to-world transforms."""
    lead = pose.angles.shape[:-2]
    local = np.broadcast_to(anatomy.rest_local, lead + (N_SEGMENTS, 4, 4)).copy()
    local[..., 1:, :3, :3] = local[..., 1:, :3, :3] @ joint_rotation(pose.angles)
    # root offsets are translations in the palm frame, i.e. in the roots' parent frame
    for i, s in enumerate(ROOT_SEGMENTS):
        local[..., s, :3, 3] += pose.root_offsets[..., i, :]
    out = np.empty(lead + (N_SEGMENTS, 4, 4))
    out[..., 0, :, :] = pose.palm
    for s in range(1, N_SEGMENTS):  # parents precede children in segment order
        out[..., s, :, :] = out[..., SEGMENT_PARENT[s], :, :] @ local[..., s, :, :]
    return out


def inverse_kinematics(anatomy: Anatomy, segment_poses: np.ndarray) -> HandPose:
    """(..., 16, 4, 4) segment poses -> HandPose (palm, angles, root offsets)."""
    poses = np.asarray(segment_poses, dtype=float)
    if poses.shape[-3:] != (N_SEGMENTS, 4, 4):
        raise InvalidInputError(f"segment poses must be (..., 16, 4, 4), not {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InvalidInputError("segment poses contain NaN or infinite values")
    parent_rot = poses[..., SEGMENT_PARENT[1:], :3, :3] @ anatomy.rest_local[1:, :3, :3]
    relative = np.swapaxes(parent_rot, -1, -2) @ poses[..., 1:, :3, :3]
    angles = decompose_joint_rotation(relative)
    palm = poses[..., 0, :, :]
    roots = poses[..., :3, 3][..., ROOT_SEGMENTS, :]  # (..., 5, 3)
    roots_in_palm = transform_points(invert_transform(palm), roots)
    offsets = roots_in_palm - anatomy.rest_local[ROOT_SEGMENTS, :3, 3]
    return HandPose(palm.copy(), angles, offsets)


def keypoints_from_segments(anatomy: Anatomy, segment_poses: np.ndarray) -> np.ndarray:
    """(..., 16, 4, 4) segment poses -> (..., 21, 3) keypoints, metres.

    Every keypoint is the origin of the segment it starts (the wrist the
    palm's); each fingertip lies at its distal phalanx's length along +Y.
    """
    poses = np.asarray(segment_poses, dtype=float)
    keypoints = np.empty(poses.shape[:-3] + (21, 3))
    origins = poses[..., :3, 3]  # (..., 16, 3)
    keypoints[..., SEGMENT_KEYPOINTS[:, 0], :] = origins
    distal = FINGER_SEGMENTS[:, 2]
    lengths = anatomy.segment_lengths[distal]
    keypoints[..., TIP_KEYPOINTS, :] = (origins[..., distal, :]
                                        + poses[..., :3, 1][..., distal, :] * lengths[:, None])
    return keypoints


def pose_keypoints(anatomy: Anatomy, pose: HandPose) -> np.ndarray:
    """(..., 21, 3) keypoints of a pose (forward kinematics, then keypoints)."""
    return keypoints_from_segments(anatomy, forward_kinematics(anatomy, pose))


# -- soft joint limits ---------------------------------------------------------------
def limit_excess(angles: np.ndarray, side: str = "right") -> np.ndarray:
    """(..., 15, 3) radians -> (..., 15, 3) radians outside the soft range (0 inside)."""
    limits = np.radians(joint_limits_deg(side))
    angles = np.asarray(angles, dtype=float)
    return np.maximum(limits[..., 0] - angles, 0.0) + np.maximum(angles - limits[..., 1], 0.0)


def limit_probability(angles: np.ndarray, side: str = "right",
                      sigma_deg: float = SOFT_LIMIT_SIGMA_DEG) -> np.ndarray:
    """(..., 15, 3) -> (..., 15, 3) in (0, 1]: 1 inside the range, Gaussian fall-off outside."""
    excess = limit_excess(angles, side)
    return np.exp(-0.5 * (excess / np.radians(sigma_deg)) ** 2)


def limit_penalty(angles: np.ndarray, side: str = "right",
                  sigma_deg: float = SOFT_LIMIT_SIGMA_DEG) -> np.ndarray:
    """(..., 15, 3) -> (...,) the soft-limit penalty: -log of the product of probabilities."""
    excess = limit_excess(angles, side)
    return 0.5 * np.sum((excess / np.radians(sigma_deg)) ** 2, axis=(-2, -1))


# -- mirroring ------------------------------------------------------------------------
def mirror_angles(angles: np.ndarray) -> np.ndarray:
    """Joint angles of the mirror image: flexion kept, abduction and twist negated."""
    return np.asarray(angles, dtype=float) * np.array([1.0, -1.0, -1.0])


def mirror_pose(pose: HandPose) -> HandPose:
    """The mirror image of a pose across the world's YZ plane (x -> -x).

    A right hand's pose becomes the matching left hand's pose for the
    mirrored anatomy (Anatomy.mirrored) and vice versa: segment frames map
    as F -> M F D with M the world mirror and D = diag(-1, 1, 1) keeping them
    right-handed, which negates abduction and twist and keeps flexion.
    """
    palm = _MIRROR @ pose.palm @ _MIRROR
    offsets = pose.root_offsets * np.array([-1.0, 1.0, 1.0])
    return HandPose(palm, mirror_angles(pose.angles), offsets)
