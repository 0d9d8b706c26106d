"""Track Hand (``hoi.track_hand``): track the hand of the active rig's recording into a new Action.

The active object must be a HOI hand imported with a recording (File >
Import > HOI Recording): it carries the recording's path (``hoi_recording``)
and the scene frame of the recording's frame 0 (``hoi_recording_frame_start``;
1 for rigs imported before that property existed, the import's mapping), and
its armature space is the recording's OpenCV camera frame.

The tracker (``core.handtracking.track_recording``) is a job: from a button
it asks for its settings in a dialog, then runs modally with a progress bar
and Esc to cancel, keeping the frames tracked before Esc; in ``blender
--background``, from scripts (``bpy.ops.hoi.track_hand(...)``) and on a redo
from Adjust Last Operation it runs synchronously and prints progress.

The tracked segment poses, smoothed over time (Smoothing, in frames:
``HandTrackSettings.smooth_frames``; the frames kept after Esc as well),
become a HandPose for the rig's OWN anatomy
(``core.kinematics.inverse_kinematics`` with the rig's anatomy): the palm
pose and the joint angles, so every bone takes its tracked segment's
orientation; root offsets are not keyed (the fingers stay on the rig's own
roots; the tracker's per-segment gaps are not shown). The pose is keyed as
a NEW Action, recording frame i on scene frame
``hoi_recording_frame_start + i``; the rig's previous Action is kept (fake
user). A tracker error is reported and changes nothing.

Start From: the recording's /hand/keypoints of the Start frame (a first
tracking), or the rig's pose: its Action's poses on the two scene frames
before Start with the rig's anatomy (``hoi_addon.tracking.rig_resume``,
``core.handtracking.TrackResume``), to go on after the animator corrected
the frames where tracking went wrong. Then the new Action also keeps the
old Action's frames before Start and after End (``merged_pose``), so it is
the whole corrected motion, and the old Action is kept as well.
"""

import os

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from ..core.errors import InvalidInputError, SceneError
from ..hoi_addon.actions import ACTION_PREFIX, free_action_name, write_pose_action
from ..hoi_addon.pointcloud import PROP_RECORDING, resolve_path
from ..hoi_addon.preferences import apply_thread_preference, fill_from_preset
from ..hoi_addon.rig import anatomy_of, is_hoi_hand
from ..hoi_addon.step_pictures import report_pictures, write_tracking_error
from ..hoi_addon.runner import DialogJobMixin
from ..hoi_addon.tracking import (DEFAULT_FRAME_START, merged_pose, recording_frame_start, rig_resume,
                                  trackable_problem, tracked_pose)
from .polls import mode_and_problem

#: the properties whose defaults come from the quality preset (Edit > Preferences > Add-ons)
PRESET_PROPERTIES = {"samples": "track_samples", "levels": "track_levels"}


