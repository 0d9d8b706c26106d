"""FBX export: round trip through Blender's importer, assimp's view of the file, bad input.

Every test starts from a fresh empty file (``fresh_file``) and uses short
animations (8 frames) so the suite stays fast.
"""

import os
import re
from types import SimpleNamespace

import bpy
import numpy as np
import pytest

from tests.blender import fbx_tools

from sample_scenes._bootstrap import load_addon

load_addon()  # importing the package registers nothing; the ``addon`` fixture does

from hoi_animator.core.anatomy import default_anatomy  # noqa: E402
from hoi_animator.core.errors import ExportError, InvalidInputError, SceneError  # noqa: E402
from hoi_animator.core.kinematics import HandPose, inverse_kinematics  # noqa: E402
from hoi_animator.core.naming import bone_names  # noqa: E402
from hoi_animator.hoi_addon import fbx_export  # noqa: E402
from hoi_animator.hoi_addon.actions import write_pose_action  # noqa: E402
from hoi_animator.hoi_addon.rig import build_hand  # noqa: E402
from hoi_animator.operators.export_fbx import HOI_OT_export_fbx  # noqa: E402


pytestmark = pytest.mark.blender

N_FRAMES = 8
NO_HAND = "no HOI hand in the scene: add one with Add > HOI Hand"

# assimp is part of the test environment (make setup installs assimp-utils): its absence
# fails these tests (fbx_tools raises), it never skips them


# -- helpers ------------------------------------------------------------------------------------------------------

