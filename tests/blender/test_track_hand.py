"""hoi.track_hand: the hand tracker on an imported recording, keyed as a new Action on the rig.

The recording is a small synthetic capture (core.synth, the "fist" scenario,
4 frames at 320x240); the tracker runs with 8 samples and 2 levels, so the
tests check the plumbing (frames, keys, poses, Esc, errors), not tracking
accuracy (benchmarks measure that).
"""

import shutil
import types

import bpy
import numpy as np
import pytest
from tests.blender.ui_stubs import Context

pytestmark = pytest.mark.blender

FRAMES = 4
FAST = dict(samples=8, levels=2, backward_pass=False)   # one pass (the default): the second is its own test
WORLD_FROM_OPENCV = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])


# -- recordings -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fist_recording(tmp_path_factory, addon):
    from hoi_animator.core.jobs import run
    from hoi_animator.core.synth import synth_capture

    path = tmp_path_factory.mktemp("track") / "fist.mcap"
    run(synth_capture("fist", str(path), frames=10, stop=FRAMES, resolution=(320, 240)))
    return path


@pytest.fixture(scope="module")
def segments_only_recording(tmp_path_factory, addon):
    """A recording with /hand/segments but no /hand/keypoints: it imports a rig, but cannot start the tracker."""
    from hoi_animator.core.anatomy import default_anatomy
    from hoi_animator.core.kinematics import HandPose, forward_kinematics
    from hoi_animator.core.recording import CameraCalibration, RecordingWriter

    path = tmp_path_factory.mktemp("track") / "segments_only.mcap"
    palm = np.eye(4)
    palm[:3, 3] = (0.0, 0.0, 0.5)
    segments = forward_kinematics(default_anatomy("right"), HandPose(palm, np.zeros((15, 3))))
    calibration = CameraCalibration(K=np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]]), width=64, height=48)
    with RecordingWriter(str(path), calibration, hand_side="right", source="test") as writer:
        for f in range(3):
            writer.write_frame(1_000_000_000 + f * 40_000_000, np.full((48, 64), 0.6), hand_segments=segments)
    return path


def _import(path):
    assert bpy.ops.hoi.import_recording(filepath=str(path)) == {'FINISHED'}
    rig = next(o for o in bpy.data.objects if o.type == 'ARMATURE')
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    return rig


@pytest.fixture
def rig(fresh_file, fist_recording, tmp_path):
    """The imported rig of a private copy of the recording (a test may delete it), active and selected."""
    path = tmp_path / "fist.mcap"
    shutil.copyfile(fist_recording, path)
    return _import(path)


@pytest.fixture
def spy(monkeypatch):
    """Records every track_recording call: its arguments, its sink (filled as it goes) and its result."""
    from hoi_animator.core import handtracking

    calls = []
    original = handtracking.track_recording

    def track_recording(*args, **kwargs):
        call = types.SimpleNamespace(args=args, kwargs=kwargs, sink=kwargs.get("sink"), result=None)
        calls.append(call)
        call.result = yield from original(*args, **kwargs)
        return call.result

    monkeypatch.setattr(handtracking, "track_recording", track_recording)
    return calls


# -- helpers ------------------------------------------------------------------------------------
def fingerprint():
    """What a refused or failed tracking must leave exactly as it was."""
    scene = bpy.context.scene
    hands = {}
    for o in bpy.data.objects:
        if o.type == 'ARMATURE':
            anim = o.animation_data
            hands[o.name] = (anim.action.name if anim and anim.action else None,
                             sorted((k, str(v)) for k, v in o.items()))
    return {
        "actions": sorted((a.name, a.use_fake_user) for a in bpy.data.actions),
        "objects": sorted(o.name for o in bpy.data.objects),
        "hands": hands,
        "frames": (scene.frame_start, scene.frame_end, scene.frame_current),
        "active": getattr(bpy.context.view_layer.objects.active, "name", None),
    }


def keyed_frames_per_curve(rig, action):
    from hoi_animator.hoi_addon.actions import _fcurves_of

    out = {}
    for key, fc in _fcurves_of(rig, action).items():
        co = np.empty(2 * len(fc.keyframe_points))
        fc.keyframe_points.foreach_get("co", co)
        out[key] = co[0::2].tolist()
    return out


