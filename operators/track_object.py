"""Track Object (``hoi.track_object``): the active mesh's 6D pose per frame of an imported recording,
keyed as a new Action (thesis 3.3 and 5.3: ICP of the mesh to each frame's non-skin depth points).

The active object is the object's mesh (an imported scan, or the object of a recording import)
in its own object frame; the scene holds an imported recording (File > Import > HOI
Recording), whose camera places the result: the tracked pose P (object -> camera) of recording
frame i is keyed on scene frame ``hoi_recording_frame_start + i`` as the world pose
``world_from_opencv(camera) @ P``, so the mesh lies on the depth points (see
``hoi_addon.object_tracking``). The tracker is ``core.objecttracking.track_recording`` (what
``hoi track-object`` runs), starting from the recording's first ``/object/pose`` if it has one,
else from a global registration, or from where the artist placed the mesh (From Placement).

The keys are a NEW Action ``HOI_<object>_tracked_<n>``; the object's previous Action is kept
(fake user). From a button the settings are asked in a dialog and the job runs modally with a
progress bar; Esc keys the frames tracked so far. In ``--background`` and from scripts it runs
synchronously with console progress. Frames where the object was lost are not keyed (reported).
"""

import os

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..core.errors import InvalidInputError, SceneError
from ..hoi_addon.actions import ACTION_PREFIX, free_action_name
from ..hoi_addon.object_tracking import (
    check_unparented, choose_recording, key_object_poses, mesh_object_problem, object_mesh, pose_in_camera,
    recordings_problem,
)
from ..hoi_addon.preferences import apply_thread_preference
from ..hoi_addon.runner import DialogJobMixin
from .polls import mode_and_problem


def _track_problem(context):
    """Why the active object cannot be tracked in this scene, or None."""
    return mesh_object_problem(context.active_object, "track") or recordings_problem(context.scene)


class HOI_OT_track_object(DialogJobMixin, bpy.types.Operator):
    """Track the active mesh's pose in every frame of the scene's imported recording (ICP on the depth points) and key it as a new Action on the object (Esc keeps the frames done)"""

    bl_idname = "hoi.track_object"
    bl_label = "Track Object"
    bl_options = {'REGISTER', 'UNDO'}

    job_name = "HOI track object"
    dialog_confirm = "Track"

    recording: StringProperty(
        name="Recording", subtype='FILE_PATH', default="",
        description="The imported recording (.mcap) to track in; empty: the scene's only imported recording")
    start_frame: IntProperty(name="Start", default=0, min=0,
                             description="First recording frame to track (0 is the recording's first frame)")
    end_frame: IntProperty(name="End", default=-1, min=-1,
                           description="Last recording frame to track (included); -1: the recording's last frame")
    from_placement: BoolProperty(
        name="From Placement", default=False,
        description="Start from where the mesh is placed now (over the first tracked frame's points) instead of "
                    "the recording's /object/pose or a global registration")
    use_skin: BoolProperty(name="Remove Skin", default=True,
                           description="Leave skin-coloured depth points out of the fit (the hand)")

    _sink = None
    _obj_name = None
    _recording = None
    _start = 0

    @classmethod
    def poll(cls, context):
        return mode_and_problem(cls, context, "switch to Object Mode to track an object", _track_problem)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "recording")
        col = layout.column(align=True)
        col.prop(self, "start_frame", text="Recording Frames Start")
        col.prop(self, "end_frame", text="End")
        layout.prop(self, "from_placement")
        layout.prop(self, "use_skin")

    # -- the job ---------------------------------------------------------------------------
    def make_job(self, context):
        from ..core.objecttracking import track_recording

        obj = context.active_object
        problem = mesh_object_problem(obj, "track")
        if problem is not None:
            raise SceneError(problem)
        check_unparented(obj, "tracking")
        if 0 <= self.end_frame < self.start_frame:
            raise InvalidInputError(f"recording frames {self.start_frame}-{self.end_frame}: the end comes "
                                    "before the start")
        recording = choose_recording(context.scene, self.recording)
        vertices, faces = object_mesh(obj)
        first_pose = pose_in_camera(obj, recording) if self.from_placement else None
        self._obj_name, self._recording, self._start = obj.name, recording, int(self.start_frame)
        self._sink = []
        apply_thread_preference(context)
        stop = None if self.end_frame < 0 else int(self.end_frame) + 1
        return track_recording(recording.path, {obj.name: (vertices, faces)}, use_skin=self.use_skin,
                               start=self._start, stop=stop, sink=self._sink, first_pose=first_pose,
                               source=f"{os.path.basename(recording.path)} (object {obj.name!r})")

    def finish(self, context, result):
        rows = [(p, s, a, m) for p, s, a, m in zip(result.poses, result.states, result.articulation,
                                                   result.methods)]
        for warning in result.warnings:
            self.report({'WARNING'}, str(warning))
        return self._apply(context, rows, cancelled=False)

    def finish_cancelled(self, context):
        if not self._sink:
            self.report({'INFO'}, "No frame was tracked before cancelling; the object is unchanged")
            return {'CANCELLED'}
        return self._apply(context, list(self._sink), cancelled=True)

    def cleanup(self, context):
        self._sink = None

    def _apply(self, context, rows, cancelled):
        obj = bpy.data.objects.get(self._obj_name) if self._obj_name else None
        if obj is None or obj.type != 'MESH':
            raise SceneError(f"object {self._obj_name!r} is gone; the tracked motion was not written")
        poses = np.array([r[0] for r in rows], dtype=float).reshape(-1, 4, 4)
        methods = [r[3] for r in rows]
        found = np.all(np.isfinite(poses.reshape(len(poses), -1)), axis=1)
        name = os.path.basename(self._recording.path)
        if not found.any():
            self.report({'WARNING'}, f"{name}: the object was found in no frame; {obj.name!r} is unchanged")
            return {'CANCELLED'}
        indices = self._start + np.flatnonzero(found)      # recording frames
        frames = self._recording.frame_start + indices      # scene frames
        world = self._recording.world_from_opencv()[None] @ poses[found]
        previous = obj.animation_data.action.name if obj.animation_data and obj.animation_data.action else None
        action = key_object_poses(obj, frames, world, free_action_name(f"{ACTION_PREFIX}{obj.name}_tracked"))
        lost = int((~found).sum())
        held = sum(m == "held" for m in methods)
        done = len(rows)
        what = (f"Kept the {done} frame{'s' * (done != 1)} tracked before cancelling" if cancelled
                else f"Tracked {done} frame{'s' * (done != 1)}")
        extra = []
        if lost:
            extra.append(f"{lost} lost (not keyed)")
        if held:
            extra.append(f"{held} held at the predicted pose")
        kept = f"; the previous action {previous!r} is kept" if previous else ""
        self.report({'INFO'}, f"{what} of {name} (recording frames {self._start}-{self._start + done - 1}"
                              f"{', ' + ', '.join(extra) if extra else ''}): new action {action.name!r} on "
                              f"{obj.name!r}, scene frames {int(frames[0])}-{int(frames[-1])}{kept}")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_track_object,))
