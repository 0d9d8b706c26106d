"""Hand retargeting: a pose of one anatomy carried over to another (thesis 5.4.1).

"We preserve the positions of the finger tips in space and elongate or
shorten the finger segments, from farthest to closest to the palm,
respecting joint angles. After this, the proportions of the palm (i.e., the
relative positions of the attachment points of the four fingers and the
thumb) are set. Finger and palm adaptation may create gaps between the
fingers and the palm. We therefore apply the rigid motion to the palm that
minimizes these gaps."

Procedure, per frame:

1. the source pose's fingertips, by forward kinematics on the source anatomy;
2. the target's segment orientations: the source's palm orientation and
   joint angles through the target anatomy's rest frames;
3. each finger laid out backwards from its (kept) fingertip with the
   target's segment lengths along those orientations;
4. the palm placed by the least-squares rigid motion (Kabsch) that takes the
   target's five attachment points (thumb_cmc, MCPs) closest to the roots
   found in step 3. The finger segments keep their poses, so the fingertips
   stay where they were; the joints at the palm (TM, MCP) change by the palm's
   rotation, and the remaining gaps become the pose's root offsets.
"""

from __future__ import annotations


from .anatomy import Anatomy
from .errors import InvalidInputError
from .handmodel import ATTACHMENT_KEYPOINTS, FINGER_SEGMENTS, TIP_KEYPOINTS
from .kinematics import HandPose, forward_kinematics, inverse_kinematics, keypoints_from_segments
from .transforms import rigid_fit


def retarget_pose(pose: HandPose, source: Anatomy, target: Anatomy) -> HandPose:
    """Carry ``pose`` (of the ``source`` hand) over to the ``target`` hand.

    Works for one pose or F frames. Returns the target's pose; its fingertips
    equal the source's (up to rounding) and its root offsets hold the gaps
    between the fingers and the palm.
    """
    if source.side != target.side:
        raise InvalidInputError(
            f"cannot retarget a {source.side} hand onto a {target.side} hand; mirror it first")
    single = pose.angles.ndim == 2
    if single:
        pose = HandPose(pose.palm[None], pose.angles[None], pose.root_offsets[None])

    source_segments = forward_kinematics(source, pose)
    tips = keypoints_from_segments(source, source_segments)[:, TIP_KEYPOINTS]  # (F, 5, 3)
    # orientations from the target's rest frames, the source's palm orientation and angles
    oriented = forward_kinematics(target, HandPose(pose.palm, pose.angles))
    segments = oriented.copy()
    lengths = target.segment_lengths
    for f in range(5):
        point = tips[:, f]
        for s in FINGER_SEGMENTS[f][::-1]:  # from the tip toward the palm
            point = point - lengths[s] * oriented[:, s, :3, 1]
            segments[:, s, :3, 3] = point
    roots = segments[:, :, :3, 3][:, FINGER_SEGMENTS[:, 0]]  # (F, 5, 3)
    attachments = target.rest_keypoints[ATTACHMENT_KEYPOINTS]  # (5, 3) in the palm frame
    for i in range(len(segments)):
        segments[i, 0] = rigid_fit(attachments, roots[i])
    result = inverse_kinematics(target, segments)
    return result[0] if single else result
