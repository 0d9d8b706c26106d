"""File > Export > HOI Hand (.fbx): a thin operator over hoi_addon.fbx_export.export_hand_fbx."""

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..core.errors import HoiError
from ..hoi_addon.fbx_export import export_hand_fbx
from ..hoi_addon.properties import NAMING_PRESET_ITEMS
from ..hoi_addon.rig import find_hands

NO_HAND_MESSAGE = "no HOI hand in the scene: add one with Add > HOI Hand"


def _scene_preset(context) -> str:
    """The naming preset of the scene's HOI settings, else RIGIFY."""
    settings = getattr(context.scene, "hoi", None)
    for name in ("fbx_preset", "naming_preset"):
        value = getattr(settings, name, None) if settings is not None else None
        if value in {item[0] for item in NAMING_PRESET_ITEMS}:
            return value
    return 'RIGIFY'


class HOI_OT_export_fbx(bpy.types.Operator, ExportHelper):
    """Export the HOI hand (armature, skinned mesh and its action baked on every frame) to FBX for game engines"""

    bl_idname = "hoi.export_fbx"
    bl_label = "Export HOI Hand"
    bl_options = {'REGISTER'}

    filename_ext = ".fbx"
    filter_glob: StringProperty(default="*.fbx", options={'HIDDEN'})

    preset: EnumProperty(
        name="Bone Names", description="Bone naming preset written to the file "
        "(defaults to the scene's HOI setting)", items=NAMING_PRESET_ITEMS, default='RIGIFY')
    include_mesh: BoolProperty(
        name="Include Mesh", description="Also write the skinned hand mesh", default=True)
    use_scene_range: BoolProperty(
        name="Scene Frame Range", description="Bake the scene's frame range instead of the action's",
        default=False)

    @classmethod
    def poll(cls, context):
        if context.scene is None or context.view_layer is None:
            cls.poll_message_set("no scene to export from")
            return False
        if not find_hands(context.scene):
            cls.poll_message_set(NO_HAND_MESSAGE)
            return False
        return True

    def invoke(self, context, event):
        if not self.properties.is_property_set("preset"):
            self.preset = _scene_preset(context)
        return ExportHelper.invoke(self, context, event)

    def execute(self, context):
        if not self.properties.is_property_set("preset"):
            self.preset = _scene_preset(context)
        scene = context.scene
        frame_range = (scene.frame_start, scene.frame_end) if self.use_scene_range else None
        try:
            summary = export_hand_fbx(context, self.filepath, preset=self.preset,
                                      frame_range=frame_range, include_mesh=self.include_mesh)
        except HoiError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Exported HOI hand '{summary['rig']}' ({len(summary['bones'])} bones, "
                              f"{summary['preset']} names, frames {summary['frames'][0]}-"
                              f"{summary['frames'][1]}) to {summary['path']}")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_export_fbx,))
