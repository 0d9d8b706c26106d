"""hoi.add_hand: a rig and mesh in a collection at the 3D cursor; bad scales cancel and change nothing."""

import types

import bpy
import pytest
from tests.blender.ui_stubs import Layout

pytestmark = pytest.mark.blender


def fingerprint():
    """What a cancelled operator must leave exactly as it was."""
    data = bpy.data
    return {
        kind: sorted(block.name for block in getattr(data, kind))
        for kind in ("objects", "collections", "armatures", "meshes", "actions", "materials")
    } | {
        "scene_objects": sorted(o.name for o in bpy.context.scene.objects),
        "active": getattr(bpy.context.view_layer.objects.active, "name", None),
        "mode": bpy.context.mode,
    }


def test_add_hand_at_cursor(fresh_file):
    from hoi_animator.core.anatomy import ANATOMY_PRESETS

    fresh_file.scene.cursor.location = (0.25, -0.5, 1.25)
    assert bpy.ops.hoi.add_hand.poll()
    assert bpy.ops.hoi.add_hand(side='LEFT', anatomy_preset='LARGE', scale=1.2) == {'FINISHED'}
    rig = fresh_file.view_layer.objects.active
    assert rig.type == 'ARMATURE' and rig["hoi_hand"] == "left"
    assert tuple(rig.matrix_world.translation) == pytest.approx((0.25, -0.5, 1.25))
    meshes = [o for o in rig.children if o.type == 'MESH']
    assert len(meshes) == 1
    collection = rig.users_collection[0]
    assert collection.name in fresh_file.scene.collection.children
    assert set(collection.objects) == {rig, meshes[0]}
    from hoi_animator.hoi_addon.rig import anatomy_of
    anatomy = anatomy_of(rig)
    assert anatomy.side == "left"
    assert anatomy.hand_length == pytest.approx(ANATOMY_PRESETS["large"] * 1.2, rel=1e-6)
    assert rig.data.bones[0].name == "hand.L"


def test_add_hand_invoke_takes_scene_settings(fresh_file):
    """Unset properties come from scene.hoi (the bpy module never invokes: no window, so call it)."""
    from hoi_animator.core.anatomy import ANATOMY_PRESETS
    from hoi_animator.hoi_addon.rig import anatomy_of
    from hoi_animator.operators.add_hand import HOI_OT_add_hand

    settings = fresh_file.scene.hoi
    settings.side = 'LEFT'
    settings.anatomy_preset = 'SMALL'
    settings.scale = 0.9

    def fake(explicit):
        op = types.SimpleNamespace(side='RIGHT', anatomy_preset='AVERAGE', scale=1.0,
                                   report=lambda kind, text: None)
        op.properties = types.SimpleNamespace(is_property_set=lambda name: name in explicit)
        op.execute = lambda context: HOI_OT_add_hand.execute(op, context)
        return op

    assert HOI_OT_add_hand.invoke(fake(()), fresh_file, None) == {'FINISHED'}
    anatomy = anatomy_of(fresh_file.view_layer.objects.active)
    assert anatomy.side == "left"
    assert anatomy.hand_length == pytest.approx(ANATOMY_PRESETS["small"] * 0.9, rel=1e-6)
    # an explicit property wins over the settings
    assert HOI_OT_add_hand.invoke(fake(("side",)), fresh_file, None) == {'FINISHED'}
    anatomy = anatomy_of(fresh_file.view_layer.objects.active)
    assert anatomy.side == "right"
    assert anatomy.hand_length == pytest.approx(ANATOMY_PRESETS["small"] * 0.9, rel=1e-6)


