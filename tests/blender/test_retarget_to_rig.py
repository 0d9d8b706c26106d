"""Retarget to Rig (hoi.retarget_to_rig): a HOI Action on a Mixamo- and an Unreal-named character hand.

The characters come from ``foreign_rigs.build_foreign_hand``: Blender-built rigs with their own rest pose
(curled, spread, T-pose), bone rolls, leaning bone axes, proportions, an arm above the hand and tip bones.
Fingertips are measured through the depsgraph on every frame (``scene.frame_set``), independently of
the operator: the character's tip bones' heads against the HOI hand's distal bones' tails.
"""

import json

import bpy
import numpy as np
import pytest

from sample_scenes._bootstrap import load_addon

load_addon()  # foreign_rigs imports the add-on's core as hoi_animator.core
from tests.blender import foreign_rigs  # noqa: E402

pytestmark = pytest.mark.blender

FRAMES = 6  # frames of the HOI Action (1..6)
TIP_TOLERANCE = 1e-3  # metres: the bound on every frame


@pytest.fixture
def hand(fresh_file):
    return make_hand(fresh_file)


def make_hand(context, side="right"):
    """A HOI hand away from the origin with an Action of varied curl and spread and a moving palm."""
    from hoi_animator.core.anatomy import default_anatomy
    from hoi_animator.core.kinematics import HandPose
    from hoi_animator.core.transforms import joint_rotation, make_transform
    from hoi_animator.hoi_addon.actions import write_pose_action
    from hoi_animator.hoi_addon.rig import build_hand

    from hoi_animator.core.kinematics import mirror_angles

    rig, _ = build_hand(context, default_anatomy(side), location=(0.3, 0.5, 1.0))
    t = np.linspace(0.0, 1.0, FRAMES)
    angles = np.zeros((FRAMES, 15, 3))
    angles[..., 0] = np.radians(70.0) * t[:, None] * np.linspace(0.6, 1.2, 15)  # curl, finger by finger
    angles[:, [3, 6, 9, 12], 1] = np.radians(15.0) * np.sin(3.0 * t)[:, None] * [-1.0, 0.0, 1.0, 1.5]  # spread
    angles[:, 0, 1] = -np.radians(35.0) * t  # the thumb swings out
    angles[:, 0, 2] = np.radians(8.0) * t
    palm = make_transform(joint_rotation(np.c_[0.5 * t, 0.3 * t, -0.2 * t]), np.c_[0.02 * t, 0 * t, 0.01 * t])
    if side == "left":
        angles = mirror_angles(angles)
    write_pose_action(rig, HandPose(palm, angles), frame_start=1)
    return rig


def character(preset, side="right", **kwargs):
    return foreign_rigs.build_foreign_hand(preset, side, name=f"{preset.title()} Character", **kwargs)


def select(hand, *others, active=None):
    view_layer = bpy.context.view_layer
    for obj in view_layer.objects:
        obj.select_set(False)
    for obj in (hand, *others):
        if obj is not None:
            obj.select_set(True)
    view_layer.objects.active = active if active is not None else hand


def retarget(hand, target, **kwargs):
    select(hand, target)
    return bpy.ops.hoi.retarget_to_rig(**kwargs)


def _world(obj, vector):
    matrix = np.array(obj.matrix_world)
    return matrix[:3, :3] @ np.asarray(vector, dtype=float) + matrix[:3, 3]


def measure(hand, target, frames=range(1, FRAMES + 1), side="right"):
    """Per frame through the depsgraph: (HOI fingertips (F, 5, 3), character fingertips (F, 5, 3),
    character wrist (F, 3), character hand bone world rotation (F, 3, 3)), metres."""
    from hoi_animator.core.naming import bone_names
    from hoi_animator.hoi_addon.foreign_rig import find_hand_bones

    ours = bone_names("RIGIFY", side)
    theirs = find_hand_bones(target, side).names()
    scene = bpy.context.scene
    out = ([], [], [], [])
    for frame in frames:
        scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        h, c = hand.evaluated_get(depsgraph), target.evaluated_get(depsgraph)
        out[0].append([_world(h, h.pose.bones[ours[s]].tail) for s in (3, 6, 9, 12, 15)])
        # the fingertip is the tip bone's head (Mixamo's RightHandIndex4), a child of the distal bone
        out[1].append([_world(c, c.pose.bones[theirs[s]].children[0].head) for s in (3, 6, 9, 12, 15)])
        out[2].append(_world(c, c.pose.bones[theirs[0]].head))
        rotation = np.array(c.matrix_world)[:3, :3] @ np.array(c.pose.bones[theirs[0]].matrix)[:3, :3]
        out[3].append(rotation / np.linalg.norm(rotation[:, 0]))
    return tuple(np.array(a) for a in out)


