"""hoi.synthesize_hand: the hand synthesized from a keyed camera (scene.md), as a new Action.

The scene is built here: the camera mesh of core.objects, keyed location and rotation over 60
frames, a keyed ``hoi_articulation_lens`` going out and back, ``hoi_model`` naming a model
trained on the camera scenario's ground truth, and a hand from hoi.add_hand.
"""

import types

import bpy
import numpy as np
import pytest

from tests.blender.scene_tools import camera_object

pytestmark = pytest.mark.blender

FRAMES = 60
LENS_KEYS = [(1, 0.0), (12, 0.0), (24, 0.02), (38, 0.02), (50, 0.0), (60, 0.0)]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory, addon):
    from hoi_animator.core.animation import demonstration_from_scenario, train_object
    from hoi_animator.core.scenarios import make_scenario

    path = tmp_path_factory.mktemp("synth") / "camera.hoimodel"
    train_object([demonstration_from_scenario(make_scenario("camera"))]).save(path)
    return path


def fingerprint():
    data = bpy.data
    return {kind: sorted(b.name for b in getattr(data, kind)) for kind in ("objects", "actions", "meshes")} | {
        "frame": bpy.context.scene.frame_current}


_camera_object = camera_object


def _key_object(obj):
    obj.rotation_mode = 'XYZ'
    for frame, loc, rot in ((1, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0)), (30, (0.03, 0.01, 0.12), (0.1, 0.0, 0.3)),
                            (60, (0.05, 0.0, 0.1), (0.0, 0.1, 0.5))):
        obj.location, obj.rotation_euler = loc, rot
        obj.keyframe_insert("location", frame=frame)
        obj.keyframe_insert("rotation_euler", frame=frame)
    obj["hoi_articulation_lens"] = 0.0
    for frame, value in LENS_KEYS:
        obj["hoi_articulation_lens"] = value
        obj.keyframe_insert('["hoi_articulation_lens"]', frame=frame)


@pytest.fixture
def shot(fresh_file, model_file):
    """(hand rig, camera object): the scene of scene.md, frames 1-60 at 30 fps, current frame 7."""
    scene = fresh_file.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    scene.render.fps, scene.render.fps_base = 30, 1.0
    scene.cursor.location = (0.2, -0.1, 0.0)
    assert bpy.ops.hoi.add_hand() == {'FINISHED'}
    rig = fresh_file.view_layer.objects.active
    obj = _camera_object()
    obj["hoi_model"] = str(model_file)
    _key_object(obj)
    scene.frame_set(7)
    return rig, obj


def _expected(rig, obj):
    from hoi_animator.core.animation import TrainedObject
    from hoi_animator.core.synthesis import synthesize_hand
    from hoi_animator.hoi_addon.rig import anatomy_of
    from hoi_animator.hoi_addon.scene_input import read_object_animation

    animation, path = read_object_animation(bpy.context.scene, obj, 1, FRAMES)
    return animation, synthesize_hand(TrainedObject.load(path), animation, anatomy_of(rig))


def test_reads_the_keyed_object(shot):
    from hoi_animator.hoi_addon.scene_input import find_pairing

    rig, obj = shot
    assert find_pairing(bpy.context.scene) == (rig, obj)
    animation, hand = _expected(rig, obj)
    assert bpy.context.scene.frame_current == 7  # restored
    assert animation.fps == 30.0 and animation.frame_count == FRAMES
    lens = animation.articulation["lens"]
    assert lens[0] == pytest.approx(0.0) and lens[30] == pytest.approx(0.02, abs=1e-6)
    assert lens[23] == pytest.approx(0.02, abs=1e-6) and lens[-1] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(animation.object_pose[29, :3, 3], (0.03, 0.01, 0.12), atol=1e-6)
    assert len(hand.transitions) == 2  # out and back