def rotation_angle(a, b):
    r = np.asarray(a, dtype=float)[:3, :3].T @ np.asarray(b, dtype=float)[:3, :3]
    sin = np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    return float(np.arctan2(sin, (np.trace(r) - 1.0) / 2.0))


# -- the import records what tracking needs -------------------------------------------------------
def test_the_imported_rig_knows_its_recording_and_frame_start(rig):
    assert rig["hoi_recording"].endswith("fist.mcap")
    assert rig["hoi_recording_frame_start"] == 1
    assert bpy.ops.hoi.track_hand.poll()


# -- background: synchronous, console progress ---------------------------------------------------
def test_background_run_writes_a_new_action_and_keeps_the_old_one(rig, spy, capsys):
    from hoi_animator.hoi_addon.actions import action_frames

    old = rig.animation_data.action
    assert old.name == "HOI_HOI Hand.R_recording"
    assert bpy.ops.hoi.track_hand(**FAST) == {'FINISHED'}
    new = rig.animation_data.action
    assert new.name == "HOI_HOI Hand.R_tracked_1"
    assert old.name in bpy.data.actions and old.use_fake_user  # never overwritten, kept
    assert action_frames(rig).tolist() == [1.0, 2.0, 3.0, 4.0]
    curves = keyed_frames_per_curve(rig, new)
    assert curves and all(frames == [1.0, 2.0, 3.0, 4.0] for frames in curves.values())  # one key per frame
    out = capsys.readouterr().out
    assert "HOI track: [4/4] 100% frame 3" in out
    # the tracker was asked for the whole recording with the operator's settings
    (call,) = spy
    settings = call.args[1]
    assert (settings.samples, settings.levels, settings.stride) == (8, 2, 1)
    assert call.kwargs["start"] == 0 and call.kwargs["stop"] is None
    assert call.result.frames == [0, 1, 2, 3]

    # a second run makes another action and keeps the first tracked one
    assert bpy.ops.hoi.track_hand(**FAST, end_frame=1) == {'FINISHED'}
    assert rig.animation_data.action.name == "HOI_HOI Hand.R_tracked_2"
    assert new.name in bpy.data.actions and new.use_fake_user
    assert action_frames(rig).tolist() == [1.0, 2.0]


def test_a_second_pass_backward_is_asked_for_and_counted(rig, spy, capsys):
    from hoi_animator.hoi_addon.actions import action_frames

    assert bpy.ops.hoi.track_hand(samples=8, levels=2, backward_pass=True) == {'FINISHED'}
    (call,) = spy
    assert call.args[1].passes == 2 and call.result.frames == [0, 1, 2, 3]
    assert action_frames(rig).tolist() == [1.0, 2.0, 3.0, 4.0]
    assert "HOI track: [7/7] 100% frame 0 (second pass, backward)" in capsys.readouterr().out
    spy.clear()
    assert bpy.ops.hoi.track_hand(**FAST) == {'FINISHED'}
    (call,) = spy
    assert call.args[1].passes == 1
    assert "HOI track: [4/4] 100% frame 3" in capsys.readouterr().out


def test_smoothing_is_passed_to_the_tracker(rig, spy):
    """Smoothing (frames) goes to HandTrackSettings.smooth_frames: 1 by default, 0 keys the
    estimates as the tracker made them."""
    assert bpy.ops.hoi.track_hand(**FAST) == {'FINISHED'}
    assert bpy.ops.hoi.track_hand(**FAST, smoothing=0.0) == {'FINISHED'}
    # Blender holds the property at its minimum: no negative smoothing reaches the tracker
    assert bpy.ops.hoi.track_hand(**FAST, smoothing=-1.0) == {'FINISHED'}
    assert [call.args[1].smooth_frames for call in spy] == [1.0, 0.0, 0.0]


def test_invoke_in_the_background_runs_synchronously(rig, capsys):
    from hoi_animator.hoi_addon.actions import action_frames

    assert bpy.ops.hoi.track_hand('INVOKE_DEFAULT', **FAST, end_frame=0) == {'FINISHED'}
    assert action_frames(rig).tolist() == [1.0]
    assert "HOI track: [1/1] 100% frame 0" in capsys.readouterr().out


