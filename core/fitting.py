"""Anatomy and pose from the 21 keypoints of one frame (thesis 4.2.2).

The thesis initialises tracking by clicking the wrist, the trapezium, every
joint and every fingertip in the first frame; this gives the initial pose
and the length of every phalanx, which it then rectifies "with respect to
the anthropometric data of [Hamilton and Dunsmuir 2002]". Here the clicks are
the 21 keypoints of hand-model.md (from a recording's /hand/keypoints, a JSON
file, or a data set), and the procedure is:

1. the palm frame from wrist, middle_mcp and the index-little MCP line;
2. the palm's keypoints (wrist, thumb_cmc, MCPs) in that frame, as measured;
3. the phalanx lengths measured along each chain, rectified for the four
   fingers to Hamilton & Dunsmuir's proportions by the least-squares closest
   lengths (``anatomy.rectify_phalanges``); the thumb is kept as measured,
   the study covering only the fingers;
4. the rest pose: each finger laid out from its attachment along the default
   hand's rest directions (fingers together, see ``anatomy``);
5. the pose: the palm frame, and for each segment the flexion and abduction
   that turn its +Y onto the measured direction, twist 0 (keypoints do not
   observe twist).

For keypoints that already obey the proportions the fitted anatomy and pose
reproduce them exactly; otherwise the finger joints move by the rectification,
reported per keypoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anatomy import (
    DEFAULT_HAND_LENGTH, HAMILTON_DUNSMUIR_RATIO, Anatomy, build_rest_keypoints,
    default_anatomy, rectify_phalanges, rest_directions,
)
from .errors import InvalidInputError
from .handmodel import (
    ATTACHMENT_KEYPOINTS, FINGER_SEGMENTS, FINGERS, KEYPOINT_NAMES, N_JOINTS, N_KEYPOINTS,
    SEGMENT_KEYPOINTS, SEGMENT_PARENT, check_side, side_sign,
)
from .kinematics import HandPose, pose_keypoints
from .transforms import (
    frame_from_y_and_z_hint, invert_transform, joint_rotation, make_transform, transform_points,
)


@dataclass
class AnatomyFit:
    """Result of :func:`fit_anatomy`.

    anatomy : the fitted, rectified anatomy
    pose : the hand's pose in the keypoints' frame
    residual : (21,) metres, distance of each refitted keypoint from the input
    """

    anatomy: Anatomy
    pose: HandPose
    residual: np.ndarray


def palm_frame_from_keypoints(keypoints: np.ndarray, side: str = "right") -> np.ndarray:
    """(..., 21, 3) keypoints -> (..., 4, 4) palm pose (origin wrist, +Y to middle_mcp)."""
    kp = np.asarray(keypoints, dtype=float)
    y_axis = kp[..., 9, :] - kp[..., 0, :]
    z_hint = side_sign(side) * np.cross(kp[..., 5, :] - kp[..., 17, :], y_axis)
    return make_transform(frame_from_y_and_z_hint(y_axis, z_hint, "palm"), kp[..., 0, :])


def check_keypoints(keypoints, source: str = "keypoints") -> np.ndarray:
    """Validate one frame of keypoints: (21, 3) finite floats in metres."""
    try:
        kp = np.asarray(keypoints, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{source}: expected 21 points of 3 numbers (metres)") from None
    if kp.shape != (N_KEYPOINTS, 3):
        raise InvalidInputError(
            f"{source}: expected 21 keypoints of 3 coordinates in the order of "
            f"shared/spec/hand-model.md, got an array of shape {kp.shape}")
    if not np.all(np.isfinite(kp)):
        bad = sorted({KEYPOINT_NAMES[i] for i in np.argwhere(~np.isfinite(kp))[:, 0]})
        raise InvalidInputError(f"{source}: non-finite coordinates for {', '.join(bad)}")
    lengths = np.linalg.norm(kp[SEGMENT_KEYPOINTS[:, 1]] - kp[SEGMENT_KEYPOINTS[:, 0]], axis=1)
    if np.any(lengths < 1e-3):
        raise InvalidInputError(f"{source}: some consecutive keypoints coincide (a segment shorter than 1 mm)")
    span = lengths[0] + lengths[7:10].sum()  # wrist to middle fingertip along the bones
    if not 0.05 < span < 0.5:
        raise InvalidInputError(
            f"{source}: the hand measures {span:.3f} from wrist to middle fingertip; keypoints "
            "must be in metres (a hand is 0.1-0.25 m long)")
    return kp


def fit_anatomy(keypoints: np.ndarray, side: str = "right", rectify: bool = True,
                source: str = "keypoints") -> AnatomyFit:
    """Fit anatomy and pose to one frame of keypoints.

    keypoints : (21, 3) metres, any frame (camera, world), hand-model.md order
    side : which hand the keypoints show
    rectify : apply Hamilton & Dunsmuir's proportions to the four fingers
    """
    check_side(side)
    kp = check_keypoints(keypoints, source)
    palm_pose = palm_frame_from_keypoints(kp, side)
    local = transform_points(invert_transform(palm_pose), kp)

    lengths = np.empty((5, 3))
    for f, finger in enumerate(FINGERS):
        chain = SEGMENT_KEYPOINTS[FINGER_SEGMENTS[f]]
        lengths[f] = np.linalg.norm(local[chain[:, 1]] - local[chain[:, 0]], axis=1)
        if rectify and finger in HAMILTON_DUNSMUIR_RATIO:
            lengths[f] = rectify_phalanges(lengths[f], HAMILTON_DUNSMUIR_RATIO[finger])

    palm_points = local[np.concatenate([[0], ATTACHMENT_KEYPOINTS])]
    rest = build_rest_keypoints(palm_points, lengths, rest_directions(side))
    hand_length = np.linalg.norm(rest[12] - rest[0])
    thickness = default_anatomy(side).thickness * (hand_length / DEFAULT_HAND_LENGTH)
    anatomy = Anatomy(rest, thickness, side)

    angles = _angles_matching_directions(anatomy, local)
    pose = HandPose(palm_pose, angles)
    residual = np.linalg.norm(pose_keypoints(anatomy, pose) - kp, axis=-1)
    return AnatomyFit(anatomy, pose, residual)


def _angles_matching_directions(anatomy: Anatomy, local_keypoints: np.ndarray) -> np.ndarray:
    """Flexion and abduction (twist 0) that point each segment at its measured direction.

    local_keypoints : (21, 3) in the palm frame. Rx(f) Rz(a) e_y =
    (-sin a, cos a cos f, cos a sin f), so a = asin(-u_x), f = atan2(u_z, u_y)
    for the target direction u in the frame the rotation acts in.
    """
    angles = np.zeros((N_JOINTS, 3))
    rotations = np.empty((16, 3, 3))
    rotations[0] = np.eye(3)
    for s in range(1, 16):
        start, end = SEGMENT_KEYPOINTS[s]
        direction = local_keypoints[end] - local_keypoints[start]
        direction = direction / np.linalg.norm(direction)
        base = rotations[SEGMENT_PARENT[s]] @ anatomy.rest_local[s, :3, :3]
        u = base.T @ direction
        abd = np.arcsin(np.clip(-u[0], -1.0, 1.0))
        flex = np.arctan2(u[2], u[1])
        angles[s - 1] = (flex, abd, 0.0)
        rotations[s] = base @ joint_rotation(angles[s - 1])
    return angles
