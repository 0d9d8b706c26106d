"""The pictures each workflow step writes where the sidebar offers them (issue #7, "Pictures where
people look"; hoi_addon/step_pictures.py): Track Hand's error curve, Train Object's training
plots, Build Prior's density, Synthesize Hand's shot metrics; each found by the sidebar's state
(hoi_addon.scene_state) afterwards, and none written for an unsaved .blend where it belongs
beside the .blend.
"""

import json
import os
from pathlib import Path

import bpy
import pytest
from tests.blender.scene_tools import cup_capture

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_scenes"


def _activate(obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    if obj is not None:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def _pictures(state) -> dict:
    return {os.path.basename(p.path): p.label for p in state.pictures}


@pytest.fixture
def pestle_shot(fresh_file, tmp_path):
    """sample_scenes/mortar_pestle.blend saved as tmp_path/shot.blend, its models beside it."""
    (tmp_path / "models").symlink_to(SAMPLES / "models")
    assert bpy.ops.wm.open_mainfile(filepath=str(SAMPLES / "mortar_pestle.blend")) == {'FINISHED'}
    assert bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend")) == {'FINISHED'}
    return tmp_path


def test_synthesize_hand_writes_the_shot_metrics_the_sidebar_shows(pestle_shot):
    from hoi_animator.hoi_addon.scene_state import animate_state

    assert bpy.ops.hoi.synthesize_hand() == {'FINISHED'}
    data = json.loads((pestle_shot / "shot_metrics.json").read_text())
    assert data["summary"]["frames"] == 135 and len(data["per_frame"]["penetration_mm"]) == 135
    assert (pestle_shot / "shot_metrics.png").stat().st_size > 0
    assert _pictures(animate_state(bpy.context)).get("shot_metrics.png") == "Shot Metrics"
    # without it, the files are left as they are
    before = (pestle_shot / "shot_metrics.json").stat().st_mtime_ns
    assert bpy.ops.hoi.synthesize_hand(write_metrics=False) == {'FINISHED'}
    assert (pestle_shot / "shot_metrics.json").stat().st_mtime_ns == before


def test_pictures_beside_an_unsaved_blend_are_skipped(fresh_file):
    from hoi_animator.hoi_addon.step_pictures import blend_folder, write_shot_metrics, write_tracking_error

    assert blend_folder() is None
    assert write_shot_metrics(None, 1, "HOI_Cup_1") is None
    assert write_tracking_error(None, "missing.mcap", []) is None


def test_a_failing_picture_is_a_warning_not_a_failure():
    from hoi_animator.hoi_addon.step_pictures import report_pictures

    reports = []

    class Operator:
        def report(self, kind, text):
            reports.append((kind, text))

    def broken():
        raise OSError("disk full")

    report_pictures(Operator(), "Shot metrics", broken)
    report_pictures(Operator(), "Shot metrics", lambda: ("/a.json", "/a.png"))
    assert reports == [({'WARNING'}, "Shot metrics not written: disk full"),
                       ({'INFO'}, "Shot metrics: /a.json, /a.png")]


def test_train_object_writes_its_plots_the_sidebar_shows(fresh_file, tmp_path):
    from hoi_animator.hoi_addon.scene_state import model_pictures

    empty = bpy.data.objects.new("Camera Body", None)
    bpy.context.scene.collection.objects.link(empty)
    _activate(empty)
    model = tmp_path / "camera.hoimodel"
    assert bpy.ops.hoi.train_object(filepath=str(SAMPLES / "recordings" / "camera.mcap"),
                                    model_path=str(model)) == {'FINISHED'}
    written = sorted(p.name for p in (tmp_path / "plots").iterdir())
    # thesis figures 6.4 (object states) and 6.6 (hand states) of the demonstration, 6.9 per state
    assert "camera_hand_states.png" in written
    assert {"Camera Body_state0_poses.png", "Camera Body_state1_poses.png"} <= set(written)
    offered = _pictures_of(model_pictures(empty))
    assert "camera_hand_states.png" in offered and "Camera Body_state0_poses.png" in offered


def _pictures_of(pictures) -> set:
    return {os.path.basename(p.path) for p in pictures}


def test_build_prior_writes_its_density_the_sidebar_shows(fresh_file, tmp_path):
    from hoi_animator.hoi_addon.scene_state import prior_state

    capture = cup_capture(tmp_path / "cup.mcap")
    assert bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend")) == {'FINISHED'}
    assert bpy.ops.hoi.import_recording(filepath=str(capture)) == {'FINISHED'}
    _activate(bpy.data.objects["cup Object"])
    assert bpy.ops.hoi.build_prior() == {'FINISHED'}
    density = tmp_path / "priors" / "cup Object_density.png"
    assert density.stat().st_size > 0
    assert _pictures(prior_state(bpy.context)).get(density.name) == "Prior Density"


def test_track_hand_writes_the_error_curve_against_the_capture_truth(fresh_file, tmp_path):
    from hoi_animator.core.jobs import run
    from hoi_animator.core.synth import synth_capture
    from hoi_animator.hoi_addon.scene_state import track_state

    recording = tmp_path / "fist.mcap"
    run(synth_capture("fist", str(recording), frames=10, stop=3, resolution=(320, 240)))
    assert bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend")) == {'FINISHED'}
    assert bpy.ops.hoi.import_recording(filepath=str(recording)) == {'FINISHED'}
    assert bpy.ops.hoi.track_hand(end_frame=2, samples=16, levels=2) == {'FINISHED'}
    curve = tmp_path / "fist_track_error.png"
    assert curve.stat().st_size > 0
    assert _pictures(track_state(bpy.context)).get(curve.name) == "Tracking Error"


def test_the_error_curve_needs_truth_beyond_the_first_frame(tmp_path, addon):
    """A real recording carries keypoints only on its first frame (to start from): no curve."""
    import numpy as np

    from hoi_animator.core.anatomy import default_anatomy
    from hoi_animator.core.handmetrics import errors_against_recording
    from hoi_animator.core.jobs import run
    from hoi_animator.core.kinematics import HandPose, forward_kinematics
    from hoi_animator.core.synth import synth_capture

    recording = tmp_path / "fist.mcap"
    run(synth_capture("fist", str(recording), frames=10, stop=3, resolution=(160, 120)))
    anatomy = default_anatomy()
    poses = forward_kinematics(anatomy, HandPose.rest())
    frames, errors = errors_against_recording(anatomy, [0, 1, 2], np.stack([poses] * 3), recording)
    assert list(frames) == [0, 1, 2] and np.all(errors > 0)
    assert errors_against_recording(anatomy, [0], poses[None], recording) is None
    assert errors_against_recording(anatomy, [7, 8], np.stack([poses] * 2), recording) is None
