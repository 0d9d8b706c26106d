"""Add-on preferences of HOI Animator (Edit > Preferences > Add-ons > HOI Animator)."""

import bpy
from bpy.props import StringProperty

#: the extension's root package: ``bl_ext.<repo>.hoi_animator`` inside Blender,
#: ``hoi_animator`` in the tests (this module lives in ``<root>.hoi_addon``)
ROOT_PACKAGE = __package__.rpartition(".")[0]


class HOI_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ROOT_PACKAGE

    export_folder: StringProperty(
        name="Export Folder",
        description="Default folder for FBX exports; empty means beside the .blend file",
        subtype='DIR_PATH',
        default="",
    )

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "export_folder")


def get_preferences(context=None):
    """The add-on's preferences, or None when the add-on is not enabled under its package name."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ROOT_PACKAGE)
    return addon.preferences if addon is not None else None


register, unregister = bpy.utils.register_classes_factory((HOI_AddonPreferences,))
