"""File > Import > HOI Hand Animation (.fbx): a thin operator over hoi_addon.fbx_import.

Blender's FBX importer brings the file in, the hand's bones are found by the Rigify, Mixamo or Unreal
names (or the Bone Mapping file), and a new HOI hand with a new Action carries the motion; what the
importer brought in is removed again unless Keep Character (the armatures and the meshes they deform)
or Keep Objects (the other objects, e.g. the cup the hand holds) is on. One undo step takes it all back. The reading is a job with console progress; it runs
synchronously (a few hundred frames read in about a second).
"""

import os

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..hoi_addon.fbx_import import iter_import_fbx_animation
from ..hoi_addon.foreign_rig import load_mapping
from ..hoi_addon.runner import ModalJobMixin
from .polls import object_mode_scene

SIDE_ITEMS = (
    ('AUTO', "Automatic", "The hand the file has (a file with both hands asks which)"),
    ('RIGHT', "Right", "The right hand"),
    ('LEFT', "Left", "The left hand"),
    ('BOTH', "Both", "Both hands, one HOI hand each"),
)

HOW_TO_MAP = ("give a bone mapping: a JSON file {\"palm\": \"<their hand bone>\", \"thumb_mc\": ..., "
              "\"little_dp\": ...} naming their bone for each of our 16 segments, as the Bone Mapping "
              "of File > Import > HOI Hand Animation (hoi fbx-import --mapping)")


class HOI_OT_import_fbx_animation(ModalJobMixin, bpy.types.Operator, ImportHelper):
    """Import a hand animation from FBX (Mixamo, Unreal, Rigify or mapped bones) as a new HOI hand with a new Action"""

    bl_idname = "hoi.import_fbx_animation"
    bl_label = "Import HOI Hand Animation"
    bl_options = {'REGISTER', 'UNDO'}

    job_name = "HOI FBX import"
    filename_ext = ".fbx"
    filter_glob: StringProperty(default="*.fbx", options={'HIDDEN'})

    mapping_path: StringProperty(
        name="Bone Mapping", subtype='FILE_PATH', default="",
        description="A JSON file {\"palm\": \"<bone>\", \"thumb_mc\": ...} naming the rig's bone for each of "
                    "our segments; empty: find them by the Rigify, Mixamo and Unreal names")
    side: EnumProperty(name="Hand Side", items=SIDE_ITEMS, default='AUTO',
                       description="Which hand of the file to import")
    armature: StringProperty(name="Armature", default="",
                             description="The armature to read when several carry a hand (empty: the only one)")
    keep_character: BoolProperty(name="Keep Character", default=False,
                                 description="Keep the FBX's armatures and the meshes they deform")
    keep_objects: BoolProperty(name="Keep Objects", default=False,
                               description="Keep the FBX's other objects (e.g. the object the hand holds)")
    rectify: BoolProperty(name="Rectify Phalanges", default=False,
                          description="Fit the anatomy with Hamilton & Dunsmuir's phalanx proportions "
                                      "(moves the joints off the rig's)")

    @classmethod
    def poll(cls, context):
        return object_mode_scene(cls, context, "import a hand animation")

    def invoke(self, context, event):
        return ImportHelper.invoke(self, context, event)

    def make_job(self, context):
        mapping = load_mapping(bpy.path.abspath(self.mapping_path)) if self.mapping_path.strip() else None
        return iter_import_fbx_animation(
            context, self.filepath, mapping=mapping, side=self.side.lower(), armature=self.armature.strip() or None,
            keep_character=self.keep_character, keep_objects=self.keep_objects, rectify=self.rectify,
            how_to_map=HOW_TO_MAP)

    def finish(self, context, summary):
        for warning in summary["warnings"]:
            self.report({'WARNING'}, warning)
        hands = ", ".join(f"{h['side']} hand {h['rig']!r} (Action {h['action']!r}, {h['preset']} bones of "
                          f"{h['armature']!r})" for h in summary["hands"])
        first, last = summary["frames"]
        kept = f"; kept {', '.join(repr(n) for n in summary['kept'])}" if summary["kept"] else ""
        self.report({'INFO'}, f"Imported {os.path.basename(summary['path'])}: {hands}, frames {first}-{last}{kept}")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_import_fbx_animation,))
