"""hoi.synthesize_grasp: a grasp of the active object from a prior, keyed on a hand as a new Action.

The prior is built by the core from a small synthetic cup capture (8 frames of the lift, ground
truth); the scene is that capture imported (its cup is the prior's own object) and, for a warp,
the sample scene's medium cup with the committed correspondences. Synthesis runs with few
samples and rounds: the tests check the plumbing (placement, keys, metrics, errors), the grasp's
quality is core.grasp's (tests/core/test_grasp.py).
"""

import json
import shutil
import types
from pathlib import Path

import bpy
import numpy as np
import pytest
from tests.blender.scene_tools import cup_capture, scene_fingerprint
from tests.blender.ui_stubs import Context

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]
FAST = dict(samples=12, levels=1)
FRAMES = 8


@pytest.fixture(scope="module")
def capture(tmp_path_factory, addon):
    return cup_capture(tmp_path_factory.mktemp("grasp") / "cup.mcap", stop=84 + FRAMES)


@pytest.fixture(scope="module")
def prior_file(capture, tmp_path_factory):
    from hoi_animator.core.prior import iter_build_prior
    from hoi_animator.hoi_addon.runner import run_job

    path = tmp_path_factory.mktemp("grasp_prior") / "cup_prior.npz"
    run_job(iter_build_prior([str(capture)])).save(path)
    return path


def _activate(obj, *others):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    for o in others:
        o.select_set(True)
    if obj is not None:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


@pytest.fixture
def scene(fresh_file, capture, prior_file, tmp_path):
    """The imported capture; its cup active and alone selected, with hoi_prior; current frame 3."""
    path = tmp_path / "cup.mcap"
    shutil.copyfile(capture, path)
    assert bpy.ops.hoi.import_recording(filepath=str(path)) == {'FINISHED'}
    obj = bpy.data.objects["cup Object"]
    obj["hoi_prior"] = str(prior_file)
    bpy.context.scene.frame_set(3)
    _activate(obj)
    return obj


def _expected(obj, prior_file, anatomy=None, pairs=None):
    from hoi_animator.core.grasp import GraspSettings
    from hoi_animator.hoi_addon.grasping import grasp_job
    from hoi_animator.hoi_addon.object_tracking import object_mesh
    from hoi_animator.hoi_addon.runner import run_job

    settings = GraspSettings(seed=0, samples=FAST["samples"], levels=FAST["levels"], keep=5)
    return run_job(grasp_job(str(prior_file), object_mesh(obj), "expected", pairs, anatomy, settings))


def palm_world(rig):
    from hoi_animator.hoi_addon.rig import rig_bone_names

    bpy.context.view_layer.update()
    return np.array(rig.matrix_world) @ np.array(rig.pose.bones[rig_bone_names(rig)[0]].matrix)


def test_a_new_hand_grasps_the_prior_s_own_object(scene, prior_file, capfd):
    from hoi_animator.hoi_addon.actions import action_frames
    from hoi_animator.hoi_addon.object_tracking import rigid_part

    obj = scene
    hands = {o.name for o in bpy.data.objects if o.type == 'ARMATURE'}
    assert bpy.ops.hoi.synthesize_grasp.poll()
    assert bpy.ops.hoi.synthesize_grasp(**FAST) == {'FINISHED'}
    (new,) = {o.name for o in bpy.data.objects if o.type == 'ARMATURE'} - hands
    rig = bpy.data.objects[new]
    assert rig["hoi_object"] == "cup Object" and bpy.context.view_layer.objects.active == rig
    action = rig.animation_data.action
    assert action.name == "HOI_cup Object_grasp_1"
    assert action_frames(rig).tolist() == [3.0]              # one key, on the current frame
    result, anatomy, report = _expected(obj, prior_file)
    assert report is None                                    # the prior's own object: no warp
    assert json.loads(action["hoi_grasp_metrics"]) == json.loads(json.dumps(result.metrics))
    world = rigid_part(obj.matrix_world)
    np.testing.assert_allclose(palm_world(rig), world @ result.pose.palm, atol=1e-4)
    out = capfd.readouterr().out
    info = next(line for line in out.splitlines() if line.startswith("Info: Grasp of 'cup Object'"))
    assert "max penetration" in info and "contact distances (mm): " in info and "thumb_dp" in info


def test_the_selected_hand_gets_a_new_action(scene, prior_file):
    from hoi_animator.hoi_addon.object_tracking import rigid_part
    from hoi_animator.hoi_addon.rig import anatomy_of

    obj = scene
    rig = bpy.data.objects["HOI Hand.R"]
    old = rig.animation_data.action
    _activate(obj, rig)
    assert bpy.ops.hoi.synthesize_grasp(**FAST) == {'FINISHED'}
    assert rig.animation_data.action.name == "HOI_cup Object_grasp_1"
    assert old.name in bpy.data.actions and old.use_fake_user
    assert "hoi_object" not in rig.keys()                      # the artist's hand keeps its pairing
    result, _, _ = _expected(obj, prior_file, anatomy=anatomy_of(rig))
    np.testing.assert_allclose(palm_world(rig), rigid_part(obj.matrix_world) @ result.pose.palm, atol=1e-4)