@pytest.mark.parametrize("scale", [0.0, -1.0])
def test_non_positive_scale_cancels_and_changes_nothing(fresh_file, scale):
    bpy.ops.hoi.add_hand()  # a hand already there: the scene is not trivially empty
    before = fingerprint()
    with pytest.raises(RuntimeError, match="Hand scale must be a positive number"):
        bpy.ops.hoi.add_hand(scale=scale)  # bpy raises the ERROR report
    assert fingerprint() == before
    # the same through execute itself: {'CANCELLED'} and one ERROR report
    from hoi_animator.operators.add_hand import HOI_OT_add_hand

    reports = []
    fake = types.SimpleNamespace(scale=scale, side='RIGHT', anatomy_preset='AVERAGE',
                                 report=lambda kind, text: reports.append((kind, text)))
    assert HOI_OT_add_hand.execute(fake, fresh_file) == {'CANCELLED'}
    assert reports == [({'ERROR'}, f"Hand scale must be a positive number (got {scale:g}); "
                                   "1.0 is the preset's size")]
    assert fingerprint() == before


def test_poll_refuses_edit_mode(fresh_file):
    mesh = bpy.data.meshes.new("Tri")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new("Tri", mesh)
    fresh_file.scene.collection.objects.link(obj)
    fresh_file.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        assert not bpy.ops.hoi.add_hand.poll()
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
    assert bpy.ops.hoi.add_hand.poll()


def test_ui_is_registered(fresh_file):
    from hoi_animator.panels import menus

    assert hasattr(bpy.types, "HOI_PT_capture")
    assert bpy.types.HOI_PT_capture.bl_category == "HOI"
    assert menus.draw_add in bpy.types.VIEW3D_MT_add._dyn_ui_initialize()
    assert menus.draw_export in bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()
    assert menus.operator_exists("hoi.add_hand")
    assert not menus.operator_exists("hoi.no_such_operator")
    settings = fresh_file.scene.hoi
    assert settings.naming_preset == 'RIGIFY'
    assert {i.identifier for i in settings.bl_rna.properties["naming_preset"].enum_items} == {
        'RIGIFY', 'MIXAMO', 'UNREAL'}


def test_preferences_id_is_the_root_package(addon):
    from hoi_animator.hoi_addon import preferences

    assert preferences.ROOT_PACKAGE == "hoi_animator"
    assert preferences.HOI_AddonPreferences.bl_idname == addon.__name__



def test_sidebar_and_menus_draw(fresh_file):
    from hoi_animator.panels import menus
    from tests.blender.ui_stubs import draw_panels

    bpy.ops.hoi.add_hand(side='LEFT')
    log = draw_panels(fresh_file).log
    operators = [(args[0], kw.get("text")) for name, args, kw in log if name == "operator"]
    assert ("hoi.add_hand", "Add Hand") in operators
    labels = [kw.get("text") for name, args, kw in log if name == "label"]
    assert "Hands: 1 (HOI Hand.L)" in labels
    props = [args[1] for name, args, kw in log if name == "prop"]
    assert {"side", "anatomy_preset", "scale", "naming_preset"} <= set(props)
    if menus.operator_exists("hoi.export_fbx"):
        assert ("hoi.export_fbx", "Export FBX") in operators

    log = []
    menus.draw_add(types.SimpleNamespace(layout=Layout(log)), fresh_file)
    assert log == [("operator", ("hoi.add_hand",), {"text": "HOI Hand", "icon": 'HAND'})]
    log = []
    menus.draw_export(types.SimpleNamespace(layout=Layout(log)), fresh_file)
    assert len(log) == (1 if menus.operator_exists("hoi.export_fbx") else 0)


def test_core_error_is_reported_and_cancels(fresh_file, monkeypatch):
    from hoi_animator.core.errors import SceneError
    from hoi_animator.operators import add_hand

    def refuse(*args, **kwargs):
        raise SceneError("scene 'Scene': no room for a hand")

    monkeypatch.setattr(add_hand, "build_hand", refuse)
    before = fingerprint()
    with pytest.raises(RuntimeError, match="no room for a hand"):
        bpy.ops.hoi.add_hand()
    assert fingerprint() == before