def test_the_info_report_names_frames_time_and_action(rig, capfd):
    assert bpy.ops.hoi.track_hand(**FAST) == {'FINISHED'}
    out = capfd.readouterr().out  # Blender prints the operator's reports in the background
    info = next(line for line in out.splitlines() if line.startswith("Info: Tracked"))
    assert "Tracked 4 frames (recording frames 0-3 of fist.mcap" in info
    assert " s a frame" in info
    assert "'HOI_HOI Hand.R_tracked_1'" in info and "scene frames 1-4" in info
    assert "'HOI_HOI Hand.R_recording' is kept" in info


def test_the_keyed_pose_is_the_tracked_palm_and_angles(rig, spy):
    from hoi_animator.core.kinematics import inverse_kinematics
    from hoi_animator.hoi_addon.actions import read_pose_action
    from hoi_animator.hoi_addon.rig import anatomy_of, rig_bone_names

    assert bpy.ops.hoi.track_hand(**FAST) == {'FINISHED'}
    result = spy[0].result
    segments = result.segment_array()
    assert segments.shape == (FRAMES, 16, 4, 4)
    keyed = read_pose_action(rig, frames=[1, 2, 3, 4])
    np.testing.assert_allclose(keyed.palm, segments[:, 0], atol=1e-5)  # armature space = camera frame
    # the rig's own anatomy is the tracker's here (both fitted to frame 0's keypoints)
    assert anatomy_of(rig).to_json() == result.anatomy.to_json()
    np.testing.assert_allclose(keyed.angles, result.angles(), atol=1e-5)
    np.testing.assert_allclose(keyed.angles, inverse_kinematics(anatomy_of(rig), segments).angles, atol=1e-5)
    np.testing.assert_allclose(keyed.root_offsets, 0.0)  # the fingers stay on the rig's own roots

    # the evaluated bones: the palm where it was tracked, every bone with its segment's orientation
    names = rig_bone_names(rig)
    for scene_frame in (1, 3):
        bpy.context.scene.frame_set(scene_frame)
        tracked = segments[scene_frame - 1]
        world = np.array(rig.matrix_world)
        np.testing.assert_allclose(world, WORLD_FROM_OPENCV, atol=1e-6)
        palm = world @ np.array(rig.pose.bones[names[0]].matrix)
        np.testing.assert_allclose(palm, WORLD_FROM_OPENCV @ tracked[0], atol=1e-4)
        for s, name in enumerate(names):
            bone = np.array(rig.pose.bones[name].matrix)
            assert rotation_angle(bone, tracked[s]) < 1e-3, (scene_frame, name)


def test_a_tracker_anatomy_unlike_the_rig_s_keys_the_tracked_orientations(rig, monkeypatch):
    """The action is written for the rig's own anatomy: its bones take the tracked segments' orientations."""
    from hoi_animator.core import handtracking
    from hoi_animator.core.anatomy import default_anatomy
    from hoi_animator.core.kinematics import HandPose, forward_kinematics, inverse_kinematics
    from hoi_animator.hoi_addon.actions import read_pose_action
    from hoi_animator.hoi_addon.rig import anatomy_of, rig_bone_names

    other = default_anatomy("right", scale=1.1)  # not the anatomy fitted to the recording's keypoints
    rng = np.random.default_rng(5)
    palms = np.tile(np.eye(4), (3, 1, 1))
    palms[:, :3, 3] = [(0.01 * f, -0.02, 0.45) for f in range(3)]
    angles = rng.uniform(-0.2, 0.6, size=(3, 15, 3))
    segments = forward_kinematics(other, HandPose(palms, angles))

    def fake(path, settings=None, start=0, stop=None, sink=None, **kwargs):
        sink.anatomy = other
        for f in range(start, start + 3):
            sink.frames.append(f)
            sink.segments.append(segments[f - start])
            sink.seconds.append(0.5)
            yield f - start + 1, 3, f"frame {f}"
        return sink

    monkeypatch.setattr(handtracking, "track_recording", fake)
    assert bpy.ops.hoi.track_hand(**FAST, start_frame=1) == {'FINISHED'}
    mine = anatomy_of(rig)
    keyed = read_pose_action(rig)
    assert keyed.palm.shape == (3, 4, 4)
    np.testing.assert_allclose(keyed.palm, palms, atol=1e-5)
    expected = inverse_kinematics(mine, segments).angles
    np.testing.assert_allclose(keyed.angles, expected, atol=1e-5)
    np.testing.assert_allclose(keyed.angles, angles, atol=1e-5)  # rest orientations agree, lengths do not
    assert np.abs(mine.segment_lengths - other.segment_lengths).max() > 1e-3
    names = rig_bone_names(rig)
    for f in range(3):
        bpy.context.scene.frame_set(1 + 1 + f)  # recording frame 1 + f on scene frame 1 + (1 + f)
        for s, name in enumerate(names):
            assert rotation_angle(np.array(rig.pose.bones[name].matrix), segments[f, s]) < 1e-4, (f, name)


