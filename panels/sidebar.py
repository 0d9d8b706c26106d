"""The 3D View sidebar tab "HOI": add a hand, the scene's hands, export. Draw code only."""

import bpy

from ..hoi_addon.rig import find_hands
from .menus import ADD_HAND, EXPORT_FBX, operator_exists


class HOI_PT_main(bpy.types.Panel):
    bl_label = "HOI Animator"
    bl_idname = "HOI_PT_main"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "HOI"

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "hoi", None)
        if settings is None:
            layout.label(text="HOI settings are not registered", icon='ERROR')
            return

        box = layout.box()
        box.label(text="Add Hand", icon='HAND')
        col = box.column(align=True)
        col.prop(settings, "side", expand=False)
        col.prop(settings, "anatomy_preset")
        col.prop(settings, "scale")
        op = box.operator(ADD_HAND, text="Add Hand", icon='ADD')
        op.side = settings.side
        op.anatomy_preset = settings.anatomy_preset
        op.scale = settings.scale

        box = layout.box()
        hands = find_hands(context.scene)
        box.label(text=f"Hands in the scene: {len(hands)}", icon='ARMATURE_DATA')
        col = box.column(align=True)
        for rig in hands:
            row = col.row(align=True)
            icon = 'RESTRICT_SELECT_OFF' if rig == context.active_object else 'OBJECT_DATA'
            row.label(text=rig.name, icon=icon)
            row.label(text=str(rig.get("hoi_hand", "?")))
            action = rig.animation_data.action if rig.animation_data else None
            row.label(text=action.name if action else "no action", icon='ACTION')

        box = layout.box()
        box.label(text="Export", icon='EXPORT')
        box.prop(settings, "naming_preset")
        if operator_exists(EXPORT_FBX):
            box.operator(EXPORT_FBX, text="Export FBX", icon='EXPORT')
        else:
            box.label(text="FBX export is not available", icon='INFO')


register, unregister = bpy.utils.register_classes_factory((HOI_PT_main,))
