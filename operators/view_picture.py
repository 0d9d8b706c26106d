"""View Picture (``hoi.view_picture``): a PNG the add-on wrote (tracking error, training plots, prior
density, shot metrics), loaded into Blender and shown in an Image Editor.

Thin: ``hoi_addon.pictures.load_picture`` (reuses or reloads an Image already loaded from the
file) and ``show_picture`` (an open Image Editor, else a new window; only loads in
``--background``). The sidebar offers one button per picture that exists.
"""

import os

import bpy
from bpy.props import StringProperty

from ..core.errors import HoiError
from ..hoi_addon.pictures import LOADED, load_picture, show_picture


class HOI_OT_view_picture(bpy.types.Operator):
    """Show the picture in an Image Editor (an open one, else a new window)"""

    bl_idname = "hoi.view_picture"
    bl_label = "View Picture"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="Picture", subtype='FILE_PATH', default="",
                             options={'PATH_SUPPORTS_BLEND_RELATIVE'},
                             description="The PNG to show (absolute or //relative to the .blend)")

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            cls.poll_message_set("no scene")
            return False
        return True

    @classmethod
    def description(cls, context, properties):
        path = getattr(properties, "filepath", "")
        return f"Show {os.path.basename(path)} in an Image Editor" if path else cls.__doc__

    def execute(self, context):
        try:
            image, how = load_picture(self.filepath)
        except HoiError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        where = show_picture(context, image)
        shown = "" if where == LOADED else f", shown in the {where}"
        self.report({'INFO'}, f"Picture {image.name!r} {how} from {image.filepath}{shown}")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_view_picture,))
