"""The 3D View sidebar tab "HOI": add a hand, the scene's hands, track a hand, synthesize the hand
of a keyed object, export. Draw code only."""

import os

import bpy

from ..hoi_addon.pointcloud import PROP_RECORDING
from ..hoi_addon.rig import find_hands, is_hoi_hand
from ..hoi_addon.scene_input import PROP_MODEL
from .menus import ADD_HAND, EXPORT_FBX, operator_exists

TRACK_HAND = "hoi.track_hand"
SYNTHESIZE_HAND = "hoi.synthesize_hand"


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

        if operator_exists(TRACK_HAND):
            box = layout.box()
            box.label(text="Track Hand", icon='TRACKER')
            rig = context.active_object
            recording = rig.get(PROP_RECORDING) if is_hoi_hand(rig) else None
            if isinstance(recording, str) and recording:
                box.label(text=os.path.basename(recording), icon='FILE_MOVIE')
            # the button is greyed out with the poll's reason when the active object cannot be tracked
            box.operator(TRACK_HAND, text="Track Hand", icon='TRACKER')

        if operator_exists(SYNTHESIZE_HAND):
            box = layout.box()
            box.label(text="Animate", icon='ANIM')
            objects = [o for o in context.scene.objects if o.get(PROP_MODEL)]
            for obj in objects:
                box.label(text=f"{obj.name}: {os.path.basename(str(obj[PROP_MODEL]))}", icon='OBJECT_DATA')
            if not objects:
                box.label(text="No object with a trained model (hoi_model)", icon='INFO')
            if operator_exists("hoi.train_object"):
                # greyed out with the poll's reason when the active object cannot be trained
                box.operator("hoi.train_object", text="Train Object", icon='FILE_MOVIE')
            # greyed out with the poll's reason when no hand or object can be paired
            box.operator(SYNTHESIZE_HAND, text="Synthesize Hand", icon='HAND')

        box = layout.box()
        box.label(text="Export", icon='EXPORT')
        box.prop(settings, "naming_preset")
        if operator_exists(EXPORT_FBX):
            box.operator(EXPORT_FBX, text="Export FBX", icon='EXPORT')
        else:
            box.label(text="FBX export is not available", icon='INFO')


register, unregister = bpy.utils.register_classes_factory((HOI_PT_main,))