def test_another_cup_through_correspondences(fresh_file, prior_file):
    obj_path = ROOT / "sample_scenes" / "meshes" / "cup_medium.ply"
    pairs = ROOT / "sample_scenes" / "correspondences" / "cup_big_to_cup_medium.json"
    assert bpy.ops.hoi.import_scan(filepath=str(obj_path)) == {'FINISHED'}
    obj = bpy.context.view_layer.objects.active
    obj.location = (0.1, 0.2, 0.0)
    with pytest.raises(RuntimeError, match=r"mesh 'cup_medium' is not the prior's own object .* give a "
                                           r"correspondence file .*\(Add Pair, with both selected\)"):
        bpy.ops.hoi.synthesize_grasp(prior_path=str(prior_file), **FAST)
    assert bpy.ops.hoi.synthesize_grasp(prior_path=str(prior_file), correspondences=str(pairs),
                                        **FAST) == {'FINISHED'}
    rig = bpy.context.view_layer.objects.active
    assert rig.animation_data.action.name == "HOI_cup_medium_grasp_1"
    metrics = json.loads(rig.animation_data.action["hoi_grasp_metrics"])
    assert metrics["max_penetration_mm"] < 10.0 and metrics["contact_mm"]
    np.testing.assert_allclose(np.array(rig.matrix_world)[:3, 3], (0.1, 0.2, 0.0), atol=1e-6)


def _pair_empties(source, target, pairs_file, only=None):
    """Two Empties per pair of ``pairs_file`` (shared/spec/grasp.md), one parented to each object at
    the pair's point in that object's mesh frame, both labelled ``hoi_pair``; ``only``: the first n."""
    pairs = json.loads(Path(pairs_file).read_text())["pairs"][:only]
    for pair in pairs:
        for obj, key in ((source, "source"), (target, "target")):
            empty = bpy.data.objects.new(f"pair {pair['label']} {key}", None)
            bpy.context.scene.collection.objects.link(empty)
            empty.parent = obj
            empty.location = pair[key]            # the parent's frame (scale 1): its mesh frame
            empty["hoi_pair"] = pair["label"]
    bpy.context.view_layer.update()
    return pairs


def test_another_cup_through_pair_empties(scene, prior_file):
    """Correspondences as pairs of Empties (shared/spec/grasp.md, issue 5's Prior & Grasp): the
    committed big -> medium pairs put on the prior's cup (animated, off the origin on the current
    frame) and on the medium cup read back as the file's points, and Synthesize Grasp warps with
    them when no file is given."""
    from hoi_animator.hoi_addon.grasping import empty_correspondences

    pairs_file = ROOT / "sample_scenes" / "correspondences" / "cup_big_to_cup_medium.json"
    assert bpy.ops.hoi.import_scan(filepath=str(ROOT / "sample_scenes" / "meshes" / "cup_medium.ply")) == {'FINISHED'}
    medium = bpy.context.view_layer.objects.active
    medium.location = (0.1, 0.2, 0.0)
    medium.rotation_euler = (0.0, 0.0, 0.7)
    pairs = _pair_empties(scene, medium, pairs_file)
    assert np.linalg.norm(np.array(scene.matrix_world)[:3, 3]) > 0.1      # the prior's cup is not at the origin
    corr, source = empty_correspondences(bpy.context.scene, medium)
    assert source == scene and len(corr) == len(pairs)
    by_label = {p["label"]: p for p in pairs}
    np.testing.assert_allclose(corr.source, [by_label[k]["source"] for k in corr.labels], atol=1e-6)
    np.testing.assert_allclose(corr.target, [by_label[k]["target"] for k in corr.labels], atol=1e-6)
    assert empty_correspondences(bpy.context.scene, scene) is not None     # and the other way round
    from hoi_animator.hoi_addon.scene_state import prior_state
    lines = [text for text, _ in prior_state(bpy.context).lines]
    assert f"cup_medium: {len(pairs)} correspondence Empties (hoi_pair)" in lines, lines
    assert f"cup Object: {len(pairs)} correspondence Empties (hoi_pair)" in lines, lines
    _activate(medium)
    assert bpy.ops.hoi.synthesize_grasp(prior_path=str(prior_file), **FAST) == {'FINISHED'}
    rig = bpy.context.view_layer.objects.active
    assert rig.animation_data.action.name == "HOI_cup_medium_grasp_1"
    metrics = json.loads(rig.animation_data.action["hoi_grasp_metrics"])
    assert metrics["max_penetration_mm"] < 10.0 and metrics["contact_mm"]


