"""File > Import > HOI Recording (.mcap): a thin operator over hoi_addon.recording_import.

Reading the recording (every frame once, streamed) is a job with progress
(console in the background, progress bar and Esc in the UI); the scene is
built only when the whole file has been read, so a bad or cancelled import
leaves the scene exactly as it was.
"""

import os

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..hoi_addon.recording_import import build_import, read_recording_job
from ..hoi_addon.runner import FileJobMixin
from .polls import object_mode_scene


class HOI_OT_import_recording(FileJobMixin, bpy.types.Operator, ImportHelper):
    """Import a HOI recording (.mcap): camera, streamed depth point cloud, keyed object and animated hand in one new collection"""

    bl_idname = "hoi.import_recording"
    bl_label = "Import HOI Recording"
    bl_options = {'REGISTER', 'UNDO'}

    job_name = "HOI import"
    filename_ext = ".mcap"
    filter_glob: StringProperty(default="*.mcap", options={'HIDDEN'})

    object_mesh: StringProperty(
        name="Object Mesh", subtype='FILE_PATH', default="",
        description="A PLY or OBJ mesh of the object (object frame, metres) instead of the "
                    "recording's object.ply attachment")
    import_object: BoolProperty(name="Object", default=True,
                                description="Import the object with its keyed pose and articulation")
    import_hand: BoolProperty(name="Hand", default=True,
                              description="Build the hand rig and animate it from /hand/*")
    point_stride: IntProperty(name="Point Stride", default=1, min=1, max=16,
                              description="Show every n-th depth pixel in x and y (1: all)")

    @classmethod
    def poll(cls, context):
        return object_mode_scene(cls, context, "import a recording")

    def make_job(self, context):
        return read_recording_job(self.filepath, object_mesh_path=self.object_mesh or None,
                                  with_object_mesh=self.import_object)

    def finish(self, context, plan):
        summary = build_import(context, plan, import_hand=self.import_hand,
                               import_object=self.import_object, point_stride=self.point_stride)
        for warning in summary["warnings"]:
            self.report({'WARNING'}, warning)
        parts = [f"camera {summary['camera']!r}", f"{summary['point_count']} depth points"]
        if summary["object"]:
            parts.append(f"object {summary['object']!r}")
        if summary["hand"]:
            parts.append(f"hand {summary['hand']!r}")
        first, last = summary["frames"]
        self.report({'INFO'}, f"Imported {os.path.basename(plan.path)} into collection "
                              f"{summary['collection']!r}: " + ", ".join(parts)
                              + f"; frames {first}-{last}")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_import_recording,))