class HOI_OT_track_hand(DialogJobMixin, bpy.types.Operator):
    """Track the hand of the active rig's recording and key the tracked motion as a new Action on the rig (Esc keeps the frames done)"""

    bl_idname = "hoi.track_hand"
    bl_label = "Track Hand"
    bl_options = {'REGISTER', 'UNDO'}

    job_name = "HOI track"
    dialog_confirm = "Track"

    samples: IntProperty(name="Samples", default=64, min=1, soft_max=512,
                         description="Pose samples per hand segment and level (more: slower, steadier); "
                                     "unless set, the quality preset's (Final 64, Draft 32)")
    levels: IntProperty(name="Levels", default=15, min=1, soft_max=20,
                        description="Levels of sampling and inference per frame (the thesis uses 10); "
                                    "unless set, the quality preset's (Final 15, Draft 5)")
    start_frame: IntProperty(name="Start", default=0, min=0,
                             description="First recording frame to track (0 is the recording's first "
                                         "frame); it needs /hand/keypoints to start from")
    end_frame: IntProperty(name="End", default=-1, min=-1,
                           description="Last recording frame to track (included); -1: the recording's "
                                       "last frame")
    start_from: EnumProperty(
        name="Start From",
        items=(('KEYPOINTS', "Recording's Keypoints",
                "Fit the hand to the recording's /hand/keypoints of the Start frame (a first tracking)"),
               ('RIG', "Rig's Pose",
                "Go on from the rig's pose on the two frames before Start (e.g. after correcting a frame "
                "where tracking went wrong); the new Action keeps the rig's keys before Start and after End")),
        default='KEYPOINTS')
    backward_pass: BoolProperty(name="Second Pass Backward", default=False,
                                description="Track the frames once more from the last to the first, "
                                            "each predicted from the middle of its neighbours: less lag "
                                            "and jitter on fast motion, about 1.5 times the time (Esc "
                                            "during it keeps the whole first pass)")
    smoothing: FloatProperty(name="Smoothing", default=1.0, min=0.0, soft_max=3.0, precision=1,
                             description="Smooth the tracked motion over time: a Gaussian of this many "
                                         "frames (1: takes out the frame-to-frame jitter, keeps a "
                                         "closing fist; 0: the poses as estimated)")
    stride: IntProperty(name="Pixel Stride", default=1, min=1, max=8,
                        description="Compare every n-th depth pixel in x and y (2 is about four times "
                                    "faster)")

    _sink = None
    _resumed_action = None
    _rig_name = None
    _path = None
    _frame0 = DEFAULT_FRAME_START

    @classmethod
    def poll(cls, context):
        return mode_and_problem(cls, context, "switch to Object or Pose Mode to track the hand",
                                lambda c: trackable_problem(c.active_object), modes=('OBJECT', 'POSE'),
                                need_scene=False)

    def prepare_dialog(self, context):
        fill_from_preset(self, PRESET_PROPERTIES, context)  # the dialog shows the preset's values

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        col = layout.column(align=True)
        col.prop(self, "samples")
        col.prop(self, "levels")
        col = layout.column(align=True)
        col.prop(self, "start_frame", text="Recording Frames Start")
        col.prop(self, "end_frame", text="End")
        layout.prop(self, "start_from")
        layout.prop(self, "backward_pass")
        layout.prop(self, "smoothing")
        layout.prop(self, "stride")

    # -- the job ---------------------------------------------------------------------------
    def make_job(self, context):
        from ..core import handtracking

        rig = context.active_object
        problem = trackable_problem(rig)
        if problem is not None:
            raise SceneError(problem)
        anatomy_of(rig)  # a malformed rig is refused before tracking
        self._frame0 = recording_frame_start(rig)
        if 0 <= self.end_frame < self.start_frame:
            raise InvalidInputError(f"recording frames {self.start_frame}-{self.end_frame}: the end "
                                    "comes before the start")
        resume = None
        self._resumed_action = None
        if self.start_from == 'RIG':
            resume = rig_resume(rig, int(self.start_frame), self._frame0)
            self._resumed_action = rig.animation_data.action.name
        fill_from_preset(self, PRESET_PROPERTIES, context)
        apply_thread_preference(context)
        samples = int(self.samples)
        settings = handtracking.HandTrackSettings(
            samples=samples, levels=int(self.levels), stride=int(self.stride),
            passes=2 if self.backward_pass else 1, smooth_frames=float(self.smoothing),
            keep=min(handtracking.HandTrackSettings.keep, samples))
        self._rig_name = rig.name
        self._path = resolve_path(rig[PROP_RECORDING])
        self._sink = handtracking.HandTrackResult()
        stop = None if self.end_frame < 0 else int(self.end_frame) + 1
        return handtracking.track_recording(self._path, settings, start=int(self.start_frame), stop=stop,
                                            sink=self._sink, resume=resume)

    def finish(self, context, result):
        return self._apply(context, result, cancelled=False)

    def finish_cancelled(self, context):
        if self._sink is None or len(self._sink) == 0:
            self.report({'INFO'}, "No frame was tracked before cancelling; the hand is unchanged")
            return {'CANCELLED'}
        from ..core.handtracking import smooth_track

        # the job smooths what it tracked when it ends; stopped, it leaves that to us
        smooth_track(self._sink, float(self.smoothing))
        return self._apply(context, self._sink, cancelled=True)

    def cleanup(self, context):
        self._sink = None
        self._resumed_action = None

    def _apply(self, context, result, cancelled):
        rig = bpy.data.objects.get(self._rig_name) if self._rig_name else None
        if rig is None or not is_hoi_hand(rig):
            raise SceneError(f"hand {self._rig_name!r} is gone; the tracked motion was not written")
        for warning in getattr(result, "warnings", None) or ():
            self.report({'WARNING'}, str(warning))
        if len(result) == 0:
            self.report({'WARNING'}, f"{os.path.basename(self._path)}: no frame was tracked; "
                                     f"hand {rig.name!r} is unchanged")
            return {'CANCELLED'}
        pose, frames = tracked_pose(anatomy_of(rig), result)
        anim = rig.animation_data
        previous = anim.action.name if anim is not None and anim.action is not None else None
        first = self._frame0 + int(frames[0])
        keyed_from, merged = first, ""
        source = bpy.data.actions.get(self._resumed_action) if self._resumed_action else None
        if source is not None:          # going on from the rig's pose: keep its other frames
            pose, keyed_from = merged_pose(rig, source, pose, first)
            extra = len(pose) - len(frames)
            if extra:
                merged = f" (with {extra} frame{'s' * (extra != 1)} of {source.name!r} around them)"
        action = write_pose_action(rig, pose, frame_start=keyed_from,
                                   name=free_action_name(f"{ACTION_PREFIX}{rig.name}_tracked"))
        seconds = [float(s) for s in getattr(result, "seconds", None) or ()]
        per_frame = f"{np.mean(seconds):.2f} s a frame" if seconds else "time per frame unknown"
        count = len(frames)
        what = (f"Kept the {count} frame{'s' * (count != 1)} tracked before cancelling"
                if cancelled else f"Tracked {count} frame{'s' * (count != 1)}")
        kept = f"; the previous action {previous!r} is kept" if previous else ""
        self.report({'INFO'}, f"{what} (recording frames {frames[0]}-{frames[-1]} of "
                              f"{os.path.basename(self._path)}, {per_frame}): new action "
                              f"{action.name!r} on {rig.name!r}, scene frames {first}-{first + count - 1}"
                              f"{merged}{kept}")
        if bpy.data.filepath:
            report_pictures(self, "Tracking error curve", write_tracking_error, anatomy_of(rig), self._path, result)
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_track_hand,))
