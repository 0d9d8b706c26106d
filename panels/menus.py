"""Menu entries: Add > HOI Hand, File > Export > HOI Hand (.fbx), File > Import > HOI Recording, Scanned Mesh and HOI Hand Animation (.fbx)."""

import bpy

ADD_HAND = "hoi.add_hand"
EXPORT_FBX = "hoi.export_fbx"
IMPORT_RECORDING = "hoi.import_recording"
IMPORT_SCAN = "hoi.import_scan"
IMPORT_FBX_ANIMATION = "hoi.import_fbx_animation"


def operator_exists(idname: str) -> bool:
    """True when the operator ``module.name`` is registered (menus draw without it)."""
    module, _, name = idname.partition(".")
    try:
        getattr(getattr(bpy.ops, module), name).get_rna_type()
    except (AttributeError, KeyError):
        return False
    return True


def draw_add(self, context):
    self.layout.operator(ADD_HAND, text="HOI Hand", icon='HAND')


def draw_export(self, context):
    if operator_exists(EXPORT_FBX):
        self.layout.operator(EXPORT_FBX, text="HOI Hand (.fbx)")


def draw_import(self, context):
    if operator_exists(IMPORT_RECORDING):
        self.layout.operator(IMPORT_RECORDING, text="HOI Recording (.mcap)")
    if operator_exists(IMPORT_SCAN):
        self.layout.operator(IMPORT_SCAN, text="Scanned Mesh (PLY/OBJ)")
    if operator_exists(IMPORT_FBX_ANIMATION):
        self.layout.operator(IMPORT_FBX_ANIMATION, text="HOI Hand Animation (.fbx)")


_MENUS = (
    ("VIEW3D_MT_add", draw_add),
    ("TOPBAR_MT_file_export", draw_export),
    ("TOPBAR_MT_file_import", draw_import),
)


def register():
    for menu, draw in _MENUS:
        getattr(bpy.types, menu).append(draw)


def unregister():
    for menu, draw in reversed(_MENUS):
        getattr(bpy.types, menu).remove(draw)