def curves_of(obj):
    from hoi_animator.hoi_addon.actions import _fcurves_of

    return _fcurves_of(obj, obj.animation_data.action)


def fingerprint():
    """What a cancelled retargeting must leave as it was (the pose evaluated on the current frame)."""
    scene = bpy.context.scene
    scene.frame_set(scene.frame_current)  # a pose set by script is only re-evaluated on a frame change
    state = {
        "objects": sorted(o.name for o in bpy.data.objects),
        "actions": sorted((a.name, a.use_fake_user, a.users) for a in bpy.data.actions),
        "selected": sorted(o.name for o in bpy.context.selected_objects),
        "active": getattr(bpy.context.view_layer.objects.active, "name", None),
        "frame": bpy.context.scene.frame_current,
    }
    for obj in bpy.data.objects:
        if obj.type == 'ARMATURE':
            anim = obj.animation_data
            state[obj.name] = (getattr(getattr(anim, "action", None), "name", None),
                               [(p.name, p.rotation_mode, tuple(np.round(np.array(p.matrix_basis), 9).ravel()))
                                for p in obj.pose.bones])
    return state


# -- the round trip: fingertips on every frame ------------------------------------------------------------------------
@pytest.mark.parametrize("preset, kwargs", [
    ("MIXAMO", dict(roll_deg=30.0, scale=0.01)),  # a centimetre rig, turned and parented like an FBX import
    ("UNREAL", dict(roll_deg=-55.0, proportions={"thumb": 0.9, "index": 1.1, "middle": 0.95, "ring": 1.08,
                                                 "little": 0.88})),
])
def test_fingertips_land_on_the_hoi_fingertips_on_every_frame(hand, preset, kwargs):
    target = character(preset, **kwargs)
    if preset == "MIXAMO":
        parent = bpy.data.objects.new("Character Root", None)
        bpy.context.scene.collection.objects.link(parent)
        parent.location, parent.rotation_euler = (0.4, -0.2, 0.1), (0.0, 0.0, np.radians(25.0))
        target.parent = parent
        target.rotation_euler = (np.radians(90.0), 0.0, 0.0)
    if preset == "UNREAL":  # rotation modes of the character's own choosing are kept and keyed
        modes = {"index_01_r": 'ZXY', "index_02_r": 'XYZ', "thumb_01_r": 'AXIS_ANGLE', "pinky_03_r": 'YZX'}
        for name, mode in modes.items():
            target.pose.bones[name].rotation_mode = mode
    before_tips = measure(hand, target, frames=[1])[1]
    assert retarget(hand, target, hand_location=True) == {'FINISHED'}
    hoi_tips, tips, _, _ = measure(hand, target)
    miss = np.linalg.norm(tips - hoi_tips, axis=-1)  # (F, 5)
    assert miss.max() < TIP_TOLERANCE, f"fingertips miss by up to {miss.max() * 1000:.3f} mm"
    assert np.linalg.norm(before_tips[0] - hoi_tips[0], axis=-1).min() > 0.05  # they did have to move
    # proportions differ: the character's fingers are not the HOI hand's
    from hoi_animator.core.anatomy import Anatomy
    from hoi_animator.hoi_addon.rig import anatomy_of
    theirs = Anatomy.from_json(foreign_rigs.truth_of(target)["anatomy"]).segment_lengths
    assert np.abs(theirs - anatomy_of(hand).segment_lengths).max() > 0.003

    action = target.animation_data.action
    assert action.name == f"HOI_{target.name}_1"
    from hoi_animator.hoi_addon.foreign_rig import find_hand_bones
    names = set(find_hand_bones(target, "right").names())
    animated = {path.split('"')[1] for path, _ in curves_of(target)}
    assert animated == names  # only the hand's 16 bones, each of them
    if preset == "UNREAL":
        for name, mode in modes.items():
            assert target.pose.bones[name].rotation_mode == mode
        channels = {path.rsplit(".", 1)[1] for path, _ in curves_of(target) if '"thumb_01_r"' in path}
        assert "rotation_axis_angle" in channels


