"""The scene side of hand tracking: which rig can be tracked, where its recording's frames lie
in the scene, and the tracked motion as a pose of the rig's own anatomy (``hoi.track_hand``)."""

import os

import numpy as np

from ..core.errors import InvalidInputError, SceneError
from .pointcloud import PROP_FRAME_START, PROP_RECORDING, resolve_path
from .rig import is_hoi_hand

#: the scene frame of recording frame 0 for a rig without ``hoi_recording_frame_start``
DEFAULT_FRAME_START = 1


def trackable_problem(obj) -> str | None:
    """Why ``obj`` cannot be tracked (a sentence for the poll message), or None when it can."""
    if obj is None:
        return "select the hand rig of an imported recording"
    if not is_hoi_hand(obj):
        return f"the active object {obj.name!r} is not a HOI hand (select the rig of an imported recording)"
    stored = obj.get(PROP_RECORDING)
    if not isinstance(stored, str) or not stored:
        return (f"hand {obj.name!r} has no recording to track (import one with File > Import > "
                "HOI Recording)")
    path = resolve_path(stored)
    if not os.path.isfile(path):
        return f"hand {obj.name!r}: its recording {path} does not exist"
    return None


def recording_frame_start(rig) -> int:
    """The scene frame showing recording frame 0 for ``rig``."""
    value = rig.get(PROP_FRAME_START, DEFAULT_FRAME_START)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
        raise SceneError(f"hand {rig.name!r}: custom property {PROP_FRAME_START!r} must be a whole "
                         f"frame number, not {value!r}")
    return int(value)


def tracked_pose(anatomy, result):
    """(HandPose for ``anatomy`` with leading axis F, (F,) recording frames) of a HandTrackResult.

    Palm pose (camera frame) and joint angles from the tracked segment poses
    with ``anatomy``'s rest frames; zero root offsets (the rig's own roots).
    """
    from ..core.kinematics import HandPose, inverse_kinematics

    frames = np.asarray(result.frames, dtype=int)
    if len(frames) > 1 and np.any(np.diff(frames) != 1):
        raise InvalidInputError(f"the tracked frames {frames.tolist()} are not consecutive; "
                                "they cannot be keyed as one Action")
    ik = inverse_kinematics(anatomy, result.segment_array())
    return HandPose(ik.palm, ik.angles), frames


def _keyed_range(rig, action, frames, frame0: int) -> None:
    """Raise SceneError unless ``action`` keys ``rig``'s palm on or around every scene frame of
    ``frames`` (``frame0``: the scene frame of recording frame 0, for the message)."""
    from .actions import action_frames

    keyed = action_frames(rig, action)
    outside = [f for f in frames if not keyed[0] <= f <= keyed[-1]]
    if outside:
        raise SceneError(f"hand {rig.name!r}: its action {action.name!r} keys scene frames "
                         f"{keyed[0]:g}-{keyed[-1]:g}, not scene frame {outside[0]} (recording frame "
                         f"{outside[0] - frame0}, before Start); key the hand's pose there or start "
                         f"where its keys are")


def rig_resume(rig, start: int, frame0: int):
    """The ``core.handtracking.TrackResume`` of tracking ``rig``'s recording on from recording
    frame ``start`` at the rig's own pose: its anatomy and its Action's poses on the scene frames
    of recording frames start - 2 and start - 1 (``frame0`` the scene frame of recording frame 0;
    armature space is the recording's camera frame). Start 1 has no velocity (one frame before)."""
    from ..core.handtracking import TrackResume
    from ..core.kinematics import forward_kinematics
    from .actions import read_pose_action
    from .rig import anatomy_of

    if start < 1:
        raise InvalidInputError(f"hand {rig.name!r}: going on from the rig's pose needs the frame before "
                                f"Start; set Start to recording frame 1 or later")
    anim = rig.animation_data
    action = anim.action if anim is not None else None
    if action is None:
        raise SceneError(f"hand {rig.name!r} has no Action to go on from; track it first, or key its "
                         f"pose on the two frames before Start")
    recording_frames = [f for f in (start - 2, start - 1) if f >= 0]
    scene_frames = [frame0 + f for f in recording_frames]
    _keyed_range(rig, action, scene_frames, frame0)
    anatomy = anatomy_of(rig)
    segments = forward_kinematics(anatomy, read_pose_action(rig, action, frames=scene_frames))
    previous = segments[0] if len(scene_frames) == 2 else None
    return TrackResume(anatomy, previous, segments[-1])


def merged_pose(rig, action, tracked, first: int):
    """(HandPose, first scene frame): ``action``'s keyed frames before and after the tracked
    scene frames ``first`` .. ``first`` + len(tracked) - 1 around the HandPose ``tracked``, so
    a resumed tracking's new Action keeps what came before Start and after End."""
    from ..core.kinematics import HandPose
    from .actions import action_frames, read_pose_action

    keyed = action_frames(rig, action)
    lo, hi = int(np.ceil(keyed[0] - 1e-6)), int(np.floor(keyed[-1] + 1e-6))
    last = first + len(tracked) - 1
    before = list(range(lo, first))
    after = list(range(last + 1, hi + 1))
    parts = []
    if before:
        parts.append(read_pose_action(rig, action, frames=before))
    parts.append(tracked)
    if after:
        parts.append(read_pose_action(rig, action, frames=after))
    pose = HandPose(np.concatenate([p.palm for p in parts]), np.concatenate([p.angles for p in parts]),
                    np.concatenate([p.root_offsets for p in parts]))
    return pose, (before[0] if before else first)