@pytest.mark.parametrize("case,message", [
    ("no partner", r"Empty 'lone' on 'cup_medium' \(hoi_pair 'lone'\) has no partner: add an Empty with the same "
                   r"hoi_pair parented to the prior's object"),
    ("two labels alike", r"Empties .*'twin'.* on 'cup_medium' share the hoi_pair 'rim 0 deg'"),
    ("too few", r"the pair Empties of 'cup_medium' and 'cup Object': 3 correspondence pair\(s\); the warp needs "
                r"at least"),
    ("not the prior's object", r"the pair Empties' other object 'Cube' is not the prior's own object"),
])
def test_bad_pair_empties_are_refused_and_change_nothing(scene, prior_file, case, message):
    pairs_file = ROOT / "sample_scenes" / "correspondences" / "cup_big_to_cup_medium.json"
    assert bpy.ops.hoi.import_scan(filepath=str(ROOT / "sample_scenes" / "meshes" / "cup_medium.ply")) == {'FINISHED'}
    medium = bpy.context.view_layer.objects.active
    source = scene
    if case == "not the prior's object":
        bpy.ops.mesh.primitive_cube_add(size=0.2)
        source = bpy.context.view_layer.objects.active
    _pair_empties(source, medium, pairs_file, only=3 if case == "too few" else None)
    if case in ("no partner", "two labels alike"):
        extra = bpy.data.objects.new("lone" if case == "no partner" else "twin", None)
        bpy.context.scene.collection.objects.link(extra)
        extra.parent = medium
        extra["hoi_pair"] = "lone" if case == "no partner" else "rim 0 deg"
    _activate(medium)
    before = scene_fingerprint()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.hoi.synthesize_grasp(prior_path=str(prior_file), **FAST)
    assert scene_fingerprint() == before


def _surface_distance(obj, world_point):
    """Distance (m) from a world point to the nearest point of ``obj``'s mesh surface (scale 1)."""
    from mathutils import Vector

    local = obj.matrix_world.inverted() @ Vector(world_point)
    found, point, _, _ = obj.closest_point_on_mesh(local)
    assert found
    return (point - local).length