def random_pose(seed=0, frames=N_FRAMES) -> HandPose:
    """Random poses away from gimbal lock (|abduction| <= 35 deg), with palm motion."""
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-0.6, 0.6, (frames, 15, 3))
    palm = np.tile(np.eye(4), (frames, 1, 1))
    axes = rng.normal(size=(frames, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    palm[:, :3, :3] = _axis_angle(axes, rng.uniform(0.2, 1.2, frames))
    palm[:, :3, 3] = rng.uniform(-0.1, 0.1, (frames, 3))
    return HandPose(palm, angles)


def _axis_angle(axes, angles):
    k = np.zeros(axes.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -axes[..., 2], axes[..., 1], -axes[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    a = angles[..., None, None]
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)


def animated_hand(context, side="right", location=(0.3, -0.2, 0.1), seed=0, name="HOI Hand"):
    rig, mesh = build_hand(context, default_anatomy(side), name=name, location=location)
    pose = random_pose(seed)
    write_pose_action(rig, pose, frame_start=1)
    return rig, mesh, pose


def world_bone_matrices(context, armature, names, frames) -> np.ndarray:
    """(F, 16, 4, 4) float64 world matrices (object matrix_world @ pose_bone.matrix) per frame."""
    out = []
    for frame in frames:
        context.scene.frame_set(frame)
        world = armature.matrix_world
        out.append([np.array(world @ armature.pose.bones[n].matrix, dtype=float) for n in names])
    return np.array(out)


def rotation_angle_deg(a, b) -> np.ndarray:
    """Angle of the relative rotation between the rotation parts of a and b (columns normalised).

    Uses ||Ra - Rb||_F = 2 sqrt(2) sin(theta / 2), which stays accurate for tiny
    angles, unlike arccos of the trace.
    """
    ra = a[..., :3, :3] / np.linalg.norm(a[..., :3, :3], axis=-2, keepdims=True)
    rb = b[..., :3, :3] / np.linalg.norm(b[..., :3, :3], axis=-2, keepdims=True)
    s = np.linalg.norm(ra - rb, axis=(-2, -1)) / (2.0 * np.sqrt(2.0))
    return np.degrees(2.0 * np.arcsin(np.clip(s, 0.0, 1.0)))


def fcurve_paths(action) -> list:
    """(data_path, index, n_keys, group) of every F-Curve of a (layered or legacy) Action."""
    out = []
    bags = []
    if hasattr(action, "layers") and len(action.layers):
        for layer in action.layers:
            for strip in layer.strips:
                bags.extend(strip.channelbags)
    elif hasattr(action, "fcurves"):
        bags.append(action)
    for bag in bags:
        for fc in bag.fcurves:
            out.append((fc.data_path, fc.array_index, len(fc.keyframe_points),
                        fc.group.name if fc.group else None))
    return sorted(out)


def fingerprint(context) -> dict:
    """Everything an export could disturb in the user's scene."""
    scene, view_layer = context.scene, context.view_layer
    view_layer.update()  # matrix_world of children is stale until the depsgraph is evaluated
    objects = {}
    for obj in scene.objects:
        entry = {
            "type": obj.type, "parent": obj.parent.name if obj.parent else None,
            "selected": obj.select_get(), "mode": obj.mode,
            "matrix": tuple(round(v, 9) for row in obj.matrix_world for v in row),
            "vertex_groups": [g.name for g in obj.vertex_groups],
            "modifiers": [(m.name, m.type, m.show_viewport) for m in obj.modifiers],
        }
        if obj.type == 'ARMATURE':
            entry["bones"] = [b.name for b in obj.data.bones]
            entry["pose_bones"] = [(p.name, p.rotation_mode) for p in obj.pose.bones]
            ad = obj.animation_data
            entry["action"] = ad.action.name if ad and ad.action else None
        objects[obj.name] = entry
    return {
        "objects": objects,
        "active": view_layer.objects.active.name if view_layer.objects.active else None,
        "frames": (scene.frame_start, scene.frame_end, scene.frame_current),
        "actions": {a.name: fcurve_paths(a) for a in bpy.data.actions},
        "datablocks": {kind: sorted(x.name for x in getattr(bpy.data, kind))
                       for kind in ("objects", "meshes", "armatures", "actions", "materials", "collections")},
    }


def import_fbx(context, path):
    """Import with Blender's FBX importer, settings matching the exporter's; return the armature."""
    bpy.ops.import_scene.fbx(
        filepath=str(path), axis_forward='-Z', axis_up='Y', use_anim=True, anim_offset=0.0,
        ignore_leaf_bones=False,  # the file has none: True would drop every fingertip bone
        automatic_bone_orientation=False, primary_bone_axis='Y', secondary_bone_axis='X')
    armatures = [o for o in context.scene.objects if o.type == 'ARMATURE']
    assert len(armatures) == 1
    return armatures[0]


def run_execute(context, **props):
    """Run the operator's execute() on a stand-in ``self``: returns (result, reports)."""
    reports = []
    values = {"filepath": "", "preset": 'RIGIFY', "include_mesh": True, "use_scene_range": False}
    values.update(props)
    fake = SimpleNamespace(**values)
    fake.properties = SimpleNamespace(is_property_set=lambda name: name in props)
    fake.report = lambda kind, message: reports.append((set(kind), message))
    return HOI_OT_export_fbx.execute(fake, context), reports


def files_in(folder) -> list:
    return sorted(os.listdir(folder))


# -- round trip ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("preset", ["RIGIFY", "MIXAMO", "UNREAL"])
def test_reimported_bones_match_every_frame(fresh_file, tmp_path, preset):
    context = fresh_file
    rig, _mesh, pose = animated_hand(context)
    frames = range(1, N_FRAMES + 1)
    anatomy = default_anatomy()
    original = world_bone_matrices(context, rig, bone_names("RIGIFY"), frames)
    rig_world = np.array(rig.matrix_world, dtype=float)

    path = tmp_path / f"hand_{preset}.fbx"
    summary = fbx_export.export_hand_fbx(context, str(path), preset=preset)
    assert summary["path"] == str(path) and summary["frames"] == (1, N_FRAMES)
    assert summary["bones"] == list(bone_names(preset))

    bpy.ops.wm.read_homefile(use_empty=True)
    context = bpy.context
    armature = import_fbx(context, path)
    assert sorted(b.name for b in armature.data.bones) == sorted(bone_names(preset))
    imported = world_bone_matrices(context, armature, bone_names(preset), frames)

    # every bone's world rotation on every frame, independent of how the importer rebuilt rolls
    assert rotation_angle_deg(original, imported).max() < 0.01
    assert np.abs(original[..., :3, 3] - imported[..., :3, 3]).max() < 1e-5  # metres
    # and the joint angles the core reads from the reimported bones
    frames_world = imported.copy()
    frames_world[..., :3, :3] /= np.linalg.norm(frames_world[..., :3, :3], axis=-2, keepdims=True)
    read = inverse_kinematics(anatomy, frames_world)
    assert np.degrees(np.abs(read.angles - pose.angles)).max() < 0.01
    assert rotation_angle_deg(read.palm, rig_world @ pose.palm).max() < 0.01
    assert np.abs(read.palm[:, :3, 3] - (rig_world @ pose.palm)[:, :3, 3]).max() < 1e-5


# -- what an independent reader sees ------------------------------------------------------------------------------

def test_assimp_sees_16_deform_bones_no_leaves_one_take(fresh_file, tmp_path):
    context = fresh_file
    rig, _mesh, _pose = animated_hand(context)
    path = tmp_path / "hand.fbx"
    fbx_export.export_hand_fbx(context, str(path))
    names = bone_names("RIGIFY")

    counts = fbx_tools.info_counts(path)
    assert counts["Bones"] == 16
    assert counts["Animations"] == 1
    assert counts["Meshes"] >= 1

    scene = fbx_tools.dump(path, tmp_path)
    assert not [n for n in scene.nodes if n.endswith("_end")]
    assert scene.nodes[names[0]] == rig.name  # the palm hangs on the armature's node
    assert set(scene.descendants(rig.name)) == set(names)  # no leaf bones, nothing else
    assert [sorted(bones) for bones in scene.mesh_bones] == [sorted(names)]  # the 16 deform bones skin the mesh
    (channels,) = scene.animations.values()
    by_node = {c.node: c for c in channels}
    assert len(by_node) == len(channels)
    # one channel per bone, each keyed on every frame; the only other channel is the
    # armature object's own node, which Blender keys too when simplification is off
    assert set(by_node) - set(names) == {rig.name}
    for name in names:
        c = by_node[name]
        assert (c.position_keys, c.rotation_keys, c.scaling_keys) == (N_FRAMES,) * 3, name
    assert counts["Animation Channels"] == 16 + 1


@pytest.mark.parametrize("preset,side", [("MIXAMO", "right"), ("UNREAL", "right"), ("UNREAL", "left")])
def test_assimp_names_follow_the_preset(fresh_file, tmp_path, preset, side):
    context = fresh_file
    rig, _mesh, _pose = animated_hand(context, side=side)
    path = tmp_path / f"hand_{preset}_{side}.fbx"
    fbx_export.export_hand_fbx(context, str(path), preset=preset)
    names = bone_names(preset, side)
    scene = fbx_tools.dump(path, tmp_path)
    assert set(scene.descendants(rig.name)) == set(names)
    assert [sorted(bones) for bones in scene.mesh_bones] == [sorted(names)]
    (channels,) = scene.animations.values()
    assert {c.node for c in channels} == set(names) | {rig.name}
    # the user's rig still has its own names
    assert [b.name for b in rig.data.bones] == list(bone_names("RIGIFY", side))


def test_without_mesh_only_the_armature_is_written(fresh_file, tmp_path):
    context = fresh_file
    rig, mesh, _pose = animated_hand(context)
    path = tmp_path / "skeleton.fbx"
    summary = fbx_export.export_hand_fbx(context, str(path), include_mesh=False)
    assert summary["objects"] == [rig.name]
    scene = fbx_tools.dump(path, tmp_path)
    assert mesh.name not in scene.nodes and not scene.mesh_bones
    assert set(scene.descendants(rig.name)) == set(bone_names("RIGIFY"))


# -- the user's scene is left as it was -----------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["OBJECT", "POSE"])
def test_scene_is_exactly_as_before(fresh_file, tmp_path, mode):
    context = fresh_file
    rig, _mesh, _pose = animated_hand(context)
    empty = bpy.data.objects.new("Prop", None)
    context.scene.collection.objects.link(empty)
    for obj in context.view_layer.objects:
        obj.select_set(False)
    if mode == "POSE":
        context.view_layer.objects.active = rig
        rig.select_set(True)
        bpy.ops.object.mode_set(mode='POSE')
    else:
        empty.select_set(True)
        context.view_layer.objects.active = empty
    context.scene.frame_start, context.scene.frame_end = 3, 120
    context.scene.frame_set(5)
    before = fingerprint(context)

    summary = fbx_export.export_hand_fbx(context, str(tmp_path / "hand.fbx"), preset="MIXAMO")

    assert summary["frames"] == (1, N_FRAMES)  # the action's range, not the scene's
    assert fingerprint(context) == before
    assert files_in(tmp_path) == ["hand.fbx"]  # no temporary file left beside it
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "hand.fbx").stat().st_mode & 0o777 == 0o666 & ~umask  # not the temp file's 0600


def test_operator_exports_headless_with_the_scene_preset(fresh_file, tmp_path):
    context = fresh_file
    rig, _mesh, _pose = animated_hand(context)
    context.scene.hoi.naming_preset = 'UNREAL'
    path = tmp_path / "hand.fbx"
    before = fingerprint(context)
    assert bpy.ops.hoi.export_fbx(filepath=str(path)) == {'FINISHED'}
    assert path.stat().st_size > 0
    assert fingerprint(context) == before
    bpy.ops.wm.read_homefile(use_empty=True)
    armature = import_fbx(bpy.context, path)
    assert sorted(b.name for b in armature.data.bones) == sorted(bone_names("UNREAL"))


def test_operator_reports_the_path_on_success(fresh_file, tmp_path):
    context = fresh_file
    animated_hand(context)
    path = tmp_path / "hand.fbx"
    result, reports = run_execute(context, filepath=str(path), preset='MIXAMO')
    assert result == {'FINISHED'}
    (kinds, message), = reports
    assert kinds == {'INFO'} and str(path) in message and "MIXAMO" in message


# -- bad input ------------------------------------------------------------------------------------------------------

def test_no_hand_in_the_scene(fresh_file, tmp_path):
    context = fresh_file
    empty = bpy.data.objects.new("Prop", None)
    context.scene.collection.objects.link(empty)
    before = fingerprint(context)
    path = tmp_path / "hand.fbx"

    assert not bpy.ops.hoi.export_fbx.poll()
    with pytest.raises(RuntimeError, match=re.escape(NO_HAND)):  # bpy.ops shows the poll message
        bpy.ops.hoi.export_fbx(filepath=str(path))
    result, reports = run_execute(context, filepath=str(path))
    assert result == {'CANCELLED'} and reports == [({'ERROR'}, NO_HAND)]
    with pytest.raises(SceneError, match=re.escape(NO_HAND)):
        fbx_export.export_hand_fbx(context, str(path))
    assert fingerprint(context) == before
    assert files_in(tmp_path) == []


def test_several_hands_and_none_selected(fresh_file, tmp_path):
    context = fresh_file
    left, _, _ = animated_hand(context, side="left", name="Hand L")
    right, _, _ = animated_hand(context, side="right", name="Hand R", seed=1)
    for obj in context.view_layer.objects:
        obj.select_set(False)
    context.view_layer.objects.active = left  # active but not selected does not count
    before = fingerprint(context)
    path = tmp_path / "hand.fbx"
    message = (f"several HOI hands in the scene ('{left.name}', '{right.name}') and none selected: "
               "select the one to export")

    result, reports = run_execute(context, filepath=str(path))
    assert result == {'CANCELLED'} and reports == [({'ERROR'}, message)]
    with pytest.raises(RuntimeError, match=re.escape(message)):  # bpy.ops turns ERROR reports into this
        bpy.ops.hoi.export_fbx(filepath=str(path))
    assert fingerprint(context) == before
    assert files_in(tmp_path) == []

    # two selected and neither active: still ambiguous
    left.select_set(True)
    right.select_set(True)
    context.view_layer.objects.active = None
    message = f"several HOI hands are selected ('{left.name}', '{right.name}'): make the one to export active"
    result, reports = run_execute(context, filepath=str(path))
    assert result == {'CANCELLED'} and reports == [({'ERROR'}, message)]
    assert files_in(tmp_path) == []

    # the active one of them, or the only selected one (here through its mesh), is exported
    context.view_layer.objects.active = left
    assert fbx_export.export_hand_fbx(context, str(path))["rig"] == left.name
    for obj in context.view_layer.objects:
        obj.select_set(False)
    right.children[0].select_set(True)
    assert fbx_export.export_hand_fbx(context, str(path))["rig"] == right.name


@pytest.mark.filterwarnings("ignore:.*blend relative:RuntimeWarning")  # Blender's note on "//" paths
@pytest.mark.parametrize("where", ["missing folder", "a folder", "relative to an unsaved file"])
def test_path_that_cannot_be_written(fresh_file, tmp_path, where):
    context = fresh_file
    animated_hand(context)
    if where == "missing folder":
        path = tmp_path / "no" / "such" / "hand.fbx"
        expected = f"cannot export to {path}: the folder {path.parent} does not exist; " \
                   "create it or choose another folder"
    elif where == "a folder":
        path = tmp_path / "out.fbx"
        path.mkdir()
        expected = f"cannot export to {path}: it is a folder; choose a file name ending in .fbx"
    else:
        path = "//hoi_test_hand.fbx"
        expected = (f"cannot export to {path}: the path is relative to the .blend file, which is not "
                    "saved yet; save the file or choose an absolute path")
    before = fingerprint(context)

    result, reports = run_execute(context, filepath=str(path), preset='MIXAMO')
    assert result == {'CANCELLED'} and reports == [({'ERROR'}, expected)]
    with pytest.raises(RuntimeError, match=re.escape(expected)):
        bpy.ops.hoi.export_fbx(filepath=str(path))
    with pytest.raises(ExportError, match=re.escape(expected)):
        fbx_export.export_hand_fbx(context, str(path), preset="UNREAL")
    assert fingerprint(context) == before
    assert files_in(tmp_path) == (["out.fbx"] if where == "a folder" else [])
    if where == "a folder":
        assert os.listdir(path) == []
    if where == "relative to an unsaved file":
        assert not os.path.exists("/hoi_test_hand.fbx") and not os.path.exists("hoi_test_hand.fbx")


def test_failed_export_keeps_the_existing_file(fresh_file, tmp_path, monkeypatch):
    context = fresh_file
    animated_hand(context)
    path = tmp_path / "hand.fbx"
    path.write_bytes(b"the user's earlier export")
    before = fingerprint(context)
    written = []

    def failing_exporter(context, filepath, options):
        written.append(filepath)
        with open(filepath, "wb") as handle:  # a partial file, as a crashing exporter leaves
            handle.write(b"Kaydara FBX Binary  \x00 partial")
        raise RuntimeError("Error: simulated exporter failure")

    monkeypatch.setattr(fbx_export, "run_exporter", failing_exporter)
    with pytest.raises(ExportError, match=re.escape(f"Blender's FBX exporter failed writing {path}")):
        fbx_export.export_hand_fbx(context, str(path), preset="MIXAMO")
    result, reports = run_execute(context, filepath=str(path), preset='UNREAL')
    assert result == {'CANCELLED'} and reports[0][0] == {'ERROR'}
    assert "simulated exporter failure" in reports[0][1]

    assert written and all(os.path.dirname(w) == str(tmp_path) and w != str(path) for w in written)
    assert path.read_bytes() == b"the user's earlier export"
    assert files_in(tmp_path) == ["hand.fbx"]  # the partial temporary files are gone
    assert fingerprint(context) == before  # bones renamed back although the export failed


def test_bad_preset_and_frame_range(fresh_file, tmp_path):
    context = fresh_file
    animated_hand(context)
    before = fingerprint(context)
    with pytest.raises(InvalidInputError, match="unknown bone naming preset 'MAYA'"):
        fbx_export.export_hand_fbx(context, str(tmp_path / "a.fbx"), preset="MAYA")
    with pytest.raises(InvalidInputError, match=re.escape("frame_range ends (2) before it starts (5)")):
        fbx_export.export_hand_fbx(context, str(tmp_path / "a.fbx"), frame_range=(5, 2))
    assert fingerprint(context) == before
    assert files_in(tmp_path) == []


def test_empty_path_and_excluded_collection(fresh_file, tmp_path):
    context = fresh_file
    rig, _mesh, _pose = animated_hand(context)
    before = fingerprint(context)
    with pytest.raises(ExportError, match="no export path given: choose a file name ending in .fbx"):
        fbx_export.export_hand_fbx(context, "")
    assert fingerprint(context) == before
    layer_collection = context.view_layer.layer_collection.children[rig.users_collection[0].name]
    layer_collection.exclude = True
    excluded = fingerprint(context)
    with pytest.raises(SceneError, match=re.escape(f"HOI hand '{rig.name}' is not in the view layer")):
        fbx_export.export_hand_fbx(context, str(tmp_path / "a.fbx"), rig=rig)
    assert fingerprint(context) == excluded
    assert files_in(tmp_path) == []


def test_given_object_that_is_not_a_hand(fresh_file, tmp_path):
    context = fresh_file
    animated_hand(context)
    empty = bpy.data.objects.new("Prop", None)
    context.scene.collection.objects.link(empty)
    with pytest.raises(SceneError, match="object 'Prop' is not a HOI hand"):
        fbx_export.export_hand_fbx(context, str(tmp_path / "a.fbx"), rig=empty)
    assert files_in(tmp_path) == []