def test_a_frame_range_is_keyed_where_the_import_shows_those_frames(rig, spy):
    from hoi_animator.hoi_addon.actions import action_frames

    rig["hoi_recording_frame_start"] = 11  # e.g. the recording placed later in the scene
    assert bpy.ops.hoi.track_hand(**FAST, start_frame=1, end_frame=2, stride=2) == {'FINISHED'}
    (call,) = spy
    assert call.kwargs["start"] == 1 and call.kwargs["stop"] == 3 and call.args[1].stride == 2
    assert call.result.frames == [1, 2]
    assert action_frames(rig).tolist() == [12.0, 13.0]


def test_undo_restores_the_previous_action(rig):
    from hoi_animator.operators.track_hand import HOI_OT_track_hand

    assert {'REGISTER', 'UNDO'} <= HOI_OT_track_hand.bl_options
    before = fingerprint()
    bpy.ops.ed.undo_push(message="before tracking")
    assert bpy.ops.hoi.track_hand(**FAST) == {'FINISHED'}
    assert "HOI_HOI Hand.R_tracked_1" in bpy.data.actions
    bpy.ops.ed.undo_push(message="Track Hand")  # what the UI pushes after an UNDO operator finishes
    assert bpy.ops.ed.undo() == {'FINISHED'}
    assert "HOI_HOI Hand.R_tracked_1" not in bpy.data.actions
    rig = bpy.data.objects["HOI Hand.R"]
    assert rig.animation_data.action.name == "HOI_HOI Hand.R_recording"
    assert fingerprint() == before


# -- bad input: reported, nothing changed -----------------------------------------------------------
@pytest.mark.parametrize("case,message", [
    ("nothing active", r"select the hand rig of an imported recording"),
    ("camera", r"'fist Camera' is not a HOI hand"),
    ("added hand", r"hand 'HOI Hand\.R\.001' has no recording to track \(import one with File > Import"),
    ("missing file", r"its recording .*fist\.mcap does not exist"),
])
def test_poll_refuses_with_a_reason(rig, case, message):
    view_layer = bpy.context.view_layer
    if case == "nothing active":
        view_layer.objects.active = None
    elif case == "camera":
        view_layer.objects.active = bpy.data.objects["fist Camera"]
    elif case == "added hand":
        assert bpy.ops.hoi.add_hand() == {'FINISHED'}
        assert view_layer.objects.active.name == "HOI Hand.R.001"
    elif case == "missing file":
        import os
        os.remove(rig["hoi_recording"])
    before = fingerprint()
    assert not bpy.ops.hoi.track_hand.poll()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.hoi.track_hand(**FAST)
    assert fingerprint() == before


def test_poll_wants_object_or_pose_mode(rig):
    bpy.ops.object.mode_set(mode='POSE')
    try:
        assert bpy.ops.hoi.track_hand.poll()
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        with pytest.raises(RuntimeError, match="switch to Object or Pose Mode"):
            bpy.ops.hoi.track_hand(**FAST)
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')


def test_a_recording_without_keypoints_reports_and_changes_nothing(fresh_file, segments_only_recording):
    _import(segments_only_recording)  # the rig comes from /hand/segments (default anatomy)
    before = fingerprint()
    with pytest.raises(RuntimeError, match=r"segments_only\.mcap: frame 0 has no /hand/keypoints"):
        bpy.ops.hoi.track_hand(**FAST)
    assert fingerprint() == before


def test_an_end_before_the_start_is_refused(rig):
    before = fingerprint()
    with pytest.raises(RuntimeError, match=r"recording frames 3-1: the end comes before the start"):
        bpy.ops.hoi.track_hand(**FAST, start_frame=3, end_frame=1)
    with pytest.raises(RuntimeError, match=r"frame 7 to start from does not exist"):
        bpy.ops.hoi.track_hand(**FAST, start_frame=7)
    assert fingerprint() == before