def test_a_left_hand_onto_a_two_handed_character_keys_only_its_left_hand(fresh_file):
    """A character with both hands (as Mixamo's are): the HOI hand's side is found and only its bones keyed."""
    hand = make_hand(fresh_file, "left")
    target = character("MIXAMO", "left", roll_deg=40.0)
    foreign_rigs.build_foreign_hand("MIXAMO", "right", armature=target)
    right = [(p.name, tuple(p.matrix_basis.col[3]), tuple(p.rotation_quaternion))
             for p in target.pose.bones if "Right" in p.name]
    assert retarget(hand, target, hand_location=True) == {'FINISHED'}
    hoi_tips, tips, _, _ = measure(hand, target, side="left")
    assert np.linalg.norm(tips - hoi_tips, axis=-1).max() < TIP_TOLERANCE
    animated = {path.split('"')[1] for path, _ in curves_of(target)}
    assert len(animated) == 16 and all("LeftHand" in name for name in animated)
    assert [(p.name, tuple(p.matrix_basis.col[3]), tuple(p.rotation_quaternion))
            for p in target.pose.bones if "Right" in p.name] == right


def test_rotation_only_keeps_the_wrist_on_the_arm_and_the_hand_shape(hand):
    """The default keys no hand location: the wrist stays where the arm puts it, the palm turns as the HOI
    palm does, and the fingertips sit around the wrist exactly as with Hand Location."""
    target = character("MIXAMO", roll_deg=20.0)
    wrist_before = measure(hand, target, frames=[1])[2][0]
    assert retarget(hand, target) == {'FINISHED'}
    _, tips_rot, wrist_rot, palm_rot = measure(hand, target)
    assert np.abs(wrist_rot - wrist_before).max() < 1e-6
    action = target.animation_data.action
    assert not any(path.endswith("location") and '"mixamorig:RightHand"' in path for path, _ in curves_of(target))

    assert retarget(hand, target, hand_location=True) == {'FINISHED'}
    assert action.use_fake_user and target.animation_data.action.name == f"HOI_{target.name}_2"
    _, tips_loc, wrist_loc, palm_loc = measure(hand, target)
    np.testing.assert_allclose(palm_rot, palm_loc, atol=1e-5)
    assert np.abs((tips_rot - wrist_rot[:, None]) - (tips_loc - wrist_loc[:, None])).max() < 1e-5
    assert np.abs(wrist_loc - wrist_before).max() > 0.1  # with the location the hand left the arm


def test_the_characters_action_is_kept_and_the_frame_range_is_honoured(hand):
    target = character("MIXAMO")
    expected = foreign_rigs.key_finger_curl(target, [1, 10], [0.0, 40.0])
    assert expected.shape == (2, 15, 3)
    previous = target.animation_data.action
    name, keyed = previous.name, sorted(curves_of(target))
    assert retarget(hand, target, use_action_range=False, frame_start=3, frame_end=5) == {'FINISHED'}
    assert previous.name == name and previous.use_fake_user
    target.animation_data.action = previous  # the old motion is all there
    assert sorted(curves_of(target)) == keyed
    new = bpy.data.actions[f"HOI_{target.name}_1"]
    target.animation_data.action = new
    frames = {tuple(np.round([k.co[0] for k in fc.keyframe_points], 6)) for fc in curves_of(target).values()}
    assert frames == {(3.0, 4.0, 5.0)}


def test_the_exported_fbx_carries_the_hand_motion(hand, tmp_path):
    """Blender's FBX exporter (the selected character, leaf bones on, its current Action baked on every
    frame) writes the character; reimported, its fingertips are where they were in the scene."""
    target = character("MIXAMO", scale=0.01)
    assert retarget(hand, target, hand_location=True) == {'FINISHED'}
    _, tips, _, _ = measure(hand, target)
    select(target, active=target)
    path = tmp_path / "character.fbx"
    assert bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, object_types={'ARMATURE'},
                                    bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
                                    # the default simplification (1.0) drops keys: 0.9 mm off on the last frame
                                    bake_anim_simplify_factor=0.0) == {'FINISHED'}
    bpy.ops.wm.read_homefile(use_empty=True)
    # anim_offset 0: the importer's default (1) would shift every key one frame later
    assert bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0) == {'FINISHED'}
    (imported,) = [o for o in bpy.context.scene.objects if o.type == 'ARMATURE']
    from hoi_animator.hoi_addon.foreign_rig import find_hand_bones
    names = find_hand_bones(imported, "right").names()
    scene = bpy.context.scene
    for f in range(FRAMES):
        scene.frame_set(f + 1)
        c = imported.evaluated_get(bpy.context.evaluated_depsgraph_get())
        # the distal bone's tip child (RightHandIndex4) keeps its head at the fingertip
        got = np.array([_world(c, [ch for ch in c.pose.bones[names[s]].children
                                     if "4" in ch.name][0].head) for s in (3, 6, 9, 12, 15)])
        miss = np.linalg.norm(got - tips[f], axis=-1).max()
        assert miss < TIP_TOLERANCE, f"frame {f + 1}: a reimported fingertip misses by {miss * 1000:.3f} mm"


