"""Retarget to Rig: a HOI hand's Action onto a character's hand bones (the logic is hoi_addon.rig_retarget)."""

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from ..core.errors import HoiError
from ..hoi_addon.rig import is_hoi_hand
from ..hoi_addon.rig_retarget import retarget_to_rig, source_hand, target_armature
from .polls import object_mode_scene

SIDE_ITEMS = (
    ('AUTO', "Same as the HOI Hand", "The character's hand of the HOI hand's side"),
    ('RIGHT', "Right", "The character's right hand"),
    ('LEFT', "Left", "The character's left hand"),
)


class HOI_OT_retarget_to_rig(bpy.types.Operator):
    """Key the active HOI hand's Action onto a character's hand bones (Mixamo, Unreal, Rigify names or a bone
    mapping) in a new Action, keeping the fingertips where the HOI hand puts them"""

    bl_idname = "hoi.retarget_to_rig"
    bl_label = "Retarget to Rig"
    bl_options = {'REGISTER', 'UNDO'}

    target: StringProperty(
        name="Target", description="The character's armature (empty: the selected armature besides the HOI hand)")
    side: EnumProperty(name="Hand Side", description="Which of the character's hands to key",
                       items=SIDE_ITEMS, default='AUTO')
    mapping_path: StringProperty(
        name="Bone Mapping", subtype='FILE_PATH',
        description="A JSON file naming the character's bone for each of our 16 segments "
        "(empty: find them by the Rigify, Mixamo and Unreal names)")
    use_action_range: BoolProperty(
        name="Action Range", description="Key the HOI Action's first to last keyed frame", default=True)
    frame_start: IntProperty(name="Start", description="First frame to key (without Action Range)", default=1)
    frame_end: IntProperty(name="End", description="Last frame to key (without Action Range)", default=250)
    hand_location: BoolProperty(
        name="Hand Location", default=False,
        description="Also key the hand bone's location, putting the palm where the retargeted HOI palm is "
        "(off: the character's arm keeps the wrist, only rotations are keyed)")

    @classmethod
    def poll(cls, context):
        if not object_mode_scene(cls, context, "retarget"):
            return False
        if not (is_hoi_hand(context.view_layer.objects.active)
                or any(is_hoi_hand(o) for o in context.selected_objects)):
            cls.poll_message_set("select the HOI hand whose Action to retarget and the character's armature")
            return False
        return True

    def execute(self, context):
        try:
            hand = source_hand(context)
            target = target_armature(context, hand, self.target)
            result = retarget_to_rig(
                context, hand, target, side=None if self.side == 'AUTO' else self.side.lower(),
                mapping_path=self.mapping_path,
                frame_range=None if self.use_action_range else (self.frame_start, self.frame_end),
                hand_location=self.hand_location)
        except HoiError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        for warning in result.warnings:
            self.report({'WARNING'}, warning)
        frames = result.frames
        self.report({'INFO'}, f"Retargeted {hand.name!r} onto the {result.side} hand of {target.name!r} "
                              f"({result.preset} bones, frames {int(frames[0])}-{int(frames[-1])}) as Action "
                              f"{result.action.name!r}; fingertips within "
                              f"{result.tip_miss.max() * 1000:.3f} mm of the retargeted hand's")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_retarget_to_rig,))
