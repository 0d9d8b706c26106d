"""The four committed sample scenes (issue #6): each synthesizes headless, exports, and meets the goals.

For each of ``sample_scenes/{cup_pour,phone_dial,camera_zoom,mortar_pestle}.blend`` (copied with
its model into a temporary folder, so nothing in the repository changes) a module-scoped
fixture opens the copy, runs ``hoi.synthesize_hand`` once, reads back the new Action
(``hoi_addon.actions.read_pose_action``), the object's ``matrix_world`` and the bones' world
matrices on every frame, the object animation the add-on reads, and exports the hand to FBX.
The tests then check, per shot:

* a new Action ``HOI_<object>_1`` with a key on every frame of the scene's range;
* assimp sees 16 deform bones and a key on every frame; Blender's FBX importer gives back the
  bones within 0.01 degrees (and the joint angles read from them within 0.01 degrees);
* contact: on every frame with an active contact Empty the named segment's skin is within 2 mm
  of the Empty's location (core.shotmetrics, the pose read back from the Action);
* penetration of the hand mesh into the object (its ground-truth shape: core.objects, posed
  by the frame's articulation) at most 2 mm over the whole shot;
* ``sample_scenes/shots.py`` evaluates the keys as Blender does and gives the object's meshes
  as the scene reader does (within 1e-6);
* the committed models load and every scene's ``hoi_model`` resolves to the committed file.

The measured numbers are printed (``pytest -s``) and written to ``<tmp>/<shot>/metrics.json``.
"""

import shutil
from pathlib import Path

import bpy
import numpy as np
import pytest

from tests.blender import fbx_tools

from sample_scenes import shots as shots_module
from sample_scenes._bootstrap import load_addon

load_addon()

from hoi_animator.core.kinematics import inverse_kinematics  # noqa: E402
from hoi_animator.core.naming import bone_names  # noqa: E402

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "sample_scenes"
SHOTS = shots_module.make_shots()
NAMES = list(shots_module.SHOT_NAMES)

CONTACT_GOAL_MM = 2.0
PENETRATION_GOAL_MM = 2.0
FBX_ANGLE_DEG = 0.01




def _copy_shot(shot, folder: Path) -> Path:
    """The shot's .blend and its model in ``folder`` (``//models/`` beside the copy)."""
    (folder / "models").mkdir(parents=True, exist_ok=True)
    shutil.copy2(shot.blend_path, folder / shot.blend_path.name)
    shutil.copy2(shot.model_path, folder / "models" / shot.model)
    return folder / shot.blend_path.name


def _world_matrices(scene, rig, obj, names, frames):
    """(F, 16, 4, 4) bones' world matrices and (F, 4, 4) the object's matrix_world per frame."""
    bones, objects = [], []
    for frame in frames:
        scene.frame_set(int(frame))
        world = rig.matrix_world
        bones.append([np.array(world @ rig.pose.bones[n].matrix, dtype=float) for n in names])
        objects.append(np.array(obj.matrix_world, dtype=float))
    return np.array(bones), np.array(objects)


def _rotation_angle_deg(a, b):
    ra = a[..., :3, :3] / np.linalg.norm(a[..., :3, :3], axis=-2, keepdims=True)
    rb = b[..., :3, :3] / np.linalg.norm(b[..., :3, :3], axis=-2, keepdims=True)
    s = np.linalg.norm(ra - rb, axis=(-2, -1)) / (2.0 * np.sqrt(2.0))
    return np.degrees(2.0 * np.arcsin(np.clip(s, 0.0, 1.0)))


class Synthesized:
    """What the fixture read from one shot's scene (plain numpy: later tests may reset Blender)."""


@pytest.fixture(scope="module", params=NAMES)
def synthesized(request, addon, tmp_path_factory):
    from hoi_animator.hoi_addon.actions import _fcurves_of, read_pose_action
    from hoi_animator.hoi_addon.fbx_export import export_hand_fbx
    from hoi_animator.hoi_addon.rig import anatomy_of, find_hands
    from hoi_animator.hoi_addon.scene_input import read_object_animation

    name = request.param
    shot = SHOTS[name]
    folder = tmp_path_factory.mktemp(name)
    blend = _copy_shot(shot, folder)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    context = bpy.context
    scene = context.scene
    out = Synthesized()
    out.name, out.shot, out.folder = name, shot, folder
    out.frames = np.arange(scene.frame_start, scene.frame_end + 1)
    out.actions_before = sorted(a.name for a in bpy.data.actions)
    (rig,) = find_hands(scene)
    obj = scene.objects[rig["hoi_object"]]
    out.object_name = obj.name
    out.previous_action = rig.animation_data.action.name if rig.animation_data and rig.animation_data.action else None
    out.result = bpy.ops.hoi.synthesize_hand()
    action = rig.animation_data.action
    out.action_name = action.name
    out.curve_frames = {}
    for key, fc in _fcurves_of(rig, action).items():
        co = np.empty(2 * len(fc.keyframe_points))
        fc.keyframe_points.foreach_get("co", co)
        out.curve_frames[key] = co[0::2]
    out.anatomy = anatomy_of(rig)
    out.pose = read_pose_action(rig, frames=out.frames)            # palm in armature space
    out.rig_world = np.array(rig.matrix_world, dtype=float)
    out.animation, out.model_file = read_object_animation(scene, obj, scene.frame_start, scene.frame_end)
    out.names = bone_names("RIGIFY", rig["hoi_hand"])
    out.bones, out.object_world = _world_matrices(scene, rig, obj, out.names, out.frames)
    out.fbx = folder / f"{name}.fbx"
    out.export = export_hand_fbx(context, str(out.fbx), rig=rig)
    return out


