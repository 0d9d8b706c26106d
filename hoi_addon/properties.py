"""Settings of HOI Animator in one ``Scene.hoi`` PointerProperty (HOI_PG_settings)."""

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, PointerProperty, StringProperty

from ..core.anatomy import ANATOMY_PRESETS

SIDE_ITEMS = (
    ('RIGHT', "Right", "A right hand"),
    ('LEFT', "Left", "A left hand (the mirror image of the right one)"),
)

ANATOMY_PRESET_ITEMS = tuple(
    (key.upper(), key.capitalize(), f"Adult hand, {length * 1000:.0f} mm from wrist crease to middle fingertip")
    for key, length in ANATOMY_PRESETS.items())

NAMING_PRESET_ITEMS = (
    ('RIGIFY', "Rigify", "The rig's own names: hand.R, thumb.01.R, f_index.01.R, ..."),
    ('MIXAMO', "Mixamo", "mixamorig:RightHand, mixamorig:RightHandIndex1, ..."),
    ('UNREAL', "Unreal", "The UE mannequin's hand_r, index_01_r, thumb_01_r, ..."),
)


def side_from_enum(value: str) -> str:
    """'RIGHT'/'LEFT' (enum) -> 'right'/'left' (core)."""
    return value.lower()


def preset_from_enum(value: str) -> str:
    """'AVERAGE' (enum) -> 'average' (a key of ANATOMY_PRESETS)."""
    return value.lower()


def _live_preview_changed(settings, _context):
    settings.live_preview_status = "on: edits show on the next frame change" if settings.live_preview else ""


class HOI_PG_settings(bpy.types.PropertyGroup):
    """Scene-wide settings of HOI Animator (``scene.hoi``)."""

    side: EnumProperty(name="Side", description="Which hand to add", items=SIDE_ITEMS, default='RIGHT')
    anatomy_preset: EnumProperty(
        name="Anatomy", description="Hand size preset", items=ANATOMY_PRESET_ITEMS, default='AVERAGE')
    scale: FloatProperty(
        name="Scale", description="Overall scale of the hand on top of the anatomy preset",
        default=1.0, soft_min=0.5, soft_max=2.0, step=1, precision=3)
    naming_preset: EnumProperty(
        name="Bone Names", description="Bone naming preset of the FBX export",
        items=NAMING_PRESET_ITEMS, default='RIGIFY')
    live_preview: BoolProperty(
        name="Live Preview", default=False, update=_live_preview_changed,
        description="Re-synthesize the hand (without the intersection avoidance) on the next frame change after "
                    "the object's keys change, into one preview Action; Synthesize Hand makes the final one")
    live_preview_status: StringProperty(
        name="Live Preview Status", default="", options={'SKIP_SAVE'},
        description="What the live preview did last (or why it turned itself off)")


def register():
    bpy.utils.register_class(HOI_PG_settings)
    bpy.types.Scene.hoi = PointerProperty(type=HOI_PG_settings, name="HOI Animator")


def unregister():
    if hasattr(bpy.types.Scene, "hoi"):
        del bpy.types.Scene.hoi
    bpy.utils.unregister_class(HOI_PG_settings)