def test_synthesize_writes_a_new_action_per_run(shot):
    from hoi_animator.hoi_addon.actions import action_frames, read_pose_action

    rig, obj = shot
    assert bpy.ops.hoi.synthesize_hand.poll()
    assert bpy.ops.hoi.synthesize_hand() == {'FINISHED'}
    first = rig.animation_data.action
    assert first.name == "HOI_Camera Body_1"
    assert action_frames(rig).tolist() == [float(f) for f in range(1, FRAMES + 1)]
    curves = keyed_frames_per_curve(rig, first)
    assert len(curves) >= 3 + 4 + 15 * 3
    assert all(frames == [float(f) for f in range(1, FRAMES + 1)] for frames in curves.values())
    _, hand = _expected(rig, obj)
    pose = read_pose_action(rig)
    np.testing.assert_allclose(pose.angles, hand.angles, atol=1e-4)
    palm = np.linalg.inv(np.array(rig.matrix_world)) @ hand.palm
    np.testing.assert_allclose(pose.palm, palm, atol=1e-4)
    assert bpy.context.scene.frame_current == 7
    # again: the next free name, the previous one kept with a fake user
    assert bpy.ops.hoi.synthesize_hand() == {'FINISHED'}
    assert rig.animation_data.action.name == "HOI_Camera Body_2"
    assert first.name in bpy.data.actions and first.use_fake_user


def keyed_frames_per_curve(rig, action):
    from hoi_animator.hoi_addon.actions import _fcurves_of

    out = {}
    for key, fc in _fcurves_of(rig, action).items():
        co = np.empty(2 * len(fc.keyframe_points))
        fc.keyframe_points.foreach_get("co", co)
        out[key] = co[0::2].tolist()
    return out


def test_drivers_and_hoi_object_pairing(shot):
    from hoi_animator.hoi_addon.scene_input import find_pairing, read_object_animation

    rig, obj = shot
    other = _camera_object("Other")
    other["hoi_model"] = obj["hoi_model"]
    with pytest.raises(Exception, match=r"2 objects with 'hoi_model'"):
        find_pairing(bpy.context.scene)
    rig["hoi_object"] = "Other"
    assert find_pairing(bpy.context.scene) == (rig, other)
    # a driven articulation: the evaluated value is read
    other.location = (0.0, 0.0, 0.0)
    other.keyframe_insert("location", frame=1)
    other["hoi_articulation_lens"] = 0.0
    driver = other.driver_add('["hoi_articulation_lens"]').driver
    driver.expression = "frame / 1000"
    animation, _ = read_object_animation(bpy.context.scene, other, 1, 20)
    np.testing.assert_allclose(animation.articulation["lens"], np.arange(1, 21) / 1000, atol=1e-7)


def _refused(match):
    before = fingerprint()
    with pytest.raises(RuntimeError, match=match):  # bpy raises the ERROR report of a {'CANCELLED'}
        bpy.ops.hoi.synthesize_hand()
    assert fingerprint() == before
    assert not any(a.name.startswith("HOI_Camera") for a in bpy.data.actions)


def test_missing_model_path_is_refused(shot, tmp_path):
    rig, obj = shot
    obj["hoi_model"] = str(tmp_path / "nowhere.hoimodel")
    _refused(r"object 'Camera Body': its 'hoi_model' .*nowhere\.hoimodel.* does not exist")
    obj["hoi_model"] = ""
    _refused(r"object 'Camera Body' has no model path")


