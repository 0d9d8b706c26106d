"""FBX import (issue #8): File > Import > HOI Hand Animation (``hoi.import_fbx_animation``) and
``hoi fbx-import``, on FBX files of the project's exporter and of rigs the project did not make.

The foreign rigs come from tests/blender/foreign_rigs.py (built with Blender's API alone: Mixamo or
Unreal names, their own curled rest pose, bone rolls and proportions, an arm and tip bones), keyed
with a known curl and written by Blender's FBX exporter with its default options (leaf bones on).
Short animations (8-10 frames) keep every export and import well under a second.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

from sample_scenes._bootstrap import load_addon

load_addon()  # importing the package registers nothing; the ``addon`` fixture does

from hoi_animator.core.anatomy import default_anatomy  # noqa: E402
from hoi_animator.core.fbxmotion import has_bind_pose  # noqa: E402
from hoi_animator.core.handmodel import JOINT_HAS_DOF, SEGMENT_NAMES, angles_from_dict  # noqa: E402
from hoi_animator.core.kinematics import HandPose  # noqa: E402
from hoi_animator.core.naming import bone_names  # noqa: E402
from hoi_animator.core.recording import open_recording  # noqa: E402
from hoi_animator.hoi_addon import fbx_export  # noqa: E402
from hoi_animator.hoi_addon.actions import read_pose_action, write_pose_action  # noqa: E402
from hoi_animator.hoi_addon.rig import anatomy_of, build_hand, find_hands  # noqa: E402
from tests.blender import foreign_rigs  # noqa: E402
from tests.blender.scene_tools import scene_fingerprint  # noqa: E402

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]
N_FRAMES = 8
CURL = np.linspace(0.0, 72.0, 10)  # degrees, one key per frame 1..10 of the foreign rigs


# -- helpers ------------------------------------------------------------------------------------------------------
def hoi(*args, timeout=180):
    """``hoi ARGS`` through the interpreter that has bpy (the child is ``sys.executable``)."""
    return subprocess.run([sys.executable, "-m", "core.cli", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def random_pose(seed=0, frames=N_FRAMES) -> HandPose:
    """Joint angles within +-0.6 rad (away from gimbal lock) and a moving, turning palm."""
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-0.6, 0.6, (frames, 15, 3))
    palm = np.tile(np.eye(4), (frames, 1, 1))
    for f in range(frames):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        a = rng.uniform(0.2, 1.2)
        palm[f, :3, :3] = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    palm[:, :3, 3] = rng.uniform(-0.1, 0.1, (frames, 3))
    return HandPose(palm, angles)


def fresh():
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context


def export_foreign(path, preset="MIXAMO", sides=("right",), scale=0.01, with_object=True, animate=True,
                   rename=None):
    """Build a foreign rig (one or both hands) in a fresh file, key the curl, export with defaults.

    Returns {side: (expected angles (10, 15, 3) radians, fingertips (10, 5, 3) world metres)}.
    rename : {old bone name: new name} applied after keying (a rig of its own names).
    """
    context = fresh()
    rig, truth = None, {}
    for side in sides:
        rig = foreign_rigs.build_foreign_hand(preset, side, scale=scale, armature=rig)
    for side in sides:
        if animate:
            truth[side] = foreign_rigs.key_finger_curl(rig, range(1, 11), CURL, side=side)
    if with_object:
        bpy.ops.mesh.primitive_cube_add(size=0.06, location=(-0.8, 0.0, 1.40))
        cube = context.active_object
        cube.name = "Cup"
        cube.keyframe_insert("location", frame=1)
        cube.location = (-0.8, 0.05, 1.52)
        cube.rotation_euler = (0.0, 0.3, 0.0)
        cube.keyframe_insert("location", frame=10)
        cube.keyframe_insert("rotation_euler", frame=10)
    tips = {}
    if animate:
        for side in sides:
            names = foreign_rigs.truth_of(rig, side)["bones"]
            out = []
            for frame in range(1, 11):
                context.scene.frame_set(frame)
                out.append([np.array(rig.matrix_world @ rig.pose.bones[
                    foreign_rigs.tip_bone_name(names[s])].head) for s in (3, 6, 9, 12, 15)])
            tips[side] = np.array(out)
    if rename:
        for old, new in rename.items():
            rig.data.bones[old].name = new
    context.scene.frame_start, context.scene.frame_end = 1, 10
    context.scene.frame_set(1)
    kwargs = {} if animate else {"bake_anim": False}
    assert bpy.ops.export_scene.fbx(filepath=str(path), **kwargs) == {'FINISHED'}
    return {side: (truth.get(side), tips.get(side)) for side in sides}


def error_line(result) -> str:
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    assert result.stderr.startswith("hoi fbx-import: error: ") and result.stderr.count("\n") == 1, result.stderr
    return result.stderr


def recorded(path):
    """(angles (F, 15, 3), keypoints (F, 21, 3), object poses (F, 4, 4) or None, recording facts)."""
    with open_recording(path) as rec:
        frames = list(rec.iter_frames())
        facts = {"side": rec.hand_side, "fps": rec.fps, "mesh": rec.object_mesh(),
                 "anatomy": rec.attachment("hand_anatomy.json"), "channels": dict(rec.channels)}
    angles = np.array([angles_from_dict(f.hand_joints) for f in frames])
    keypoints = np.array([f.hand_keypoints for f in frames])
    objects = None if frames[0].object_pose is None else np.array([f.object_pose for f in frames])
    return angles, keypoints, objects, facts


@pytest.fixture(scope="module")
def foreign(addon, tmp_path_factory):
    """A Mixamo-named centimetre rig with a cup, exported by Blender with default options, and its
    ``hoi fbx-import`` recording: (fbx, mcap, expected angles, fingertips, the command's result)."""
    folder = tmp_path_factory.mktemp("foreign")
    fbx = folder / "mixamo_curl.fbx"
    angles, tips = export_foreign(fbx)["right"]
    mcap = folder / "mixamo_curl.mcap"
    result = hoi("fbx-import", fbx, "-o", mcap)
    return fbx, mcap, angles, tips, result


# -- round trips --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["RIGIFY", "MIXAMO", "UNREAL"])
def test_project_fbx_round_trip_keeps_joint_angles(addon, tmp_path, preset):
    """HOI Action -> export_hand_fbx (each preset) -> File > Import > HOI Hand Animation: every frame's
    joint angles within 0.05 degrees, the palm where it was, the anatomy as it was, the FBX's objects gone."""
    context = fresh()
    anatomy = default_anatomy("right")
    rig, _ = build_hand(context, anatomy, location=(0.3, -0.2, 0.1))
    pose = random_pose(seed=len(preset))
    write_pose_action(rig, pose, frame_start=1)
    path = tmp_path / f"{preset}.fbx"
    fbx_export.export_hand_fbx(context, str(path), rig=rig, preset=preset)

    assert has_bind_pose(path)  # the skinned mesh brings one: the rest pose is the rig's
    context = fresh()
    assert bpy.ops.hoi.import_fbx_animation(filepath=str(path)) == {'FINISHED'}
    hands = find_hands(context.scene)
    assert len(hands) == 1
    got = read_pose_action(hands[0])
    assert len(got) == N_FRAMES
    error = np.degrees(np.abs(got.angles - pose.angles)).max()
    assert error < 0.05, f"{preset}: joint angles off by {error:.4f} degrees"
    world = pose.palm.copy()
    world[:, :3, 3] += (0.3, -0.2, 0.1)
    assert np.abs(got.palm - world).max() < 1e-5
    assert np.abs(anatomy_of(hands[0]).rest_keypoints - anatomy.rest_keypoints).max() < 1e-5
    # only the new hand (rig and mesh) and its one Action are left of the import
    assert sorted(o.type for o in bpy.data.objects) == ["ARMATURE", "MESH"]
    assert [a.name for a in bpy.data.actions] == [hands[0].animation_data.action.name]
    assert len(bpy.data.armatures) == 1


def test_foreign_mixamo_fbx_matches_the_known_curl(foreign):
    """Blender-built Mixamo rig (own rest pose, rolls, proportions, centimetres, arm, tip bones), keyed
    curl, Blender's exporter with default options -> hoi fbx-import: joint angles within 0.5 degrees of
    the known curl on every frame, fingertips where the rig's tip bones are."""
    fbx, mcap, expected, tips, result = foreign
    assert result.returncode == 0, result.stderr
    assert f"-> {mcap}" in result.stdout and "MIXAMO bones" in result.stdout and "object 'Cup'" in result.stdout
    angles, keypoints, _, facts = recorded(mcap)
    assert len(angles) == len(CURL) and facts["side"] == "right"
    error = np.degrees(np.abs(angles - expected))[:, JOINT_HAS_DOF].max()
    assert error < 0.5, f"joint angles off the known curl by {error:.3f} degrees"
    assert np.degrees(expected[-1, 4, 0]) > 70.0  # the curl is really there (index PIP at frame 10)
    tip_error = np.linalg.norm(keypoints[:, [4, 8, 12, 16, 20]] - tips, axis=-1).max()
    assert tip_error < 1e-4, f"fingertips off by {1e3 * tip_error:.3f} mm"


def test_foreign_recording_carries_the_object_and_feeds_the_prior(foreign, tmp_path):
    """The cup's keyed motion as /object/pose with its mesh; hoi prior build and hoi train read it."""
    fbx, mcap, _, _, result = foreign
    assert result.returncode == 0, result.stderr
    _, _, objects, facts = recorded(mcap)
    assert objects is not None and len(objects) == len(CURL)
    assert np.abs(objects[0, :3, 3] - (-0.8, 0.0, 1.40)).max() < 1e-5
    assert np.abs(objects[-1, :3, 3] - (-0.8, 0.05, 1.52)).max() < 1e-5
    assert np.abs(np.arctan2(objects[-1, 0, 2], objects[-1, 0, 0]) - 0.3) < 1e-4  # rotation about Y
    vertices = facts["mesh"][0]
    assert np.abs(np.abs(vertices).max(axis=0) - 0.03).max() < 1e-6  # the 6 cm cube, object frame
    prior = tmp_path / "prior.npz"
    built = hoi("prior", "build", mcap, "--frames", "0:10", "-o", prior, "-q")
    assert built.returncode == 0, built.stderr
    assert "10 samples of 1 sequences" in built.stdout and prior.is_file()
    model = tmp_path / "cup.hoimodel"
    trained = hoi("train", mcap, "--single-state", "-o", model, "-q")
    assert trained.returncode == 0, trained.stderr
    assert "1 states (single)" in trained.stdout and model.is_file()


def test_foreign_recording_is_read_by_foxglove_reader(foreign):
    """The recording passes Foxglove's TypeScript reader (@mcap/core, tests/ts/read_mcap.mjs)."""
    _, mcap, _, _, result = foreign
    assert result.returncode == 0, result.stderr
    node = shutil.which("node")
    assert node, "node is needed for the @mcap/core check (make setup)"
    run = subprocess.run([node, str(ROOT / "tests" / "ts" / "read_mcap.mjs"), str(mcap)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    [report] = json.loads(run.stdout)
    assert report["ok"]
    assert {c["topic"]: c["messages"] for c in report["channels"]} == {
        "/camera/calibration": 1, "/camera/depth": 10, "/object/pose": 10, "/hand/segments": 10,
        "/hand/keypoints": 10, "/hand/joints": 10}
    assert [a["name"] for a in report["attachments"]] == ["hand_anatomy.json", "object.ply"]


def test_a_mapping_finds_a_rig_of_its_own_names(addon, tmp_path):
    """Unreal rig renamed to names no preset knows: --mapping MAP.json imports it, the curl is recovered."""
    names = bone_names("UNREAL", "right")
    rename = {n: f"Bip01_{i:02d}" for i, n in enumerate(names)}
    fbx = tmp_path / "custom.fbx"
    expected, _ = export_foreign(fbx, preset="UNREAL", scale=1.0, with_object=False, rename=rename)["right"]
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({s: rename[n] for s, n in zip(SEGMENT_NAMES, names)}))
    out = tmp_path / "custom.mcap"
    result = hoi("fbx-import", fbx, "-o", out, "--mapping", mapping, "--side", "right", "-q")
    assert result.returncode == 0, result.stderr
    assert "MAPPING bones" in result.stdout and "no animated object" in result.stdout
    angles, _, objects, _ = recorded(out)
    assert objects is None
    assert np.degrees(np.abs(angles - expected))[:, JOINT_HAS_DOF].max() < 0.5


# -- the operator -------------------------------------------------------------------------------------------------
def test_operator_keeps_what_is_asked_and_undo_takes_it_back(foreign):
    fbx = foreign[0]
    context = fresh()
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.1)  # the user's own object, untouched
    context.scene.frame_end = 5
    before = scene_fingerprint()
    bpy.ops.ed.undo_push(message="before")
    assert bpy.ops.hoi.import_fbx_animation(filepath=str(fbx)) == {'FINISHED'}
    hands = find_hands(context.scene)
    assert len(hands) == 1 and hands[0].name.startswith("HOI mixamo_curl right")
    assert hands[0].animation_data.action.name.startswith("HOI_")
    # by default nothing of the FBX stays: no character, no cup, none of their data
    assert "Cup" not in bpy.data.objects and "Character" not in bpy.data.objects
    assert sorted(o.type for o in bpy.data.objects) == ["ARMATURE", "MESH", "MESH"]  # the hand and the sphere
    assert len(bpy.data.actions) == 1 and len(bpy.data.armatures) == 1
    assert context.scene.frame_end == 10  # widened to the animation
    bpy.ops.ed.undo_push(message="Import HOI Hand Animation")
    assert bpy.ops.ed.undo() == {'FINISHED'}
    assert scene_fingerprint() == before

    assert bpy.ops.hoi.import_fbx_animation(filepath=str(fbx), keep_character=True) == {'FINISHED'}
    assert "Character" in bpy.data.objects and "Cup" not in bpy.data.objects
    assert bpy.ops.hoi.import_fbx_animation(filepath=str(fbx), keep_objects=True) == {'FINISHED'}
    assert "Cup" in bpy.data.objects and bpy.data.objects["Cup"].animation_data.action is not None


def test_operator_refuses_a_bad_file_and_leaves_the_scene(addon, tmp_path):
    fresh()
    bpy.ops.mesh.primitive_cube_add()
    before = scene_fingerprint()
    text = tmp_path / "notes.fbx"
    text.write_text("not an fbx")
    with pytest.raises(RuntimeError, match="notes.fbx: is not an FBX file"):
        bpy.ops.hoi.import_fbx_animation(filepath=str(text))
    assert scene_fingerprint() == before


# -- bad input ----------------------------------------------------------------------------------------------------
def test_fbx_without_a_recognisable_hand_lists_its_bones(addon, tmp_path):
    context = fresh()
    arm = bpy.data.objects.new("Robot", bpy.data.armatures.new("Robot"))
    context.scene.collection.objects.link(arm)
    context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for i, name in enumerate(("Base", "Link1", "Gripper")):
        bone = arm.data.edit_bones.new(name)
        bone.head, bone.tail = (0, 0, i * 0.1), (0, 0, i * 0.1 + 0.1)
    bpy.ops.object.mode_set(mode="OBJECT")
    arm.keyframe_insert("location", frame=1)
    fbx = tmp_path / "robot.fbx"
    assert bpy.ops.export_scene.fbx(filepath=str(fbx)) == {'FINISHED'}
    line = error_line(hoi("fbx-import", fbx, "-o", tmp_path / "o.mcap"))
    assert "has no recognisable hand" in line and all(f"'{n}'" in line for n in ("Base", "Link1", "Gripper"))
    assert "--mapping MAP.json" in line and '"palm"' in line
    before = scene_fingerprint()
    with pytest.raises(RuntimeError, match="no recognisable hand.*Bone Mapping"):
        bpy.ops.hoi.import_fbx_animation(filepath=str(fbx))
    assert scene_fingerprint() == before  # the importer's objects were removed again
    assert not (tmp_path / "o.mcap").exists()


def test_mapping_naming_missing_bones_names_them(foreign, tmp_path):
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({"palm": "mixamorig:RightHand", "index_pp": "RightIndexProximal"}))
    line = error_line(hoi("fbx-import", foreign[0], "-o", tmp_path / "o.mcap", "--mapping", mapping))
    assert "the bone mapping names bones that armature 'Character' does not have: 'RightIndexProximal' " \
           "(for index_pp)" in line