# -- going on from the rig's pose (after a correction) ---------------------------------------------
def test_going_on_from_the_rig_s_pose_starts_there_and_keeps_the_frames_before(rig, spy, capfd):
    """Start From = Rig's Pose: the tracker starts from the rig's Action on the two scene frames
    before Start (here the imported recording's own motion, as a corrected track would be), with
    the rig's anatomy; the new Action holds those earlier frames unchanged and the tracked ones
    after them, and the old Action is kept."""
    from hoi_animator.core.kinematics import forward_kinematics
    from hoi_animator.hoi_addon.actions import action_frames, read_pose_action
    from hoi_animator.hoi_addon.rig import anatomy_of

    old = rig.animation_data.action
    before = read_pose_action(rig, old, frames=[1, 2])
    assert bpy.ops.hoi.track_hand(**FAST, start_frame=2, start_from='RIG') == {'FINISHED'}
    (call,) = spy
    resume = call.kwargs["resume"]
    expected = forward_kinematics(anatomy_of(rig), before)
    np.testing.assert_allclose(resume.previous, expected[0], atol=1e-9)
    np.testing.assert_allclose(resume.current, expected[1], atol=1e-9)
    assert resume.anatomy.to_json() == anatomy_of(rig).to_json()
    assert call.kwargs["start"] == 2 and call.result.frames == [2, 3]

    new = rig.animation_data.action
    assert new.name == "HOI_HOI Hand.R_tracked_1" and old.name in bpy.data.actions and old.use_fake_user
    assert action_frames(rig).tolist() == [1.0, 2.0, 3.0, 4.0]
    kept = read_pose_action(rig, new, frames=[1, 2])
    np.testing.assert_allclose(kept.palm, before.palm, atol=1e-5)
    np.testing.assert_allclose(kept.angles, before.angles, atol=1e-5)
    tracked = read_pose_action(rig, new, frames=[3, 4])
    np.testing.assert_allclose(tracked.palm, call.result.segment_array()[:, 0], atol=1e-5)
    info = next(line for line in capfd.readouterr().out.splitlines() if line.startswith("Info: Tracked"))
    assert "scene frames 3-4 (with 2 frames of 'HOI_HOI Hand.R_recording' around them)" in info

    # again, on one frame in the middle: the frames before Start and after End both stay
    earlier = read_pose_action(rig, new, frames=[1, 2, 3, 4])
    assert bpy.ops.hoi.track_hand(**FAST, start_frame=1, end_frame=1, start_from='RIG') == {'FINISHED'}
    newest = rig.animation_data.action
    assert newest.name == "HOI_HOI Hand.R_tracked_2" and new.use_fake_user
    assert action_frames(rig).tolist() == [1.0, 2.0, 3.0, 4.0]
    now = read_pose_action(rig, newest, frames=[1, 2, 3, 4])
    for k in (0, 2, 3):
        np.testing.assert_allclose(now.palm[k], earlier.palm[k], atol=1e-5)
        np.testing.assert_allclose(now.angles[k], earlier.angles[k], atol=1e-5)
    np.testing.assert_allclose(now.palm[1], spy[-1].result.segment_array()[0, 0], atol=1e-5)


def test_going_on_from_the_rig_s_pose_needs_no_keypoints(fresh_file, segments_only_recording, spy):
    """A recording without /hand/keypoints cannot start the tracker, but its rig's pose can."""
    from hoi_animator.hoi_addon.actions import action_frames

    _import(segments_only_recording)
    assert bpy.ops.hoi.track_hand(**FAST, start_frame=1, start_from='RIG') == {'FINISHED'}
    (call,) = spy
    assert call.kwargs["resume"].previous is None          # start 1: one frame before, no velocity
    assert call.result.frames == [1, 2]
    assert action_frames(bpy.context.active_object).tolist() == [1.0, 2.0, 3.0]