def test_undo_removes_the_new_action(hand):
    from hoi_animator.operators.retarget_to_rig import HOI_OT_retarget_to_rig

    assert {'REGISTER', 'UNDO'} <= HOI_OT_retarget_to_rig.bl_options
    target = character("UNREAL")
    foreign_rigs.key_finger_curl(target, [1, 4], [0.0, 30.0])
    select(hand, target)
    before = fingerprint()
    bpy.ops.ed.undo_push(message="before retargeting")
    assert bpy.ops.hoi.retarget_to_rig() == {'FINISHED'}
    assert "HOI_Unreal Character_1" in bpy.data.actions
    bpy.ops.ed.undo_push(message="Retarget to Rig")  # what the UI pushes after an UNDO operator finishes
    assert bpy.ops.ed.undo() == {'FINISHED'}
    assert "HOI_Unreal Character_1" not in bpy.data.actions
    assert fingerprint() == before


# -- bad input: a clear message, nothing changed ----------------------------------------------------------------------
def test_no_hoi_hand_selected(hand):
    target = character("MIXAMO")
    select(None, target, active=target)
    before = fingerprint()
    assert not bpy.ops.hoi.retarget_to_rig.poll()
    with pytest.raises(RuntimeError, match="select the HOI hand whose Action to retarget and the character's "):
        bpy.ops.hoi.retarget_to_rig()
    assert fingerprint() == before


@pytest.mark.parametrize("case, message", [
    ("two hands, none active", r"several HOI hands are selected \('HOI Hand', 'HOI Hand\.001'\): make the one to "
                               r"retarget from the active object"),
    ("nothing else selected", r"no target armature: select the character's armature together with the HOI hand "
                              r"'HOI Hand', or give its name as the Target"),
    ("target is a mesh", r"object 'HOI Hand Mesh' is a mesh, not an armature: give the character's armature"),
    ("unknown target", r"no object 'Nobody' in scene"),
    ("no hand bones", r"armature 'Robot' has no recognisable right hand \(no Rigify, Mixamo or Unreal hand bone "
                      r"names\); its 3 bones are 'Base', 'Jaw', 'Claw'; give a bone mapping: a JSON file .* as Retarget "
                      r"to Rig's Bone Mapping file"),
    ("mapping names missing bones", r"the bone mapping names bones that armature 'Mixamo Character' does not "
                                    r"have: 'mixamorig:RightPalm' \(for palm\); its bones are"),
    ("malformed mapping", r"map\.json: the bone mapping is not valid JSON"),
    ("no action", r"HOI hand 'HOI Hand' has no Action to retarget: give it motion first"),
    ("other side asked", r"the sides differ: HOI hand 'HOI Hand' is a right hand but the target side is left"),
    ("left character", r"the sides differ: HOI hand 'HOI Hand' is a right hand but armature 'Mixamo Character' "
                       r"has a left hand \(MIXAMO names, 'mixamorig:LeftHand'\)"),
    ("end before start", r"the frame range 5-2 ends before it starts"),
    ("uneven scale", r"armature 'Mixamo Character': its transform scales unevenly.*Apply > Scale"),
    ("connected hand bone", r"the hand bone 'mixamorig:RightHand' is connected to its parent "
                            r"'mixamorig:RightForeArm', so its location cannot be keyed: turn off Hand Location"),
    ("no inherited rotation", r"armature 'Mixamo Character': bone 'mixamorig:RightHandIndex2' does not inherit its "
                              r"parent's rotation and scale fully: turn on Inherit Rotation"),
    ("no local location", r"armature 'Mixamo Character': bone 'mixamorig:RightHand' has Local Location off; .*turn "
                          r"on Local Location"),
])
def test_bad_input_is_refused_with_a_clear_message(hand, tmp_path, case, message):
    kwargs = {}
    target = None
    active = None
    if case == "two hands, none active":
        from hoi_animator.core.anatomy import default_anatomy
        from hoi_animator.hoi_addon.rig import build_hand
        target, _ = build_hand(bpy.context, default_anatomy("right"))
        active = _plain_armature("Robot", ("Base",))
    elif case == "nothing else selected":
        pass
    elif case == "target is a mesh":
        kwargs["target"] = "HOI Hand Mesh"
    elif case == "unknown target":
        kwargs["target"] = "Nobody"
    elif case == "no hand bones":
        target = _plain_armature("Robot", ("Base", "Jaw", "Claw"))
    elif case in ("mapping names missing bones", "malformed mapping"):
        target = character("MIXAMO")
        mapping = tmp_path / "map.json"
        mapping.write_text(json.dumps({"palm": "mixamorig:RightPalm"}) if case.startswith("mapping") else "{palm")
        kwargs["mapping_path"] = str(mapping)
    elif case == "no action":
        target = character("MIXAMO")
        hand.animation_data.action.use_fake_user = True
        hand.animation_data.action = None
    elif case == "other side asked":
        target = character("MIXAMO")
        kwargs["side"] = 'LEFT'
    elif case == "left character":
        target = foreign_rigs.build_foreign_hand("MIXAMO", "left", name="Mixamo Character")
    elif case == "end before start":
        target = character("MIXAMO")
        kwargs.update(use_action_range=False, frame_start=5, frame_end=2)
    elif case == "uneven scale":
        target = character("MIXAMO")
        target.scale = (1.0, 1.5, 1.0)
    elif case == "connected hand bone":
        target = character("MIXAMO")
        _connect(target, "mixamorig:RightHand")
        kwargs["hand_location"] = True
    elif case == "no inherited rotation":
        target = character("MIXAMO")
        target.data.bones["mixamorig:RightHandIndex2"].use_inherit_rotation = False
    elif case == "no local location":
        target = character("MIXAMO")
        target.data.bones["mixamorig:RightHand"].use_local_location = False
        kwargs["hand_location"] = True
    select(hand, target, active=active)
    before = fingerprint()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.hoi.retarget_to_rig(**kwargs)
    assert fingerprint() == before