def test_two_handed_fbx_asks_which_hand_or_imports_both(addon, tmp_path):
    fbx = tmp_path / "both.fbx"
    truth = export_foreign(fbx, sides=("right", "left"), with_object=False)
    line = error_line(hoi("fbx-import", fbx, "-o", tmp_path / "two.mcap"))
    assert "holds a right hand" in line and "a left hand" in line and "--side right|left" in line
    assert "--side both" in line

    result = hoi("fbx-import", fbx, "-o", tmp_path / "two.mcap", "--side", "both", "-q")
    assert result.returncode == 0, result.stderr
    assert not (tmp_path / "two.mcap").exists()
    for side in ("right", "left"):
        angles, _, _, facts = recorded(tmp_path / f"two_{side}.mcap")
        assert facts["side"] == side
        assert np.degrees(np.abs(angles - truth[side][0]))[:, JOINT_HAS_DOF].max() < 0.5

    result = hoi("fbx-import", fbx, "-o", tmp_path / "left.mcap", "--side", "left", "-q")
    assert result.returncode == 0, result.stderr
    assert recorded(tmp_path / "left.mcap")[3]["side"] == "left"

    fresh()
    assert bpy.ops.hoi.import_fbx_animation(filepath=str(fbx), side='BOTH') == {'FINISHED'}
    assert sorted(h["hoi_hand"] for h in find_hands(bpy.context.scene)) == ["left", "right"]


