"""hoi.track_object: the active mesh tracked in the scene's imported recording, keyed as a new Action.

The recording is a small synthetic capture of the cup scenario (8 frames of the lift at
160x120, ground truth /object/pose and object.ply): the import keys the ground truth on its
object, so the tracked keys can be compared with it in the scene (both in the recording
camera's frame as the import places it).
"""

import os
import shutil
import types

import bpy
import numpy as np
import pytest
from tests.blender.scene_tools import cup_capture, scene_fingerprint
from tests.blender.ui_stubs import Context

pytestmark = pytest.mark.blender

FRAMES = 8


@pytest.fixture(scope="module")
def capture(tmp_path_factory, addon):
    return cup_capture(tmp_path_factory.mktemp("track_object") / "cup.mcap", stop=84 + FRAMES)


@pytest.fixture
def scene(fresh_file, capture, tmp_path):
    """(object, recording path): a private copy of the capture imported, its object active and selected."""
    path = tmp_path / "cup.mcap"
    shutil.copyfile(capture, path)
    assert bpy.ops.hoi.import_recording(filepath=str(path)) == {'FINISHED'}
    obj = bpy.data.objects["cup Object"]
    _activate(obj)
    return obj, path


def _activate(obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    if obj is not None:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


@pytest.fixture
def spy(monkeypatch):
    """Records every core.objecttracking.track_recording call: its keywords, sink and result."""
    from hoi_animator.core import objecttracking

    calls = []
    original = objecttracking.track_recording

    def track_recording(*args, **kwargs):
        call = types.SimpleNamespace(args=args, kwargs=kwargs, sink=kwargs.get("sink"), result=None)
        calls.append(call)
        call.result = yield from original(*args, **kwargs)
        return call.result

    monkeypatch.setattr(objecttracking, "track_recording", track_recording)
    return calls


def world_poses(obj, frames):
    """(F, 4, 4) the object's evaluated world matrix on each scene frame."""
    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(f)
        out.append(np.array(obj.matrix_world))
    return np.array(out)


def angle_deg(a, b):
    r = a[:3, :3].T @ b[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


# -- tracking ----------------------------------------------------------------------------------------
def test_tracks_onto_the_points_as_a_new_action(scene, spy):
    from hoi_animator.hoi_addon.object_tracking import object_mesh

    obj, path = scene
    truth_action = obj.animation_data.action
    assert truth_action.name == "HOI_cup Object"
    truth = world_poses(obj, range(1, FRAMES + 1))       # the import's ground truth keys
    assert bpy.ops.hoi.track_object.poll()
    assert bpy.ops.hoi.track_object() == {'FINISHED'}
    action = obj.animation_data.action
    assert action.name == "HOI_cup Object_tracked_1"
    assert truth_action.name in bpy.data.actions and truth_action.use_fake_user
    assert obj.rotation_mode == 'QUATERNION'
    tracked = world_poses(obj, range(1, FRAMES + 1))
    moved = np.linalg.norm(truth[-1][:3, 3] - truth[0][:3, 3])
    assert moved > 0.01                                  # the cup is lifted in these frames
    for f in range(FRAMES):
        assert np.linalg.norm(tracked[f][:3, 3] - truth[f][:3, 3]) < 0.004, f
        assert angle_deg(tracked[f], truth[f]) < 3.0, f
    # the mesh the tracker got is the object's own, in its object frame
    (call,) = spy
    vertices, faces = call.args[1]["cup Object"]
    np.testing.assert_allclose(vertices, object_mesh(obj)[0])
    assert call.kwargs["start"] == 0 and call.kwargs["stop"] is None and call.kwargs["first_pose"] is None
    # the keys: one per frame on location and rotation
    from hoi_animator.hoi_addon.actions import _fcurves_of
    curves = _fcurves_of(obj, action)
    assert sorted(curves) == [("location", i) for i in range(3)] + [("rotation_quaternion", i) for i in range(4)]
    assert all(len(fc.keyframe_points) == FRAMES for fc in curves.values())
    # again: the next free name, the first tracked action kept
    assert bpy.ops.hoi.track_object(start_frame=2, end_frame=4) == {'FINISHED'}
    assert obj.animation_data.action.name == "HOI_cup Object_tracked_2"
    assert action.use_fake_user
    assert all(len(fc.keyframe_points) == 3 for fc in _fcurves_of(obj, obj.animation_data.action).values())
    assert spy[1].kwargs["start"] == 2 and spy[1].kwargs["stop"] == 5


def test_a_scanned_mesh_from_its_placement(scene, spy, tmp_path):
    """An imported scan at the origin, placed by hand over the first frame: tracked from there."""
    from hoi_animator.core.recording import open_recording
    from hoi_animator.core.scanning import write_mesh_ply
    from hoi_animator.hoi_addon.object_tracking import choose_recording, pose_in_camera, set_world_pose

    obj, path = scene
    with open_recording(path) as rec:
        vertices, faces = rec.object_mesh()
    ply = tmp_path / "cup_scan.ply"
    write_mesh_ply(str(ply), vertices, faces)
    assert bpy.ops.hoi.import_scan(filepath=str(ply)) == {'FINISHED'}
    scan = bpy.context.view_layer.objects.active
    assert scan.name == "cup_scan" and scan.animation_data is None
    bpy.context.scene.frame_set(1)
    placed = np.array(obj.matrix_world)
    placed[:3, 3] += (0.004, -0.003, 0.002)              # near, not exactly on the points
    set_world_pose(scan, placed)
    first = pose_in_camera(scan, choose_recording(bpy.context.scene))
    np.testing.assert_allclose(choose_recording(bpy.context.scene).world_from_opencv() @ first, placed, atol=1e-6)
    assert bpy.ops.hoi.track_object(from_placement=True) == {'FINISHED'}
    (call,) = spy
    np.testing.assert_allclose(call.kwargs["first_pose"], first, atol=1e-6)
    assert call.result.methods[0] == "given"
    assert scan.animation_data.action.name == "HOI_cup_scan_tracked_1"
    truth = world_poses(obj, range(1, FRAMES + 1))
    tracked = world_poses(scan, range(1, FRAMES + 1))
    assert max(np.linalg.norm(tracked[:, :3, 3] - truth[:, :3, 3], axis=1)) < 0.004


def test_recording_frame_start_places_the_keys(scene, spy):
    obj, _ = scene
    bpy.data.objects["cup Depth"]["hoi_recording_frame_start"] = 11
    assert bpy.ops.hoi.track_object(start_frame=1, end_frame=2) == {'FINISHED'}
    from hoi_animator.hoi_addon.actions import _fcurves_of
    fc = _fcurves_of(obj, obj.animation_data.action)[("location", 0)]
    assert [k.co[0] for k in fc.keyframe_points] == [12.0, 13.0]


def test_undo_restores_the_object(scene):
    from hoi_animator.operators.track_object import HOI_OT_track_object

    assert {'REGISTER', 'UNDO'} <= HOI_OT_track_object.bl_options
    before = scene_fingerprint()
    bpy.ops.ed.undo_push(message="before tracking")
    assert bpy.ops.hoi.track_object(end_frame=1) == {'FINISHED'}
    assert scene_fingerprint() != before
    bpy.ops.ed.undo_push(message="Track Object")
    assert bpy.ops.ed.undo() == {'FINISHED'}
    assert scene_fingerprint() == before


# -- the modal path ----------------------------------------------------------------------------------
def _modal(**settings):
    from hoi_animator.hoi_addon.runner import ModalJobMixin
    from hoi_animator.operators.track_object import HOI_OT_track_object as Op

    class ModalTrack(ModalJobMixin):
        job_name = Op.job_name
        make_job, finish, finish_cancelled, cleanup, _apply = (Op.make_job, Op.finish, Op.finish_cancelled,
                                                              Op.cleanup, Op._apply)
        _sink, _obj_name, _recording, _start = None, None, None, 0

        def __init__(self):
            self.recording, self.start_frame, self.end_frame = "", 0, -1
            self.from_placement, self.use_skin = False, True
            self.__dict__.update(settings)
            self.reports = []

        def report(self, kind, text):
            self.reports.append((kind, text))

    return ModalTrack(), Context()


def test_modal_escape_keys_the_frames_done(scene, spy):
    obj, _ = scene
    op, context = _modal()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    while not spy or len(spy[0].sink) < 2:
        assert op.step(context, budget=0.0) == {'RUNNING_MODAL'}
    assert op.modal(context, types.SimpleNamespace(type='ESC', value='PRESS')) == {'FINISHED'}
    from hoi_animator.hoi_addon.actions import _fcurves_of
    assert obj.animation_data.action.name == "HOI_cup Object_tracked_1"
    assert all(len(fc.keyframe_points) == 2 for fc in _fcurves_of(obj, obj.animation_data.action).values())
    assert spy[0].result is None
    assert op.reports[0] == ({'WARNING'}, "HOI track object: cancelled")
    assert op.reports[-1][1].startswith("Kept the 2 frames tracked before cancelling")
    assert ("progress_end",) in context.window_manager.calls


def test_modal_escape_before_a_frame_changes_nothing(scene):
    op, context = _modal()
    before = scene_fingerprint()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    assert op.cancel_job(context) == {'CANCELLED'}
    assert op.reports[-1] == ({'INFO'}, "No frame was tracked before cancelling; the object is unchanged")
    assert scene_fingerprint() == before


# -- bad input: refused with a reason, nothing changed --------------------------------------------------
@pytest.mark.parametrize("case,message", [
    ("nothing active", r"select the object's mesh to track"),
    ("camera", r"'cup Camera' is a camera, not a mesh"),
    ("hand", r"'HOI Hand\.R' is a HOI hand"),
    ("points", r"'cup Depth' is a recording's depth point cloud"),
    ("no faces", r"mesh 'Loose' has no faces: an object to track needs a surface"),
    ("no recording", r"the scene has no imported recording"),
    ("missing file", r"the scene's recording .*cup\.mcap does not exist"),
    ("edit mode", r"switch to Object Mode"),
])
def test_poll_refuses_with_a_reason(scene, case, message):
    obj, path = scene
    if case == "nothing active":
        _activate(None)
    elif case in ("camera", "hand", "points"):
        _activate(bpy.data.objects[{"camera": "cup Camera", "hand": "HOI Hand.R", "points": "cup Depth"}[case]])
    elif case == "no faces":
        mesh = bpy.data.meshes.new("Loose")
        mesh.from_pydata([(0, 0, 0), (0.1, 0, 0)], [], [])
        loose = bpy.data.objects.new("Loose", mesh)
        bpy.context.scene.collection.objects.link(loose)
        _activate(loose)
    elif case == "no recording":
        del bpy.data.objects["cup Camera"]["hoi_recording_camera"]
    elif case == "missing file":
        os.remove(path)
    elif case == "edit mode":
        bpy.ops.object.mode_set(mode='EDIT')
    before = scene_fingerprint()
    try:
        assert not bpy.ops.hoi.track_object.poll()
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.hoi.track_object()
        assert scene_fingerprint() == before
    finally:
        if case == "edit mode":
            bpy.ops.object.mode_set(mode='OBJECT')


@pytest.mark.parametrize("case,message", [
    ("frames", r"recording frames 3-1: the end comes before the start"),
    ("parented", r"object 'cup Object' is parented to 'cup Camera': .* clear its parent"),
    ("other recording", r"other\.mcap: this recording is not imported into the scene"),
    ("not a recording", r"bad\.mcap: not an MCAP file"),
    ("two recordings", r"the scene holds 2 recordings .*: choose one \(the operator's Recording\)"),
])
def test_bad_settings_are_refused_and_change_nothing(scene, case, message, tmp_path):
    obj, path = scene
    kwargs = {}
    if case == "frames":
        kwargs = dict(start_frame=3, end_frame=1)
    elif case == "parented":
        obj.parent = bpy.data.objects["cup Camera"]
    elif case == "other recording":
        kwargs = dict(recording=str(tmp_path / "other.mcap"))
    elif case == "two recordings":
        other = tmp_path / "second.mcap"
        shutil.copyfile(path, other)
        assert bpy.ops.hoi.import_recording(filepath=str(other)) == {'FINISHED'}
        _activate(obj)
    elif case == "not a recording":
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(b"this is no MCAP file" * 10)
        bpy.data.objects["cup Camera"]["hoi_recording_camera"] = str(bad)
    before = scene_fingerprint()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.hoi.track_object(**kwargs)
    assert scene_fingerprint() == before


def test_invoke_in_the_background_runs_synchronously(scene, capsys):
    assert bpy.ops.hoi.track_object('INVOKE_DEFAULT', end_frame=0) == {'FINISHED'}
    assert "HOI track object: [0/1]   0% tracking frame 0" in capsys.readouterr().out


def test_the_dialog_draws_every_setting(scene):
    from hoi_animator.operators.track_object import HOI_OT_track_object
    from tests.blender.ui_stubs import Layout

    log = []
    HOI_OT_track_object.draw(types.SimpleNamespace(layout=Layout(log)), bpy.context)
    drawn = [call[1][1] for call in log if call[0] == "prop"]
    assert drawn == ["recording", "start_frame", "end_frame", "from_placement", "use_skin"]