def test_going_on_from_the_rig_s_pose_refuses_what_it_cannot_start_from(rig):
    before = fingerprint()
    with pytest.raises(RuntimeError, match=r"needs the frame before Start; set Start to recording frame 1"):
        bpy.ops.hoi.track_hand(**FAST, start_frame=0, start_from='RIG')
    # the rig's Action keys scene frames 1-4: recording frame 5 (scene frame 6) is not among them
    with pytest.raises(RuntimeError, match=r"keys scene frames 1-4, not scene frame 5 \(recording frame 4"):
        bpy.ops.hoi.track_hand(**FAST, start_frame=5, start_from='RIG')
    assert fingerprint() == before
    rig.animation_data.action = None
    before = fingerprint()
    with pytest.raises(RuntimeError, match=r"has no Action to go on from"):
        bpy.ops.hoi.track_hand(**FAST, start_frame=2, start_from='RIG')
    assert fingerprint() == before


def test_a_tracker_error_after_some_frames_changes_nothing(rig, monkeypatch):
    from hoi_animator.core import handtracking
    from hoi_animator.core.errors import InvalidInputError

    def failing(path, settings=None, start=0, stop=None, sink=None, **kwargs):
        sink.frames.append(0)
        sink.segments.append(np.tile(np.eye(4), (16, 1, 1)))
        yield 1, 4, "frame 0"
        raise InvalidInputError(f"{path}: frame 1: the depth image is unreadable")

    monkeypatch.setattr(handtracking, "track_recording", failing)
    before = fingerprint()
    with pytest.raises(RuntimeError, match=r"frame 1: the depth image is unreadable"):
        bpy.ops.hoi.track_hand(**FAST)
    assert fingerprint() == before


def test_a_rig_deleted_while_tracking_is_reported(rig, monkeypatch):
    from hoi_animator.core import handtracking

    def deleting(path, settings=None, start=0, stop=None, sink=None, **kwargs):
        bpy.data.objects.remove(bpy.data.objects["HOI Hand.R"])
        yield 1, 1, "frame 0"
        return sink

    monkeypatch.setattr(handtracking, "track_recording", deleting)
    with pytest.raises(RuntimeError, match=r"hand 'HOI Hand\.R' is gone"):
        bpy.ops.hoi.track_hand(**FAST)
    assert not any(a.name.endswith("_tracked_1") for a in bpy.data.actions)


# -- the modal path (the UI: progress bar, Esc) ------------------------------------------------------


def _modal_track(**settings):
    from hoi_animator.hoi_addon.runner import ModalJobMixin
    from hoi_animator.operators.track_hand import HOI_OT_track_hand as Op

    class ModalTrack(ModalJobMixin):  # the operator's own methods on a plain Python object
        job_name = Op.job_name
        make_job, finish, finish_cancelled = Op.make_job, Op.finish, Op.finish_cancelled
        cleanup, _apply = Op.cleanup, Op._apply
        _sink, _rig_name, _path, _frame0, _resumed_action = None, None, None, 1, None

        def __init__(self):
            self.samples, self.levels, self.stride = FAST["samples"], FAST["levels"], 1
            self.start_frame, self.end_frame, self.start_from = 0, -1, 'KEYPOINTS'
            self.backward_pass, self.smoothing = False, 1.0
            self.__dict__.update(settings)
            self.reports = []

        def report(self, kind, text):
            self.reports.append((kind, text))

    return ModalTrack(), Context()


def test_modal_tracking_shows_progress_and_keys_at_the_end(rig):
    from hoi_animator.hoi_addon.actions import action_frames

    op, context = _modal_track()
    op.step_budget = 0.0  # one frame per timer tick
    before = fingerprint()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    timer = types.SimpleNamespace(type='TIMER', value='NOTHING')
    states = []
    while not states or states[-1] == {'RUNNING_MODAL'}:
        assert len(states) < FRAMES + 5, "the modal tracking does not end"
        if states:
            assert fingerprint() == before  # nothing is keyed while tracking
        states.append(op.modal(context, timer))
    assert states[-1] == {'FINISHED'}
    updates = [c[1] for c in context.window_manager.calls if c[0] == "progress_update"]
    # one update per frame (the tracker may report a start-up step at 0 first)
    assert [u for u in updates if u > 0] == pytest.approx([(i + 1) / FRAMES for i in range(FRAMES)])
    assert ("status_text_set", "HOI track: [2/4]  50% frame 1  (Esc to cancel)") in context.workspace.calls
    assert action_frames(rig).tolist() == [1.0, 2.0, 3.0, 4.0]
    assert op.reports[-1][0] == {'INFO'} and op.reports[-1][1].startswith("Tracked 4 frames")
    assert ("progress_end",) in context.window_manager.calls