def test_fbx_without_animation_is_refused(addon, tmp_path):
    fbx = tmp_path / "still.fbx"
    export_foreign(fbx, with_object=False, animate=False)
    line = error_line(hoi("fbx-import", fbx, "-o", tmp_path / "o.mcap"))
    assert "still.fbx: has no animation: the armature 'Character' carries no keyed motion" in line
    assert "Bake Animation" in line
    fresh()
    before = scene_fingerprint()
    with pytest.raises(RuntimeError, match="has no animation"):
        bpy.ops.hoi.import_fbx_animation(filepath=str(fbx))
    assert scene_fingerprint() == before


def test_missing_file_and_non_fbx_through_the_command(tmp_path):
    line = error_line(hoi("fbx-import", tmp_path / "gone.fbx", "-o", tmp_path / "o.mcap"))
    assert f"{tmp_path / 'gone.fbx'}: no such FBX file" in line
    (tmp_path / "a.fbx").write_text("; FBX 7.4.0 project file\n")
    line = error_line(hoi("fbx-import", tmp_path / "a.fbx", "-o", tmp_path / "o.mcap"))
    assert "is an ASCII FBX file" in line
    assert not os.path.exists(tmp_path / "o.mcap")


def test_bone_names_as_importers_leave_them_and_partial_hands(addon):
    """Namespaces, .001 suffixes, case and DEF- are tolerated; a partial preset hand names what is missing."""
    from hoi_animator.core.errors import HandNotFoundError
    from hoi_animator.hoi_addon.foreign_rig import match_hand_bones

    mixamo = [n.replace("mixamorig:", "mixamorig5:") for n in bone_names("MIXAMO", "left")]
    hand = match_hand_bones(["Hips"] + mixamo)
    assert (hand.side, hand.preset, hand.bones["palm"]) == ("left", "MIXAMO", "mixamorig5:LeftHand")
    plain = [n.split(":")[1] + ".001" for n in bone_names("MIXAMO", "right")]
    assert match_hand_bones(plain).bones["little_dp"] == "RightHandPinky3.001"
    rigify = ["DEF-" + n for n in bone_names("RIGIFY", "right")] + list(bone_names("RIGIFY", "right"))
    assert match_hand_bones(rigify).bones["index_pp"] == "f_index.01.R"  # the exact name first
    assert match_hand_bones([n.upper() for n in bone_names("UNREAL", "right")]).preset == "UNREAL"
    with pytest.raises(HandNotFoundError, match=r"only part of a hand under the UNREAL names \(13 of 16 bones"
                                                r".*missing 'pinky_01_r', 'pinky_02_r', 'pinky_03_r'"):
        match_hand_bones(bone_names("UNREAL", "right")[:13])


