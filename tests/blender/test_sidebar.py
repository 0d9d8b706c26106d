"""The HOI sidebar drawn headless (issue #7): screens cannot be captured in the bpy module, so every
panel's draw runs into a recording stand-in layout (tests/blender/ui_stubs.py) for the scene in
each state of the workflow: empty, recording imported, tracked, trained, synthesized (and stale).
Each state checks that drawing raises nothing, which operators are offered, that a button is
enabled exactly when its operator's poll is True (Blender greys out the others with the poll's
reason), and that the hint names the next step.

The recording is a small synthetic capture (core.synth "fist", 2 frames at 160x120) tracked with 4
samples and 1 level (plumbing, not accuracy); trained and synthesized are the committed
``sample_scenes/cup_pour.blend`` copied to tmp_path (its model stays in sample_scenes/models).
"""

import os
import shutil
from pathlib import Path

import bpy
import pytest

from tests.blender.ui_stubs import draw_panels

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_scenes"


# -- helpers ----------------------------------------------------------------------------------
def _poll(idname):
    module, name = idname.split(".")
    return bool(getattr(getattr(bpy.ops, module), name).poll())


def _sections():
    from hoi_animator.panels.sidebar import PANELS

    return PANELS


def drawn(context=None):
    """{panel idname: Layout} of every panel drawn separately, plus 'all': one log of everything."""
    context = context or bpy.context
    out = {}
    for panel in _sections():
        out[panel.bl_idname] = draw_panels(context, [panel])
    return out


def offered(layout):
    """{operator idname: enabled} of the buttons drawn (enabled: the layout's flag and the poll)."""
    return {op.idname: op.enabled and _poll(op.idname) for op in layout.operators}


def hint(layout):
    hints = [kw.get("text") for name, args, kw in layout.log if name == "label" and kw.get("icon") == 'INFO']
    assert hints, "every section draws a hint"
    return hints[-1]


def check_buttons(panels):
    """Every registered operator of a section is offered there, with its id registered."""
    from hoi_animator.panels.menus import operator_exists
    from hoi_animator.panels.sidebar import SECTION_OPERATORS

    for idname, layout in panels.items():
        ids = [op.idname for op in layout.operators]
        for op in SECTION_OPERATORS[idname]:
            assert (op in ids) == operator_exists(op), (idname, op, ids)
        for op in layout.operators:
            assert operator_exists(op.idname), op.idname