@pytest.mark.parametrize("done", [1, 2])
def test_modal_escape_keeps_the_frames_tracked_so_far(rig, spy, done):
    from hoi_animator.hoi_addon.actions import action_frames, read_pose_action

    op, context = _modal_track()
    old = rig.animation_data.action
    op.start_job(context)
    while not spy or len(spy[0].sink) < done:  # one item per step: a frame (or a start-up step)
        assert op.step(context, budget=0.0) == {'RUNNING_MODAL'}
    assert len(spy[0].sink) == done
    assert op.modal(context, types.SimpleNamespace(type='ESC', value='PRESS')) == {'FINISHED'}
    assert rig.animation_data.action.name == "HOI_HOI Hand.R_tracked_1"
    assert action_frames(rig).tolist() == [float(f + 1) for f in range(done)]
    curves = keyed_frames_per_curve(rig, rig.animation_data.action)
    assert all(len(frames) == done for frames in curves.values())
    assert old.name in bpy.data.actions and old.use_fake_user
    sink = spy[0].sink
    assert len(sink) == done and spy[0].result is None  # closed before it returned
    np.testing.assert_allclose(read_pose_action(rig).palm, sink.segment_array()[:, 0], atol=1e-5)
    assert op.reports[0] == ({'WARNING'}, "HOI track: cancelled")
    assert op.reports[-1][0] == {'INFO'}
    assert op.reports[-1][1].startswith(f"Kept the {done} frame{'s' * (done != 1)} tracked before cancelling")
    assert ("progress_end",) in context.window_manager.calls


def test_modal_escape_during_the_second_pass_keeps_the_whole_first_pass(rig, spy):
    from hoi_animator.hoi_addon.actions import action_frames, read_pose_action

    op, context = _modal_track(backward_pass=True)
    op.start_job(context)
    while not spy or len(spy[0].sink) < FRAMES:
        assert op.step(context, budget=0.0) == {'RUNNING_MODAL'}
    first_pass = spy[0].sink.segment_array().copy()
    assert op.step(context, budget=0.0) == {'RUNNING_MODAL'}     # a frame of the second pass
    assert op.modal(context, types.SimpleNamespace(type='ESC', value='PRESS')) == {'FINISHED'}
    assert action_frames(rig).tolist() == [1.0, 2.0, 3.0, 4.0]
    # what was tracked is smoothed over time as a finished job's output is (Smoothing 1 frame)
    from hoi_animator.core.transforms import smooth_poses
    kept = smooth_poses(first_pass, op.smoothing)
    assert not np.allclose(kept[:, 0], first_pass[:, 0], atol=1e-5)
    np.testing.assert_allclose(read_pose_action(rig).palm, kept[:, 0], atol=1e-5)
    assert op.reports[-1][1].startswith(f"Kept the {FRAMES} frames tracked before cancelling")


def test_modal_escape_before_any_frame_changes_nothing(rig):
    op, context = _modal_track()
    before = fingerprint()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    assert op.cancel_job(context) == {'CANCELLED'}
    assert op.reports == [({'WARNING'}, "HOI track: cancelled"),
                          ({'INFO'}, "No frame was tracked before cancelling; the hand is unchanged")]
    assert fingerprint() == before


def test_modal_tracker_error_changes_nothing(fresh_file, segments_only_recording):
    _import(segments_only_recording)
    op, context = _modal_track()
    before = fingerprint()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    states = [op.step(context, budget=0.0)]
    while states[-1] == {'RUNNING_MODAL'} and len(states) < 3:  # a start-up step may come first
        states.append(op.step(context, budget=0.0))
    assert states[-1] == {'CANCELLED'}
    assert len(op.reports) == 1 and op.reports[0][0] == {'ERROR'}
    assert "no /hand/keypoints" in op.reports[0][1]
    assert fingerprint() == before


# -- the sidebar ---------------------------------------------------------------------------------

def test_the_sidebar_has_a_track_hand_button(rig):
    from tests.blender.ui_stubs import draw_panels

    log = draw_panels(bpy.context).log
    operators = [(args[0], kw.get("text")) for name, args, kw in log if name == "operator"]
    assert ("hoi.track_hand", "Track Hand") in operators
    labels = [kw.get("text") for name, args, kw in log if name == "label"]
    assert any(text.startswith("fist.mcap: ") for text in labels)