@pytest.fixture(scope="module")
def metrics(synthesized):
    """core.shotmetrics of the synthesized shot (the pose read back from the Action)."""
    from hoi_animator.core.graspmetrics import ObjectSurface
    from hoi_animator.core.objects import make_object
    from hoi_animator.core.shotmetrics import articulated_surfaces, shot_metrics, write_shot_metrics

    s = synthesized
    model = make_object(s.shot.object)
    if s.animation.articulation:
        surfaces = articulated_surfaces(model, s.animation.articulation)
    else:
        vertices, faces, _ = model.mesh()
        surfaces = ObjectSurface(vertices, faces, what=s.shot.object)
    obj_rigid = s.object_world.copy()
    obj_rigid[:, :3, :3] /= np.linalg.norm(obj_rigid[:, :3, :3], axis=-2, keepdims=True)
    palm_object = np.linalg.inv(obj_rigid) @ s.rig_world @ s.pose.palm
    result = shot_metrics(s.anatomy, palm_object, s.pose.angles, surfaces, s.animation.contacts)
    write_shot_metrics(s.folder / "metrics.json", result, shot=s.name)
    summary = result.summary()
    print(f"\n{s.name}: {summary['frames']} frames, max penetration {summary['max_penetration_mm']:.2f} mm "
          f"(frame {summary['max_penetration_frame'] + int(s.frames[0])}, {summary['frames_over_2mm']} frames "
          f"over 2 mm), max contact {summary['max_contact_mm']:.2f} mm, max joint step "
          f"{summary['max_joint_step_deg']:.1f} deg")
    return result


# -- synthesis ------------------------------------------------------------------------------------------------
def test_synthesize_hand_writes_a_new_action_keyed_on_every_frame(synthesized):
    s = synthesized
    assert s.result == {'FINISHED'}
    assert s.previous_action is None                     # the committed file has no hand animation
    assert s.action_name == f"HOI_{s.object_name}_1" and s.action_name not in s.actions_before
    assert len(s.curve_frames) >= 3 + 4 + 15 * 3
    want = s.frames.astype(float)
    for key, frames in s.curve_frames.items():
        assert np.array_equal(frames, want), key
    assert np.all(np.isfinite(s.pose.angles)) and np.all(np.isfinite(s.pose.palm))


def test_shots_module_evaluates_the_keys_as_blender(synthesized):
    """shots.object_animation (no bpy) equals what the add-on reads from the .blend."""
    s = synthesized
    mine = shots_module.object_animation(s.shot)
    read = s.animation
    assert mine.fps == read.fps == 30.0 and mine.frame_count == read.frame_count == len(s.frames)
    np.testing.assert_allclose(mine.object_pose, read.object_pose, atol=1e-6, rtol=0)
    assert sorted(mine.articulation) == sorted(read.articulation)
    for k in mine.articulation:
        np.testing.assert_allclose(mine.articulation[k], read.articulation[k], atol=1e-6, rtol=0)
    assert [w.segment for w in mine.contacts] == [w.segment for w in read.contacts]
    for a, b in zip(mine.contacts, read.contacts):
        assert np.array_equal(a.active, b.active)
        np.testing.assert_allclose(a.point[a.active], b.point[b.active], atol=1e-6, rtol=0)
    # the object's meshes for the intersection avoidance: its own, then the driven lid / lens
    assert read.parts is not None and len(mine.parts) == len(read.parts)
    for a, b in zip(mine.parts, read.parts):
        assert np.array_equal(a.surface.faces, b.surface.faces)
        np.testing.assert_allclose(a.surface.vertices, b.surface.vertices, atol=1e-6, rtol=0)
        assert (a.poses is None) == (b.poses is None)
        if a.poses is not None:
            np.testing.assert_allclose(a.poses, b.poses, atol=1e-6, rtol=0)