def test_an_unknown_segment_is_refused(shot):
    rig, obj = shot
    empty = bpy.data.objects.new("Tip", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.parent = obj
    empty["hoi_segment"] = "index_tip"
    empty["hoi_contact"] = 1.0
    _refused(r"contact empty 'Tip' .*'index_tip', not a hand segment")


def test_an_object_without_animation_is_refused(shot):
    rig, obj = shot
    obj.animation_data_clear()
    _refused(r"object 'Camera Body' has no animation")


def test_poll_needs_a_hand_and_an_object(fresh_file):
    assert not bpy.ops.hoi.synthesize_hand.poll()
    bpy.ops.hoi.add_hand()
    assert not bpy.ops.hoi.synthesize_hand.poll()
    _camera_object()["hoi_model"] = "//camera.hoimodel"
    assert bpy.ops.hoi.synthesize_hand.poll()


def test_contact_empties_are_read_in_the_object_frame(shot):
    from hoi_animator.hoi_addon.scene_input import read_object_animation

    rig, obj = shot
    empty = bpy.data.objects.new("Thumb", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.parent = obj  # parent inverse identity: location is in the object's frame
    empty.location = (0.01, 0.02, 0.03)
    empty["hoi_segment"] = "thumb_dp"
    for frame, value in ((1, 0.0), (19, 0.0), (20, 1.0), (30, 1.0), (31, 0.0)):
        empty["hoi_contact"] = value
        empty.keyframe_insert('["hoi_contact"]', frame=frame)
    obj.scale = (2.0, 2.0, 2.0)
    warnings = []
    animation, _ = read_object_animation(bpy.context.scene, obj, 1, FRAMES, warnings=warnings)
    (wish,) = animation.contacts
    assert wish.segment == "thumb_dp"
    assert np.flatnonzero(wish.active).tolist() == list(range(19, 30))  # frames 20-30
    # the Empty's world location in the object's rigid (unscaled) frame: twice its local offset
    np.testing.assert_allclose(wish.point[wish.active], np.tile((0.02, 0.04, 0.06), (11, 1)), atol=1e-6)
    assert len(warnings) == 1 and "scale" in warnings[0] and "frame 20" in warnings[0]


def test_modal_escape_leaves_the_scene_unchanged(shot):
    from hoi_animator.hoi_addon.runner import ModalJobMixin
    from hoi_animator.operators.synthesize_hand import HOI_OT_synthesize_hand as Op
    from tests.blender.ui_stubs import Context

    class Modal(ModalJobMixin):
        job_name = Op.job_name
        make_job, finish, cleanup = Op.make_job, Op.finish, Op.cleanup

        def __init__(self):
            self.reports = []

        def report(self, kind, text):
            self.reports.append((kind, text))

    op, context = Modal(), Context()
    context.scene = bpy.context.scene
    context.active_object = None
    before = fingerprint()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    assert op.modal(context, types.SimpleNamespace(type='ESC', value='PRESS')) == {'CANCELLED'}
    assert fingerprint() == before
    op = Modal()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    state = {'RUNNING_MODAL'}
    for _ in range(1000):
        state = op.step(context, budget=0.0)
        if state != {'RUNNING_MODAL'}:
            break
    assert state == {'FINISHED'}
    assert bpy.context.scene.objects[shot[0].name].animation_data.action.name == "HOI_Camera Body_1"


def test_a_contact_empty_is_met_by_the_synthesized_hand(shot):
    """A thumb wish on a contact point observed in the lens-out state, active on frames 28-34: met within 2 mm
    (the scene -> core -> Action chain keeps the point in the object's frame)."""
    from hoi_animator.core.animation import TrainedObject
    from hoi_animator.core.graspmetrics import _hand
    from hoi_animator.core.handmesh import skin_vertices
    from hoi_animator.core.handmodel import SEGMENT_NAMES
    from hoi_animator.core.kinematics import forward_kinematics
    from hoi_animator.hoi_addon.actions import read_pose_action
    from hoi_animator.hoi_addon.rig import anatomy_of
    from hoi_animator.hoi_addon.scene_input import read_object_animation

    rig, obj = shot
    thumb = SEGMENT_NAMES.index("thumb_dp")
    observed = TrainedObject.load(obj["hoi_model"]).states[1].prior.contacts[thumb]
    point = observed[np.argmin(np.linalg.norm(observed - observed.mean(axis=0), axis=1))]
    empty = bpy.data.objects.new("Thumb", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.parent = obj
    empty.location = point.tolist()
    empty["hoi_segment"] = "thumb_dp"
    for frame, value in ((1, 0.0), (27, 0.0), (28, 1.0), (34, 1.0), (35, 0.0)):
        empty["hoi_contact"] = value
        empty.keyframe_insert('["hoi_contact"]', frame=frame)
    assert bpy.ops.hoi.synthesize_hand() == {'FINISHED'}
    animation, _ = read_object_animation(bpy.context.scene, obj, 1, FRAMES)
    pose = read_pose_action(rig)
    anatomy = anatomy_of(rig)
    mesh, owner = _hand(anatomy)
    world_from_armature = np.array(rig.matrix_world)
    distances = []
    for f in range(27, 34):  # frames 28-34
        segments = forward_kinematics(anatomy, pose[f])
        object_from_armature = np.linalg.inv(animation.object_pose[f]) @ world_from_armature
        segments = object_from_armature @ segments
        skin = skin_vertices(mesh, anatomy, segments)[owner == thumb]
        distances.append(np.linalg.norm(skin - point, axis=1).min())
    assert max(distances) < 0.002, distances


def test_the_sidebar_has_a_synthesize_hand_button(shot):
    from tests.blender.ui_stubs import draw_panels

    log = draw_panels(bpy.context).log
    operators = [(args[0], kw.get("text")) for name, args, kw in log if name == "operator"]
    assert ("hoi.synthesize_hand", "Synthesize Hand") in operators
    labels = [kw.get("text") for name, args, kw in log if name == "label"]
    assert any(text and text.startswith("Camera Body: camera.hoimodel") for text in labels)


def test_undo_removes_the_synthesized_action(shot):
    from hoi_animator.operators.synthesize_hand import HOI_OT_synthesize_hand

    assert {'REGISTER', 'UNDO'} <= HOI_OT_synthesize_hand.bl_options
    rig, obj = shot
    before = fingerprint()
    bpy.ops.ed.undo_push(message="before synthesis")
    assert bpy.ops.hoi.synthesize_hand() == {'FINISHED'}
    assert any(a.name.startswith("HOI_Camera Body_") for a in bpy.data.actions)
    bpy.ops.ed.undo_push(message="Synthesize Hand")  # what the UI pushes after an UNDO operator finishes
    assert bpy.ops.ed.undo() == {'FINISHED'}
    assert not any(a.name.startswith("HOI_Camera Body_") for a in bpy.data.actions)
    assert fingerprint() == before


def test_a_model_trained_on_another_object_is_refused(shot, tmp_path):
    """A cup's model on the camera: the trained mesh is not this object's size."""
    from hoi_animator.core.animation import demonstration_from_scenario, train_object
    from hoi_animator.core.scenarios import make_scenario

    rig, obj = shot
    path = tmp_path / "cup.hoimodel"
    train_object([demonstration_from_scenario(make_scenario("cup", frames=90))]).save(path)
    obj["hoi_model"] = str(path)
    _refused(r"object 'Camera Body' measures .* m, but its model 'cup' was trained on an object of .* m: "
             r"'hoi_model' names another object's model")


def test_a_missing_articulation_property_is_refused(shot):
    rig, obj = shot
    obj.animation_data_clear()
    del obj["hoi_articulation_lens"]
    for frame, loc in ((1, (0.0, 0.0, 0.1)), (60, (0.05, 0.0, 0.1))):
        obj.location = loc
        obj.keyframe_insert("location", frame=frame)
    _refused(r"object 'Camera Body' has no custom property 'hoi_articulation_lens': its model 'camera' was "
             r"trained with the articulation lens; add the property and key it over frames 1-60")


def test_a_contact_empty_on_a_state_without_a_hand_prior_is_refused(shot, tmp_path, model_file):
    """A contact key needs the state's observed hand poses (the prior): a model without them says so."""
    from hoi_animator.core.animation import TrainedObject

    rig, obj = shot
    model = TrainedObject.load(model_file)
    for state in model.states:
        state.prior = None
    path = tmp_path / "no_prior.hoimodel"
    model.save(path)
    obj["hoi_model"] = str(path)
    empty = bpy.data.objects.new("Thumb", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.parent = obj
    empty["hoi_segment"] = "thumb_dp"
    empty["hoi_contact"] = 1.0
    _refused(r"state 'lens=0\.000' of trained object 'camera' has no hand prior; a contact key needs one")


def test_a_rig_that_is_not_a_hoi_hand_does_not_count(fresh_file):
    """A plain armature naming the object is not a hand: the button says what is missing."""
    armature = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    bpy.context.scene.collection.objects.link(armature)
    armature["hoi_object"] = "Camera Body"
    _camera_object()["hoi_model"] = "//camera.hoimodel"
    assert not bpy.ops.hoi.synthesize_hand.poll()
    with pytest.raises(RuntimeError, match="the scene has no HOI hand: add one with Add > HOI Hand"):
        bpy.ops.hoi.synthesize_hand()


def test_without_intersection_avoidance_the_thesis_synthesis_alone(shot):
    """avoid_intersections=False: the same shot without core.intersection's pass, as core synthesizes
    it with SynthesisSettings(avoid_penetration=False)."""
    from hoi_animator.core.animation import TrainedObject
    from hoi_animator.core.synthesis import SynthesisSettings, synthesize_hand
    from hoi_animator.hoi_addon.actions import read_pose_action
    from hoi_animator.hoi_addon.rig import anatomy_of
    from hoi_animator.hoi_addon.scene_input import read_object_animation

    rig, obj = shot
    assert bpy.ops.hoi.synthesize_hand(avoid_intersections=False) == {'FINISHED'}
    animation, path = read_object_animation(bpy.context.scene, obj, 1, FRAMES)
    plain = synthesize_hand(TrainedObject.load(path), animation, anatomy_of(rig),
                            SynthesisSettings(avoid_penetration=False))
    assert not any(kind == "intersection avoidance" for _, kind, _ in plain.keys)
    written = read_pose_action(rig, frames=range(1, FRAMES + 1))
    assert np.degrees(np.abs(written.angles - plain.angles)).max() < 1e-3
