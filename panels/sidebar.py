"""The 3D View sidebar tab "HOI": one panel per step of the workflow, in order (issue #7).

Capture -> Track -> Prior & Grasp -> Animate -> Export (``bl_order`` 0-4). Every panel draws
what ``hoi_addon.scene_state`` says of the scene (what is there, what is trained or stale), a
one-line hint with the next step, the operators of its step (greyed out with their poll's
reason when they cannot run; an operator another part of the add-on does not register is left
out) and one button per picture that exists (``hoi.view_picture``). Draw code only.
"""

import bpy

from ..hoi_addon import scene_state
from .menus import ADD_HAND, EXPORT_FBX, IMPORT_RECORDING, IMPORT_SCAN, operator_exists

TRACK_HAND = "hoi.track_hand"
TRACK_OBJECT = "hoi.track_object"
BUILD_PRIOR = "hoi.build_prior"
SYNTHESIZE_GRASP = "hoi.synthesize_grasp"
ADD_PAIR = "hoi.add_pair"
SHOW_PRIOR = "hoi.show_prior"
TRAIN_OBJECT = "hoi.train_object"
SYNTHESIZE_HAND = "hoi.synthesize_hand"
RETARGET_TO_RIG = "hoi.retarget_to_rig"
VIEW_PICTURE = "hoi.view_picture"

HINT_ICON = 'INFO'

#: the operators each panel offers when they are registered, in drawing order
SECTION_OPERATORS = {
    "HOI_PT_capture": (IMPORT_RECORDING, IMPORT_SCAN, ADD_HAND),
    "HOI_PT_track": (TRACK_HAND, TRACK_OBJECT),
    "HOI_PT_prior": (BUILD_PRIOR, SYNTHESIZE_GRASP),
    "HOI_PT_animate": (TRAIN_OBJECT, SYNTHESIZE_HAND),
    "HOI_PT_export": (EXPORT_FBX, RETARGET_TO_RIG),
}


def _draw_state(layout, state):
    """The section's lines, its hint, then its pictures."""
    if state.lines:
        col = layout.column(align=True)
        for text, icon in state.lines:
            col.label(text=text, icon=icon)
    if state.hint:
        layout.label(text=state.hint, icon=HINT_ICON)


def _draw_pictures(layout, state):
    if not state.pictures or not operator_exists(VIEW_PICTURE):
        return
    col = layout.column(align=True)
    col.label(text="Pictures", icon='IMAGE_DATA')
    for picture in state.pictures:
        op = col.operator(VIEW_PICTURE, text=picture.label, icon='IMAGE')
        op.filepath = picture.path


def _operator(layout, idname, text, icon):
    """A button for ``idname`` when it is registered (Blender greys it out with its poll's reason)."""
    if operator_exists(idname):
        return layout.operator(idname, text=text, icon=icon)
    return None


class _HOIPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "HOI"

    @classmethod
    def poll(cls, context):
        return context.scene is not None


class HOI_PT_capture(_HOIPanel, bpy.types.Panel):
    bl_label = "Capture"
    bl_idname = "HOI_PT_capture"
    bl_order = 0

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "hoi", None)
        col = layout.column(align=True)
        _operator(col, IMPORT_RECORDING, "Import Recording", 'FILE_MOVIE')
        _operator(col, IMPORT_SCAN, "Import Scanned Mesh", 'MESH_DATA')
        box = layout.box()
        if settings is not None:
            col = box.column(align=True)
            col.prop(settings, "side")
            col.prop(settings, "anatomy_preset")
            col.prop(settings, "scale")
        op = _operator(box, ADD_HAND, "Add Hand", 'ADD')
        if op is not None and settings is not None:
            op.side, op.anatomy_preset, op.scale = settings.side, settings.anatomy_preset, settings.scale
        state = scene_state.capture_state(context)
        _draw_state(layout, state)
        _draw_pictures(layout, state)


class HOI_PT_track(_HOIPanel, bpy.types.Panel):
    bl_label = "Track"
    bl_idname = "HOI_PT_track"
    bl_order = 1

    def draw(self, context):
        layout = self.layout
        col = layout.column(align=True)
        _operator(col, TRACK_HAND, "Track Hand", 'TRACKER')
        _operator(col, TRACK_OBJECT, "Track Object", 'OBJECT_DATA')
        state = scene_state.track_state(context)
        _draw_state(layout, state)
        _draw_pictures(layout, state)


class HOI_PT_prior(_HOIPanel, bpy.types.Panel):
    bl_label = "Prior & Grasp"
    bl_idname = "HOI_PT_prior"
    bl_order = 2

    def draw(self, context):
        layout = self.layout
        col = layout.column(align=True)
        built = _operator(col, BUILD_PRIOR, "Build Prior", 'POINTCLOUD_DATA')
        _operator(col, SHOW_PRIOR, "Show Prior Samples", 'HIDE_OFF')
        _operator(col, ADD_PAIR, "Add Pair", 'EMPTY_DATA')
        grasp = _operator(col, SYNTHESIZE_GRASP, "Synthesize Grasp", 'HAND')
        if built is None and grasp is None:
            col.label(text="On the command line: hoi prior build, hoi grasp", icon='CONSOLE')
        state = scene_state.prior_state(context)
        _draw_state(layout, state)
        _draw_pictures(layout, state)


class HOI_PT_animate(_HOIPanel, bpy.types.Panel):
    bl_label = "Animate"
    bl_idname = "HOI_PT_animate"
    bl_order = 3

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "hoi", None)
        col = layout.column(align=True)
        _operator(col, TRAIN_OBJECT, "Train Object", 'FILE_MOVIE')
        _operator(col, SYNTHESIZE_HAND, "Synthesize Hand", 'HAND')
        if settings is not None and hasattr(settings, "live_preview"):
            box = layout.box()
            box.prop(settings, "live_preview", icon='PLAY')
            if settings.live_preview_status:
                box.label(text=settings.live_preview_status,
                          icon='CHECKMARK' if settings.live_preview else 'ERROR')
        state = scene_state.animate_state(context)
        _draw_state(layout, state)
        _draw_pictures(layout, state)


class HOI_PT_export(_HOIPanel, bpy.types.Panel):
    bl_label = "Export"
    bl_idname = "HOI_PT_export"
    bl_order = 4

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "hoi", None)
        if settings is not None:
            layout.prop(settings, "naming_preset")
        col = layout.column(align=True)
        op = _operator(col, EXPORT_FBX, "Export FBX", 'EXPORT')
        if op is not None and settings is not None:
            op.preset = settings.naming_preset
        _operator(col, RETARGET_TO_RIG, "Retarget to Rig", 'ARMATURE_DATA')
        state = scene_state.export_state(context)
        _draw_state(layout, state)
        _draw_pictures(layout, state)


PANELS = (HOI_PT_capture, HOI_PT_track, HOI_PT_prior, HOI_PT_animate, HOI_PT_export)

register, unregister = bpy.utils.register_classes_factory(PANELS)
