"""File > Import > Scanned Mesh (PLY/OBJ): the mesh in metres and in the object frame."""

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..core.errors import HoiError
from ..hoi_addon.recording_import import import_scan
from .polls import object_mode_scene

UNIT_ITEMS = (
    ('METRES', "Metres", "One unit of the file is a metre (HOI scans, core.scanning)"),
    ('CENTIMETRES', "Centimetres", "One unit of the file is a centimetre"),
    ('MILLIMETRES', "Millimetres", "One unit of the file is a millimetre"),
)


class HOI_OT_import_scan(bpy.types.Operator, ImportHelper):
    """Import a scanned object mesh (PLY or OBJ) in metres, its vertices in the object frame (no axis conversion)"""

    bl_idname = "hoi.import_scan"
    bl_label = "Import Scanned Mesh"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".ply"
    filter_glob: StringProperty(default="*.ply;*.obj", options={'HIDDEN'})
    unit: EnumProperty(name="File Unit", items=UNIT_ITEMS, default='METRES',
                       description="The length one unit of the file stands for")

    @classmethod
    def poll(cls, context):
        return object_mode_scene(cls, context, "import a mesh")

    def execute(self, context):
        try:
            obj, extent = import_scan(context, self.filepath, unit=self.unit)
        except HoiError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Imported {obj.name!r}: {len(obj.data.vertices)} vertices, "
                              f"{len(obj.data.polygons)} triangles, {extent * 1000:.1f} mm across")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_import_scan,))
