"""hoi.build_prior: the active object's hand pose prior from the scene's animated hand and object.

The scene is a small synthetic cup capture (8 frames of the lift, 160x120) imported: its hand
rig carries the recording's ground-truth hand Action and its object the ground-truth pose
Action, the demonstration Track Hand and Track Object would give (tracking is tested on its own).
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
    return cup_capture(tmp_path_factory.mktemp("build_prior") / "cup.mcap", stop=84 + FRAMES)


def _activate(obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    if obj is not None:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


@pytest.fixture
def scene(fresh_file, capture, tmp_path):
    """The imported capture in a .blend saved in tmp_path/shot; the object active."""
    folder = tmp_path / "shot"
    folder.mkdir()
    path = folder / "cup.mcap"
    shutil.copyfile(capture, path)
    assert bpy.ops.wm.save_as_mainfile(filepath=str(folder / "scene.blend")) == {'FINISHED'}
    assert bpy.ops.hoi.import_recording(filepath=str(path)) == {'FINISHED'}
    obj = bpy.data.objects["cup Object"]
    _activate(obj)
    return obj, folder


def test_builds_beside_the_blend_and_sets_hoi_prior(scene, capture):
    from hoi_animator.core.prior import HandPrior, sequence_from_recording

    obj, folder = scene
    assert bpy.ops.hoi.build_prior.poll()
    assert bpy.ops.hoi.build_prior() == {'FINISHED'}
    assert obj["hoi_prior"] == "//priors/cup Object.npz"
    prior = HandPrior.load(folder / "priors" / "cup Object.npz")
    assert not [p for p in os.listdir(folder / "priors") if p.endswith(".tmp")]  # written atomically
    # the same demonstration read from the recording by the core (camera frame) gives the same prior
    truth = sequence_from_recording(str(capture))
    assert len(prior.samples) == len(truth.frames) >= 3
    np.testing.assert_allclose(prior.samples[:, 0], truth.segments[:, 0], atol=2e-4)   # palm in the object frame
    np.testing.assert_allclose(prior.mesh_vertices, truth.mesh_vertices, atol=1e-6)
    touched = {s for s in range(16) if len(prior.contacts[s])}
    assert {4, 7} <= touched                                  # thumb_dp and index_dp touch the cup
    # a second prior gets the next free name; the first stays
    assert bpy.ops.hoi.build_prior(all_frames=True) == {'FINISHED'}
    assert obj["hoi_prior"] == "//priors/cup Object_2.npz"
    assert len(HandPrior.load(folder / "priors" / "cup Object_2.npz").samples) == FRAMES
    assert (folder / "priors" / "cup Object.npz").is_file()


def test_a_chosen_file_and_frame_range(scene, tmp_path_factory):
    from hoi_animator.core.prior import HandPrior

    obj, _ = scene
    out = tmp_path_factory.mktemp("elsewhere") / "cup_prior.npz"
    assert bpy.ops.hoi.build_prior(filepath=str(out), frame_start=2, frame_end=4, all_frames=True,
                                   hand="HOI Hand.R") == {'FINISHED'}
    assert obj["hoi_prior"] == str(out)                       # outside the .blend's folder: absolute
    assert len(HandPrior.load(out).samples) == 3


def test_undo_removes_hoi_prior_and_keeps_the_file(scene):
    from hoi_animator.operators.build_prior import HOI_OT_build_prior

    obj, folder = scene
    assert {'REGISTER', 'UNDO'} <= HOI_OT_build_prior.bl_options
    before = scene_fingerprint()
    bpy.ops.ed.undo_push(message="before")
    assert bpy.ops.hoi.build_prior() == {'FINISHED'}
    bpy.ops.ed.undo_push(message="Build Prior")
    assert bpy.ops.ed.undo() == {'FINISHED'}
    assert scene_fingerprint() == before
    assert "hoi_prior" not in bpy.data.objects["cup Object"].keys()
    assert (folder / "priors" / "cup Object.npz").is_file()


def test_modal_escape_writes_nothing(scene):
    from hoi_animator.hoi_addon.runner import ModalJobMixin
    from hoi_animator.operators.build_prior import HOI_OT_build_prior as Op

    obj, folder = scene

    class Modal(ModalJobMixin):
        job_name, make_job, finish, cleanup = Op.job_name, Op.make_job, Op.finish, Op.cleanup
        _obj_name = _path = _make_folder = _hand_name = None
        _first_frame = 0
        filepath, hand, frame_start, frame_end, all_frames = "", "", -1, -1, False
        contact_threshold, sigma_factor = 3.0, 10.0
        reports = []

        def report(self, kind, text):
            self.reports.append((kind, text))

    op, context = Modal(), Context()
    before = scene_fingerprint()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    assert op.step(context, budget=0.0) == {'RUNNING_MODAL'}
    assert op.modal(context, types.SimpleNamespace(type='ESC', value='PRESS')) == {'CANCELLED'}
    assert scene_fingerprint() == before
    assert not (folder / "priors").exists()


# -- bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize("case,message", [
    ("hand active", r"'HOI Hand\.R' is a HOI hand"),
    ("object not animated", r"object 'cup Object' has no animation: track it first"),
    ("no animated hand", r"the scene has no animated HOI hand"),
])
def test_poll_refuses_with_a_reason(scene, case, message):
    obj, _ = scene
    if case == "hand active":
        _activate(bpy.data.objects["HOI Hand.R"])
    elif case == "object not animated":
        obj.animation_data_clear()
    elif case == "no animated hand":
        bpy.data.objects["HOI Hand.R"].animation_data_clear()
    before = scene_fingerprint()
    assert not bpy.ops.hoi.build_prior.poll()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.hoi.build_prior()
    assert scene_fingerprint() == before


@pytest.mark.parametrize("case,message", [
    ("unsaved", r"the \.blend file is not saved: save it .* or choose a prior file"),
    ("add-on folder", r"is inside the add-on's folder"),
    ("not npz", r"cup\.txt: choose a \.npz file name for the prior"),
    ("no folder", r"the folder .*missing does not exist"),
    ("not a hand", r"'cup Camera' is not a HOI hand of this file"),
    ("frames reversed", r"frames 5-2: the end comes before the start"),
    ("frames outside", r"frames 1-20: hand 'HOI Hand\.R' is keyed only on frames 1-8"),
    ("never held", r"no firmly held frame found"),
])
def test_bad_input_is_refused_and_writes_nothing(scene, case, message, tmp_path):
    from hoi_animator.hoi_addon.grasping import addon_folder

    obj, folder = scene
    kwargs = {}
    if case == "unsaved":
        bpy.ops.wm.read_homefile(use_empty=True)
        assert bpy.ops.hoi.import_recording(filepath=str(folder / "cup.mcap")) == {'FINISHED'}
        obj = bpy.data.objects["cup Object"]
        _activate(obj)
    elif case == "add-on folder":
        kwargs = dict(filepath=os.path.join(addon_folder(), "cup.npz"))
    elif case == "not npz":
        kwargs = dict(filepath=str(tmp_path / "cup.txt"))
    elif case == "no folder":
        kwargs = dict(filepath=str(tmp_path / "missing" / "cup.npz"))
    elif case == "not a hand":
        kwargs = dict(hand="cup Camera")
    elif case == "frames reversed":
        kwargs = dict(frame_start=5, frame_end=2)
    elif case == "frames outside":
        kwargs = dict(frame_start=1, frame_end=20)
    elif case == "never held":
        # the object stands still while the hand moves: no frame where they move together
        obj.animation_data.action = None
        obj.keyframe_insert("location", frame=1)
    before = scene_fingerprint()
    files = sorted(os.listdir(folder)) + sorted(os.listdir(addon_folder()))
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.hoi.build_prior(**kwargs)
    assert scene_fingerprint() == before
    assert sorted(os.listdir(folder)) + sorted(os.listdir(addon_folder())) == files
    assert not (tmp_path / "cup.txt").exists()


def test_the_dialog_draws_every_setting(scene):
    from hoi_animator.operators.build_prior import HOI_OT_build_prior
    from tests.blender.ui_stubs import Layout

    log = []
    HOI_OT_build_prior.draw(types.SimpleNamespace(layout=Layout(log)), bpy.context)
    drawn = [call[1][1] for call in log if call[0] in ("prop", "prop_search")]
    assert drawn == ["filepath", "hand", "frame_start", "frame_end", "all_frames", "contact_threshold",
                     "sigma_factor"]