def test_several_animated_objects_ask_which(addon, tmp_path):
    fbx = tmp_path / "two_objects.fbx"
    export_foreign(fbx, scale=1.0)  # the Cup
    bpy.ops.mesh.primitive_cube_add(size=0.02, location=(0.0, 0.0, 1.0))
    lid = bpy.context.active_object
    lid.name = "Lid"
    lid.keyframe_insert("location", frame=1)
    lid.location.z += 0.05
    lid.keyframe_insert("location", frame=10)
    # one take with every object's motion (Blender's default writes a take per object and Action, and
    # its importer gives each object the first take it has: the Lid would move with the Cup's keys)
    assert bpy.ops.export_scene.fbx(filepath=str(fbx), bake_anim_use_all_actions=False,
                                    bake_anim_use_nla_strips=False) == {'FINISHED'}
    line = error_line(hoi("fbx-import", fbx, "-o", tmp_path / "o.mcap"))
    assert "several animated objects ('Cup', 'Lid')" in line and "--object NAME" in line and "--no-object" in line
    result = hoi("fbx-import", fbx, "-o", tmp_path / "o.mcap", "--object", "Lid", "-q")
    assert result.returncode == 0, result.stderr
    assert "object 'Lid'" in result.stdout
    objects = recorded(tmp_path / "o.mcap")[2]
    assert np.abs(objects[-1, :3, 3] - (0.0, 0.0, 1.05)).max() < 1e-5