def test_connected_finger_roots_are_keyed_in_rotation_and_warned_about(hand):
    """A root connected to the hand bone cannot take the gap's location: the Action is written, the
    warning names the bone and the miss, and the other fingers are still exact."""
    from hoi_animator.hoi_addon.rig_retarget import retarget_to_rig

    target = character("MIXAMO")
    _connect(target, "mixamorig:RightHandIndex1")
    select(hand, target)
    result = retarget_to_rig(bpy.context, hand, target, hand_location=True)
    (warning,) = result.warnings
    assert "'mixamorig:RightHandIndex1' are connected to the hand bone" in warning
    assert "disconnect them (Bone Properties > Relations)" in warning
    hoi_tips, tips, _, _ = measure(hand, target)
    miss = np.linalg.norm(tips - hoi_tips, axis=-1)
    assert miss[:, 1].max() > TIP_TOLERANCE  # the index finger misses by the gap
    assert np.delete(miss, 1, axis=1).max() < TIP_TOLERANCE
    np.testing.assert_allclose(miss, result.tip_miss, atol=1e-6)  # the reported miss is the real one
    assert not any("RightHandIndex1" in path and path.endswith("location") for path, _ in curves_of(target))


def test_a_mapping_file_finds_renamed_bones(hand, tmp_path):
    """A character with names of no preset retargets through a mapping JSON, fingertips on the HOI hand's."""
    from hoi_animator.core.handmodel import SEGMENT_NAMES

    target = character("UNREAL")
    mapping = {}
    for segment, bone in zip(SEGMENT_NAMES, foreign_rigs.truth_of(target)["bones"]):
        target.data.bones[bone].name = mapping[segment] = f"Bip_{segment}"
    path = tmp_path / "bip.json"
    path.write_text(json.dumps(mapping))
    select(hand, target)
    assert bpy.ops.hoi.retarget_to_rig(mapping_path=str(path), hand_location=True) == {'FINISHED'}
    # measure() finds bones by preset; here by the mapping
    scene = bpy.context.scene
    from hoi_animator.core.naming import bone_names
    ours = bone_names("RIGIFY", "right")
    for frame in range(1, FRAMES + 1):
        scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        h, c = hand.evaluated_get(depsgraph), target.evaluated_get(depsgraph)
        for s in (3, 6, 9, 12, 15):
            tip = _world(c, c.pose.bones[mapping[SEGMENT_NAMES[s]]].children[0].head)
            assert np.linalg.norm(tip - _world(h, h.pose.bones[ours[s]].tail)) < TIP_TOLERANCE


def _plain_armature(name, bones):
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    for i, bone_name in enumerate(bones):
        bone = data.edit_bones.new(bone_name)
        bone.head, bone.tail = (0.0, 0.1 * i, 0.0), (0.0, 0.1 * i + 0.05, 0.0)
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def _connect(obj, bone_name):
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    bone = obj.data.edit_bones[bone_name]
    bone.parent.tail = bone.head
    bone.use_connect = True
    bpy.ops.object.mode_set(mode='OBJECT')