# -- FBX ------------------------------------------------------------------------------------------------------
def test_fbx_assimp_sees_16_deform_bones_keyed_on_every_frame(synthesized, tmp_path):
    s = synthesized
    assert s.export["frames"] == (int(s.frames[0]), int(s.frames[-1]))
    counts = fbx_tools.info_counts(s.fbx)
    assert counts["Bones"] == 16 and counts["Animations"] == 1
    scene = fbx_tools.dump(s.fbx, tmp_path)
    assert [sorted(bones) for bones in scene.mesh_bones] == [sorted(s.names)]
    (channels,) = scene.animations.values()
    by_node = {c.node: c for c in channels}
    n = len(s.frames)
    for name in s.names:
        c = by_node[name]
        assert (c.position_keys, c.rotation_keys, c.scaling_keys) == (n, n, n), name


def test_fbx_reimported_bones_match_every_frame(synthesized, addon):
    s = synthesized
    bpy.ops.wm.read_homefile(use_empty=True)
    context = bpy.context
    bpy.ops.import_scene.fbx(
        filepath=str(s.fbx), axis_forward='-Z', axis_up='Y', use_anim=True, anim_offset=0.0,
        ignore_leaf_bones=False, automatic_bone_orientation=False, primary_bone_axis='Y',
        secondary_bone_axis='X')
    (armature,) = [o for o in context.scene.objects if o.type == 'ARMATURE']
    imported = []
    for frame in s.frames:
        context.scene.frame_set(int(frame))
        imported.append([np.array(armature.matrix_world @ armature.pose.bones[n].matrix, dtype=float)
                         for n in s.names])
    imported = np.array(imported)
    assert _rotation_angle_deg(s.bones, imported).max() < FBX_ANGLE_DEG
    assert np.abs(s.bones[..., :3, 3] - imported[..., :3, 3]).max() < 1e-5
    frames_world = imported.copy()
    frames_world[..., :3, :3] /= np.linalg.norm(frames_world[..., :3, :3], axis=-2, keepdims=True)
    read = inverse_kinematics(s.anatomy, frames_world)
    step = np.degrees(np.abs(read.angles - s.pose.angles)).max()
    assert step < FBX_ANGLE_DEG, f"{s.name}: joint angles differ by up to {step:.4f} deg"


# -- the goals ------------------------------------------------------------------------------------------------
def test_contact_empties_are_met_within_2mm(synthesized, metrics):
    s = synthesized
    if not s.shot.contacts:
        # nothing to meet: the shot has no contact empties (only phone_dial dials through them)
        assert s.animation.contacts == [] and metrics.contact_mm == {}
        return
    assert len(metrics.contact_mm) == len(s.shot.contacts)
    worst = {i: float(np.nanmax(v)) for i, v in metrics.contact_mm.items()}
    assert all(np.count_nonzero(np.isfinite(v)) > 0 for v in metrics.contact_mm.values())
    assert max(worst.values()) <= CONTACT_GOAL_MM, (
        f"{s.name}: contact distance per empty (mm): " + ", ".join(
            f"{shots_module.contact_name(s.shot, i)} {d:.2f}" for i, d in worst.items()))


def test_penetration_at_most_2mm(synthesized, metrics):
    s = synthesized
    pen = metrics.penetration_mm
    assert len(pen) == len(s.frames)
    worst = int(np.argmax(pen))
    assert pen.max() <= PENETRATION_GOAL_MM, (
        f"{s.name}: the hand is {pen.max():.2f} mm inside the {s.shot.object} on frame {s.frames[worst]} "
        f"({np.count_nonzero(pen > PENETRATION_GOAL_MM)} of {len(pen)} frames over "
        f"{PENETRATION_GOAL_MM} mm)")


# -- the committed files --------------------------------------------------------------------------------------
def test_committed_models_load_and_the_scenes_point_at_them(addon):
    from hoi_animator.core.animation import TrainedObject
    from hoi_animator.hoi_addon.rig import find_hands
    from hoi_animator.hoi_addon.scene_input import model_path

    for name in NAMES:
        shot = SHOTS[name]
        model = TrainedObject.load(shot.model_path)
        assert model.name == shot.object and model.states, name
        assert shot.model_path.stat().st_size < 2_000_000 and shot.blend_path.stat().st_size < 3_000_000
        bpy.ops.wm.open_mainfile(filepath=str(shot.blend_path))        # read only: never saved
        scene = bpy.context.scene
        (rig,) = find_hands(scene)
        obj = scene.objects[rig["hoi_object"]]
        assert obj["hoi_model"] == f"//models/{shot.model}"
        assert Path(model_path(obj)) == shot.model_path.resolve()
        assert (scene.frame_start, scene.frame_end, scene.render.fps) == (shot.frame_start, shot.frame_end, 30)
        assert not [a.name for a in bpy.data.actions if a.name.startswith("HOI_")]   # nothing synthesized
        assert rig.animation_data is None or rig.animation_data.action is None
    bpy.ops.wm.read_homefile(use_empty=True)