def test_several_takes_and_another_frame_rate_are_warned_about(foreign):
    """Blender's default export writes a take per object and Action; the import says which it read.
    A file at another frame rate than the scene's keeps the scene's and says so."""
    fbx, _, _, _, result = foreign
    assert "warning: mixamo_curl.fbx holds 3 takes" in result.stdout
    assert "warning: mixamo_curl.fbx has no bind pose (no skinned mesh)" in result.stdout
    context = fresh()
    context.scene.render.fps = 30
    op = bpy.ops.hoi.import_fbx_animation
    assert op(filepath=str(fbx)) == {'FINISHED'}
    assert context.scene.render.fps == 30 and context.scene.render.fps_base == 1.0
    from hoi_animator.hoi_addon.fbx_import import iter_import_fbx_animation
    from hoi_animator.hoi_addon.runner import run_job
    summary = run_job(iter_import_fbx_animation(context, str(fbx)), out=lambda line: None)
    assert any("runs at 24 fps and the scene at 30 fps" in w for w in summary["warnings"])
    assert any("holds 3 takes" in w for w in summary["warnings"])


def test_two_characters_with_a_right_hand_ask_for_the_armature(addon, tmp_path):
    fresh()
    hero = foreign_rigs.build_foreign_hand("MIXAMO", "right", name="Hero", scale=0.01)
    villain = foreign_rigs.build_foreign_hand("UNREAL", "right", name="Villain", roll_deg=-50.0)
    foreign_rigs.key_finger_curl(hero, range(1, 11), CURL)
    expected = foreign_rigs.key_finger_curl(villain, range(1, 11), CURL[::-1])
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 10
    bpy.context.scene.frame_set(10)  # Villain's rest (curl 0): an FBX without a mesh has no bind pose
    fbx = tmp_path / "duel.fbx"
    assert bpy.ops.export_scene.fbx(filepath=str(fbx)) == {'FINISHED'}
    line = error_line(hoi("fbx-import", fbx, "-o", tmp_path / "o.mcap"))
    assert "several armatures have a right hand ('Hero', 'Villain')" in line and "--armature NAME" in line
    result = hoi("fbx-import", fbx, "-o", tmp_path / "o.mcap", "--armature", "Villain", "--no-object", "-q")
    assert result.returncode == 0, result.stderr
    assert "of 'Villain' (UNREAL bones" in result.stdout
    angles = recorded(tmp_path / "o.mcap")[0]
    assert np.degrees(np.abs(angles - expected))[:, JOINT_HAS_DOF].max() < 0.5
