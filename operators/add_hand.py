"""Add > HOI Hand: a rigged, skinned hand at the 3D cursor (the logic is hoi_addon.rig)."""

import math

import bpy
from bpy.props import EnumProperty, FloatProperty

from ..core.anatomy import default_anatomy
from ..core.errors import HoiError
from ..hoi_addon.properties import (
    ANATOMY_PRESET_ITEMS, SIDE_ITEMS, preset_from_enum, side_from_enum,
)
from ..hoi_addon.rig import build_hand


class HOI_OT_add_hand(bpy.types.Operator):
    """Add a rigged, skinned hand (armature and mesh in a new collection) at the 3D cursor"""

    bl_idname = "hoi.add_hand"
    bl_label = "HOI Hand"
    bl_options = {'REGISTER', 'UNDO'}

    side: EnumProperty(name="Side", items=SIDE_ITEMS, default='RIGHT')
    anatomy_preset: EnumProperty(name="Anatomy", items=ANATOMY_PRESET_ITEMS, default='AVERAGE')
    # no hard minimum: a typed 0 or negative value must reach execute and be refused there
    scale: FloatProperty(
        name="Scale", description="Overall scale of the hand on top of the anatomy preset",
        default=1.0, soft_min=0.5, soft_max=2.0, step=1, precision=3)

    @classmethod
    def poll(cls, context):
        if context.scene is None or context.view_layer is None:
            cls.poll_message_set("no scene to add a hand to")
            return False
        if context.mode != 'OBJECT' and context.active_object is not None:
            cls.poll_message_set("switch to Object Mode to add a hand")
            return False
        return True

    def invoke(self, context, event):
        # unset properties take the scene's HOI settings (the sidebar's values)
        settings = getattr(context.scene, "hoi", None)
        if settings is not None:
            for prop in ("side", "anatomy_preset", "scale"):
                if not self.properties.is_property_set(prop):
                    setattr(self, prop, getattr(settings, prop))
        return self.execute(context)

    def execute(self, context):
        if not math.isfinite(self.scale) or self.scale <= 0.0:
            self.report({'ERROR'}, f"Hand scale must be a positive number (got {self.scale:g}); "
                                   "1.0 is the preset's size")
            return {'CANCELLED'}
        side = side_from_enum(self.side)
        try:
            anatomy = default_anatomy(side, preset_from_enum(self.anatomy_preset), self.scale)
            name = "HOI Hand." + ("R" if side == "right" else "L")
            rig, _mesh = build_hand(context, anatomy, name=name,
                                    location=tuple(context.scene.cursor.location))
        except HoiError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Added {side} hand {rig.name!r} "
                              f"({anatomy.hand_length * 1000:.0f} mm long)")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_add_hand,))