def test_add_pair_puts_an_empty_on_each_mesh_at_the_cursor(scene):
    """Add Pair (the artist's way to the pair Empties above): with the prior's cup and a moved,
    turned medium cup selected and the 3D cursor on a vertex of the medium cup, it adds one Empty
    to each, parented, on its mesh's surface, the medium's at the cursor; labels go "pair 1",
    "pair 2"; a taken label is refused and changes nothing; one mesh selected is refused by poll."""
    from mathutils import Vector
    from hoi_animator.hoi_addon.grasping import pair_empties_of

    assert bpy.ops.hoi.import_scan(filepath=str(ROOT / "sample_scenes" / "meshes" / "cup_medium.ply")) == {'FINISHED'}
    medium = bpy.context.view_layer.objects.active
    medium.location = (0.1, 0.2, 0.0)
    medium.rotation_euler = (0.0, 0.0, 0.7)
    bpy.context.view_layer.update()
    _activate(medium)
    assert not bpy.ops.hoi.add_pair.poll()                    # one mesh: nothing to pair it with
    _activate(medium, scene)
    assert bpy.ops.hoi.add_pair.poll()
    vertex = medium.matrix_world @ Vector(medium.data.vertices[len(medium.data.vertices) // 2].co)
    bpy.context.scene.cursor.location = vertex
    assert bpy.ops.hoi.add_pair() == {'FINISHED'}
    for obj in (scene, medium):
        empties = pair_empties_of(obj)
        assert list(empties) == ["pair 1"], (obj.name, list(empties))
        (empty,) = empties["pair 1"]
        assert empty.parent == obj and empty.type == 'EMPTY'
        assert _surface_distance(obj, empty.matrix_world.translation) < 1e-6
    (on_medium,) = pair_empties_of(medium)["pair 1"]
    assert (on_medium.matrix_world.translation - vertex).length < 1e-6
    (on_prior,) = pair_empties_of(scene)["pair 1"]
    assert _surface_distance(scene, vertex) == pytest.approx(
        (on_prior.matrix_world.translation - vertex).length, abs=1e-6)   # the nearest point, not any
    assert bpy.ops.hoi.add_pair() == {'FINISHED'}
    assert sorted(pair_empties_of(medium)) == ["pair 1", "pair 2"] == sorted(pair_empties_of(scene))
    before = scene_fingerprint()
    with pytest.raises(RuntimeError, match=r"the label 'pair 1' is taken on 'cup Object' or 'cup_medium'"):
        bpy.ops.hoi.add_pair(label="pair 1")
    assert scene_fingerprint() == before
    assert bpy.ops.hoi.add_pair(label="handle top") == {'FINISHED'}
    assert "handle top" in pair_empties_of(medium) and "handle top" in pair_empties_of(scene)


def test_undo_removes_the_new_hand(scene):
    from hoi_animator.operators.synthesize_grasp import HOI_OT_synthesize_grasp

    assert {'REGISTER', 'UNDO'} <= HOI_OT_synthesize_grasp.bl_options
    before = scene_fingerprint()
    bpy.ops.ed.undo_push(message="before")
    assert bpy.ops.hoi.synthesize_grasp(**FAST) == {'FINISHED'}
    bpy.ops.ed.undo_push(message="Synthesize Grasp")
    assert bpy.ops.ed.undo() == {'FINISHED'}
    assert scene_fingerprint() == before


def test_modal_escape_changes_nothing(scene):
    from hoi_animator.hoi_addon.runner import ModalJobMixin
    from hoi_animator.operators.synthesize_grasp import HOI_OT_synthesize_grasp as Op

    class Modal(ModalJobMixin):
        job_name, make_job, finish = Op.job_name, Op.make_job, Op.finish
        _obj_name = _rig_name = None
        _frame = 1
        prior_path, correspondences, seed = "", "", 0
        samples, levels = FAST["samples"], FAST["levels"]
        reports = []

        def report(self, kind, text):
            self.reports.append((kind, text))

    op, context = Modal(), Context()
    before = scene_fingerprint()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    for _ in range(3):
        assert op.step(context, budget=0.0) == {'RUNNING_MODAL'}
    assert op.modal(context, types.SimpleNamespace(type='ESC', value='PRESS')) == {'CANCELLED'}
    assert scene_fingerprint() == before
    assert ("progress_end",) in context.window_manager.calls


# -- bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize("case,message", [
    ("no prior", r"object 'cup Object' has no 'hoi_prior': build its prior \(Build Prior\) or choose a prior file"),
    ("prior missing", r"gone\.npz: the prior in 'hoi_prior' of 'cup Object' does not exist"),
    ("not a prior", r"not_a_prior\.npz: not a prior file"),
    ("bad pairs", r"pairs\.json: not a correspondence file"),
    ("two hands", r"2 HOI hands are selected"),
    ("scaled hand", r"hand 'HOI Hand\.R' has the scale .* needs scale 1"),
    ("open mesh", r"mesh 'Plane': the mesh is flat .* needs a closed volume"),
    ("camera active", r"'cup Camera' is a camera, not a mesh"),
])
def test_bad_input_is_refused_and_changes_nothing(scene, case, message, tmp_path):
    obj = scene
    kwargs = dict(FAST)
    if case == "no prior":
        del obj["hoi_prior"]
    elif case == "prior missing":
        obj["hoi_prior"] = str(tmp_path / "gone.npz")
    elif case == "not a prior":
        bad = tmp_path / "not_a_prior.npz"
        bad.write_bytes(b"no zip at all")
        kwargs["prior_path"] = str(bad)
    elif case == "bad pairs":
        pairs = tmp_path / "pairs.json"
        pairs.write_bytes(b"\xff\xfe not json")
        kwargs["correspondences"] = str(pairs)
    elif case == "two hands":
        assert bpy.ops.hoi.add_hand() == {'FINISHED'}
        _activate(obj, bpy.data.objects["HOI Hand.R"], bpy.data.objects["HOI Hand.R.001"])
    elif case == "scaled hand":
        rig = bpy.data.objects["HOI Hand.R"]
        rig.scale = (2.0, 2.0, 2.0)
        bpy.context.view_layer.update()
        _activate(obj, rig)
    elif case == "open mesh":
        bpy.ops.mesh.primitive_plane_add(size=0.1)
        plane = bpy.context.view_layer.objects.active
        plane["hoi_prior"] = obj["hoi_prior"]
        _activate(plane)
    elif case == "camera active":
        _activate(bpy.data.objects["cup Camera"])
    before = scene_fingerprint()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.hoi.synthesize_grasp(**kwargs)
    assert scene_fingerprint() == before


def test_the_dialog_draws_every_setting(scene):
    from hoi_animator.operators.synthesize_grasp import HOI_OT_synthesize_grasp
    from tests.blender.ui_stubs import Layout

    log = []
    HOI_OT_synthesize_grasp.draw(types.SimpleNamespace(layout=Layout(log)), bpy.context)
    drawn = [call[1][1] for call in log if call[0] == "prop"]
    assert drawn == ["prior_path", "correspondences", "seed", "samples", "levels"]