def _activate(obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


# -- scenes -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fist_recording(tmp_path_factory, addon):
    from hoi_animator.core.jobs import run
    from hoi_animator.core.synth import synth_capture

    path = tmp_path_factory.mktemp("sidebar") / "fist.mcap"
    run(synth_capture("fist", str(path), frames=10, stop=2, resolution=(160, 120)))
    return path


@pytest.fixture
def imported(fresh_file, fist_recording, tmp_path):
    path = tmp_path / "fist.mcap"
    shutil.copyfile(fist_recording, path)
    assert bpy.ops.hoi.import_recording(filepath=str(path)) == {'FINISHED'}
    rig = next(o for o in bpy.data.objects if o.type == 'ARMATURE')
    _activate(rig)
    return rig, path


@pytest.fixture
def cup_scene(addon, tmp_path):
    """cup_pour.blend saved in tmp_path (its hoi_model made absolute): the trained state."""
    blend = tmp_path / "cup_pour.blend"
    shutil.copyfile(SAMPLES / "cup_pour.blend", blend)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = next(o for o in bpy.context.scene.objects if o.get("hoi_model"))
    obj["hoi_model"] = str(SAMPLES / "models" / os.path.basename(obj["hoi_model"]))
    rig = next(o for o in bpy.context.scene.objects if o.get("hoi_hand"))
    return rig, obj, blend


# -- the panels -------------------------------------------------------------------------------
def test_panels_in_workflow_order(addon):
    panels = sorted(_sections(), key=lambda p: p.bl_order)
    assert [p.bl_label for p in panels] == ["Capture", "Track", "Prior & Grasp", "Animate", "Export"]
    for panel in panels:
        assert panel.bl_category == "HOI" and panel.bl_space_type == 'VIEW_3D' and panel.bl_region_type == 'UI'
        assert hasattr(bpy.types, panel.bl_idname)


def test_empty_scene(fresh_file):
    panels = drawn()
    check_buttons(panels)
    capture = offered(panels["HOI_PT_capture"])
    assert capture["hoi.import_recording"] and capture["hoi.import_scan"] and capture["hoi.add_hand"]
    assert offered(panels["HOI_PT_track"])["hoi.track_hand"] is False
    animate = offered(panels["HOI_PT_animate"])
    assert animate == {"hoi.train_object": False, "hoi.synthesize_hand": False}
    assert offered(panels["HOI_PT_export"])["hoi.export_fbx"] is False
    assert hint(panels["HOI_PT_capture"]).startswith("Start: import a recording")
    assert hint(panels["HOI_PT_track"]).startswith("Import a recording first")
    assert hint(panels["HOI_PT_animate"]).startswith("Select the object and press Train Object")
    assert hint(panels["HOI_PT_export"]).startswith("Nothing to export")
    props = {args[1] for layout in panels.values() for name, args, kw in layout.log if name == "prop"}
    assert {"side", "anatomy_preset", "scale", "naming_preset", "live_preview"} <= props
    # the Add Hand button takes the sidebar's settings
    add = next(op for op in panels["HOI_PT_capture"].operators if op.idname == "hoi.add_hand")
    assert add.props.side == fresh_file.scene.hoi.side


def test_recording_imported(imported):
    rig, path = imported
    panels = drawn()
    check_buttons(panels)
    labels = panels["HOI_PT_capture"].labels()
    assert "fist.mcap: 2 frames at 30 fps" in labels, labels
    channels = next(t for t in labels if t.startswith("Channels: "))
    assert "depth" in channels and "hand keypoints" in channels
    assert offered(panels["HOI_PT_track"])["hoi.track_hand"] is True
    assert hint(panels["HOI_PT_capture"]) == "Recording imported: track its hand next (Track)"
    assert hint(panels["HOI_PT_track"]) == f"Press Track Hand to track {rig.name}"
    assert f"{rig.name}: not tracked (fist.mcap)" in panels["HOI_PT_track"].labels()
    # the recording's hand is animated: it can be exported already
    assert offered(panels["HOI_PT_export"])["hoi.export_fbx"] is True
    assert hint(panels["HOI_PT_export"]).startswith("Export the hand to FBX with Rigify")

    # another active object: the hint says which rig to select
    bpy.context.view_layer.objects.active = next(o for o in bpy.data.objects if o.type == 'CAMERA')
    panels = drawn()
    assert offered(panels["HOI_PT_track"])["hoi.track_hand"] is False
    assert hint(panels["HOI_PT_track"]) == f"Select {rig.name} and press Track Hand"

    # a recording deleted from disk is drawn as such, without raising
    os.remove(path)
    labels = drawn()["HOI_PT_capture"].labels()
    assert any(t.startswith("fist.mcap: ") and "does not exist" in t for t in labels), labels


def test_tracked(imported):
    rig, _path = imported
    before = hint(drawn()["HOI_PT_track"])
    assert bpy.ops.hoi.track_hand(samples=4, levels=1, end_frame=1, stride=4) == {'FINISHED'}
    panels = drawn()
    check_buttons(panels)
    after = hint(panels["HOI_PT_track"])
    assert after != before and after.startswith("Tracked: train the object")
    assert f"{rig.name}: tracked (HOI_{rig.name}_tracked_1, from fist.mcap)" in panels["HOI_PT_track"].labels()
    # the tracking error curve, when one was written beside the recording (hoi track writes <stem>_error.png)
    png = _path.with_name("fist_error.png")
    shutil.copyfile(SAMPLES / "models" / "plots" / "cup_hand_states.png", png)
    pictures = [op for op in drawn()["HOI_PT_track"].operators if op.idname == "hoi.view_picture"]
    assert [(op.text, op.props.filepath) for op in pictures] == [("Tracking Error", str(png))]
    assert offered(drawn()["HOI_PT_track"])["hoi.view_picture"] is True


def test_trained(cup_scene):
    rig, obj, blend = cup_scene
    panels = drawn()
    check_buttons(panels)
    animate = offered(panels["HOI_PT_animate"])
    assert animate["hoi.synthesize_hand"] is True
    assert animate["hoi.train_object"] is False            # the active object is not one to train
    assert hint(panels["HOI_PT_animate"]) == f"Key {obj.name}, then press Synthesize Hand"
    assert hint(panels["HOI_PT_capture"]).startswith("The object has a model")
    labels = panels["HOI_PT_animate"].labels()
    assert f"{obj.name}: cup_big.hoimodel, 2 states" in labels, labels
    # the training plots of the model's demonstration (cup.mcap) and states, one button each
    pictures = {op.text: op.props.filepath for op in panels["HOI_PT_animate"].operators
                if op.idname == "hoi.view_picture"}
    plots = SAMPLES / "models" / "plots"
    assert pictures["PCA Curve (cup)"] == str(plots / "cup_hand_states.png")
    assert pictures["Object Speed (cup)"] == str(plots / "cup_object_speed.png")
    assert {"State still Poses", "State moving Poses"} <= set(pictures)
    assert all(os.path.isfile(p) for p in pictures.values())
    _activate(obj)
    assert offered(drawn()["HOI_PT_animate"])["hoi.train_object"] is True

    # a missing model file: said, with the next step
    obj["hoi_model"] = str(blend.with_name("gone.hoimodel"))
    panels = drawn()
    assert hint(panels["HOI_PT_animate"]) == f"Train {obj.name} again or fix its hoi_model path"
    assert f"{obj.name}: model gone.hoimodel is missing" in panels["HOI_PT_animate"].labels()


def test_a_model_is_stale_when_its_recording_changed_not_when_it_was_only_copied(cup_scene, tmp_path):
    from core.animation import TrainedObject

    rig, obj, blend = cup_scene
    recording = tmp_path / "cup.mcap"
    shutil.copyfile(SAMPLES / "recordings" / "cup.mcap", recording)
    model = TrainedObject.load(SAMPLES / "models" / "cup_big.hoimodel")
    model.sources = [str(recording)]
    model_path = tmp_path / "cup_big.hoimodel"
    model.save(model_path)
    obj["hoi_model"] = str(model_path)
    trained_at = os.stat(model_path).st_mtime

    def status():
        return hint(drawn()["HOI_PT_animate"])

    assert status() == f"Key {obj.name}, then press Synthesize Hand"
    # copied or checked out anew: a later time, the same bytes (git writes models/ before recordings/)
    os.utime(recording, (trained_at + 10, trained_at + 10))
    assert status() == f"Key {obj.name}, then press Synthesize Hand"
    # recorded again: other bytes
    with open(recording, "ab") as fh:
        fh.write(b"\0")
    os.utime(recording, (trained_at + 20, trained_at + 20))
    assert status() == f"Train {obj.name} again: its model is older than its recording"
    assert f"{obj.name}: model older than cup.mcap (stale)" in drawn()["HOI_PT_animate"].labels()
    # trained again from it: current
    model.save(model_path)
    assert status() == f"Key {obj.name}, then press Synthesize Hand"


def test_synthesized_then_stale(cup_scene):
    from hoi_animator.hoi_addon.scene_state import _curves_of

    rig, obj, blend = cup_scene
    trained = hint(drawn()["HOI_PT_animate"])
    assert bpy.ops.hoi.synthesize_hand(avoid_intersections=False) == {'FINISHED'}
    panels = drawn()
    check_buttons(panels)
    synthesized = hint(panels["HOI_PT_animate"])
    assert synthesized != trained and synthesized == "Synthesized: export the hand (Export)"
    action = rig.animation_data.action
    assert f"{rig.name}: synthesized ({action.name})" in panels["HOI_PT_animate"].labels()
    assert offered(panels["HOI_PT_export"])["hoi.export_fbx"] is True
    assert hint(panels["HOI_PT_export"]) == "Export the hand to FBX with Rigify bone names"
    bpy.context.scene.hoi.naming_preset = 'UNREAL'
    panels = drawn()
    assert hint(panels["HOI_PT_export"]) == "Export the hand to FBX with Unreal bone names"
    export = next(op for op in panels["HOI_PT_export"].operators if op.idname == "hoi.export_fbx")
    assert export.props.preset == 'UNREAL'

    # a frame change alone changes nothing; a moved key makes the synthesis stale
    bpy.context.scene.frame_set(40)
    assert hint(drawn()["HOI_PT_animate"]) == synthesized
    curve = next(fc for fc in _curves_of(obj) if fc.data_path == "location")
    original = curve.keyframe_points[1].co.y
    curve.keyframe_points[1].co.y = original + 0.01
    panels = drawn()
    assert hint(panels["HOI_PT_animate"]) == "The object changed since the synthesis: press Synthesize Hand again"
    assert f"{rig.name}: {action.name} is stale (the object changed)" in panels["HOI_PT_animate"].labels()
    curve.keyframe_points[1].co.y = original       # the same keys again: current again
    assert hint(drawn()["HOI_PT_animate"]) == synthesized

    # the shot's metrics picture beside the .blend (hoi animate --metrics)
    metrics = blend.with_name("cup_pour_metrics.png")
    shutil.copyfile(SAMPLES / "models" / "plots" / "cup_hand_states.png", metrics)
    pictures = {op.text: op.props.filepath for op in drawn()["HOI_PT_animate"].operators
                if op.idname == "hoi.view_picture"}
    assert pictures["Shot Metrics"] == str(metrics)


def test_a_contact_empty_edit_is_stale(cup_scene):
    rig, obj, _blend = cup_scene
    assert bpy.ops.hoi.synthesize_hand(avoid_intersections=False) == {'FINISHED'}
    assert hint(drawn()["HOI_PT_animate"]).startswith("Synthesized")
    empty = bpy.data.objects.new("Pinch", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.parent = obj
    empty["hoi_segment"] = "thumb_dp"
    assert hint(drawn()["HOI_PT_animate"]).startswith("The object changed")
    bpy.data.objects.remove(empty)
    assert hint(drawn()["HOI_PT_animate"]).startswith("Synthesized")
    obj["hoi_articulation_tilt"] = 0.5       # a new articulation property
    assert hint(drawn()["HOI_PT_animate"]).startswith("The object changed")


def test_other_modes_grey_out_the_buttons(cup_scene):
    """In Pose Mode the object-mode operators are offered but disabled (their polls say why)."""
    rig, obj, _blend = cup_scene
    _activate(rig)
    bpy.ops.object.mode_set(mode='POSE')
    try:
        panels = drawn()
        check_buttons(panels)
        assert offered(panels["HOI_PT_capture"])["hoi.import_recording"] is False
        assert offered(panels["HOI_PT_animate"])["hoi.synthesize_hand"] is True   # Pose Mode is fine there
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')


def test_prior_and_grasp(cup_scene):
    """The Prior & Grasp section: Build Prior needs an animated hand and object; a prior on the object
    (hoi_prior) is listed with its density picture (hoi report's <stem>_density.png beside it)."""
    from hoi_animator.panels.menus import operator_exists

    rig, obj, blend = cup_scene
    _activate(obj)
    panels = drawn()
    check_buttons(panels)
    before = hint(panels["HOI_PT_prior"])
    assert before.startswith("Optional: a grasp prior")
    if operator_exists("hoi.build_prior"):
        assert offered(panels["HOI_PT_prior"])["hoi.build_prior"] is False      # the hand has no Action yet
        assert bpy.ops.hoi.synthesize_hand(avoid_intersections=False) == {'FINISHED'}
        _activate(obj)
        assert offered(drawn()["HOI_PT_prior"])["hoi.build_prior"] is True
    prior = blend.with_name("cup.npz")
    prior.write_bytes(b"a prior file")
    density = blend.with_name("cup_density.png")
    shutil.copyfile(SAMPLES / "models" / "plots" / "cup_hand_states.png", density)
    obj["hoi_prior"] = str(prior)
    panels = drawn()
    check_buttons(panels)
    assert hint(panels["HOI_PT_prior"]) == "Select the target object and press Synthesize Grasp"
    assert f"{obj.name}: prior cup.npz" in panels["HOI_PT_prior"].labels()
    pictures = [(op.text, op.props.filepath) for op in panels["HOI_PT_prior"].operators
                if op.idname == "hoi.view_picture"]
    assert pictures == [("Prior Density", str(density))]
    os.remove(prior)
    assert f"{obj.name}: prior cup.npz (missing)" in drawn()["HOI_PT_prior"].labels()


# -- every button that cannot run says why -----------------------------------------------------------
def _hoi_operator_classes():
    found, todo = {}, list(bpy.types.Operator.__subclasses__())
    while todo:
        cls = todo.pop()
        todo += cls.__subclasses__()
        if getattr(cls, "bl_idname", "").startswith("hoi.") and "poll" in vars(cls):
            found[cls.bl_idname] = cls
    return found


def _refusals(context):
    """{idname: [messages]} of every HOI operator whose poll is False in ``context``."""
    out = {}
    for idname, cls in _hoi_operator_classes().items():
        messages = []
        stand_in = type("PollStandIn", (), {"poll_message_set": staticmethod(lambda m, *a: messages.append(m))})
        if not vars(cls)["poll"].__func__(stand_in, context):
            out[idname] = messages
    return out


def test_every_refusing_poll_says_why(cup_scene):
    rig, obj, _blend = cup_scene
    classes = _hoi_operator_classes()
    assert {"hoi.add_hand", "hoi.import_recording", "hoi.synthesize_hand", "hoi.view_picture"} <= set(classes)
    seen = set()
    for setup in ("no active", "hand active", "object active", "pose mode", "empty file"):
        if setup == "no active":
            bpy.context.view_layer.objects.active = None
        elif setup == "hand active":
            _activate(rig)
        elif setup == "object active":
            _activate(obj)
        elif setup == "pose mode":
            _activate(rig)
            bpy.ops.object.mode_set(mode='POSE')
        else:
            bpy.ops.object.mode_set(mode='OBJECT')
            bpy.ops.wm.read_homefile(use_empty=True)
        refusals = _refusals(bpy.context)
        for idname, messages in refusals.items():
            assert messages and all(isinstance(m, str) and len(m) > 10 for m in messages), (setup, idname)
        seen |= set(refusals)
    # the scenes above make most operators refuse at least once
    assert {"hoi.track_hand", "hoi.synthesize_hand", "hoi.export_fbx", "hoi.train_object", "hoi.add_hand",
            "hoi.import_recording"} <= seen
