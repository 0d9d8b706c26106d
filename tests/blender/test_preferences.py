"""The add-on's preferences (hoi_addon/preferences.py): quality preset, threads, cache folder, and
where the operators write learned files by default (never inside the add-on's folder).

The tests register the add-on by script (conftest's ``addon`` fixture), so Blender has no
preferences entry for it: without one the defaults apply (FINAL, automatic threads, no chosen
cache folder), which ``test_without_preferences_the_defaults_apply`` checks. The other tests add
the entry as enabling the add-on does (``preferences.addons.new()`` with the package's name),
which gives them the real HOI_AddonPreferences, and remove it afterwards.
"""

import os

import bpy
import numpy as np
import pytest

pytestmark = pytest.mark.blender


@pytest.fixture
def prefs(fresh_file):
    from hoi_animator.hoi_addon import preferences

    assert preferences.get_preferences() is None
    entry = bpy.context.preferences.addons.new()
    entry.module = preferences.ROOT_PACKAGE
    try:
        found = preferences.get_preferences()
        assert found is not None and found.bl_rna.identifier == "HOI_AddonPreferences"
        yield found
    finally:
        bpy.context.preferences.addons.remove(entry)
        preferences.apply_threads(0)


@pytest.fixture
def recording(tmp_path):
    """A tiny recording (64x48, 3 frames, ground-truth segments) to import a trackable rig from."""
    from hoi_animator.core.anatomy import default_anatomy
    from hoi_animator.core.kinematics import HandPose, forward_kinematics
    from hoi_animator.core.recording import CameraCalibration, RecordingWriter

    path = tmp_path / "tiny.mcap"
    palm = np.eye(4)
    palm[:3, 3] = (0.0, 0.0, 0.5)
    segments = forward_kinematics(default_anatomy("right"), HandPose(palm, np.zeros((15, 3))))
    calibration = CameraCalibration(K=np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]]), width=64, height=48)
    with RecordingWriter(str(path), calibration, source="preferences test") as writer:
        for f in range(3):
            writer.write_frame(1_000_000_000 + f * 40_000_000, np.full((48, 64), 0.6), hand_segments=segments)
    return path


def _imported_rig(path):
    assert bpy.ops.hoi.import_recording(filepath=str(path)) == {'FINISHED'}
    rig = next(o for o in bpy.data.objects if o.type == 'ARMATURE')
    bpy.context.view_layer.objects.active = rig
    rig.select_set(True)
    return rig


class Stop(Exception):
    pass


@pytest.fixture
def captured_tracking(monkeypatch):
    """track_recording replaced by a job that records its settings and fails (nothing is keyed)."""
    from hoi_animator.core import handtracking
    from hoi_animator.core.errors import InvalidInputError

    calls = []

    def track_recording(path, settings, **kwargs):
        calls.append(settings)
        raise InvalidInputError("stopped by the test after reading the settings")
        yield  # a generator, as the real job

    monkeypatch.setattr(handtracking, "track_recording", track_recording)
    return calls


def test_without_preferences_the_defaults_apply(fresh_file):
    from hoi_animator.hoi_addon import preferences

    assert preferences.get_preferences() is None      # registered by script: no preferences entry
    assert preferences.quality() == "FINAL"
    assert preferences.preset_value("track_samples") == 64 and preferences.preset_value("track_levels") == 15
    assert preferences.cache_folder() is None          # an unsaved .blend outside an extension


def test_final_is_the_settings_own_defaults_and_draft_is_cheaper(addon):
    from hoi_animator.core.handtracking import HandTrackSettings
    from hoi_animator.core.objectstates import StateSettings
    from hoi_animator.hoi_addon.preferences import QUALITY_PRESETS
    final, draft = QUALITY_PRESETS["FINAL"], QUALITY_PRESETS["DRAFT"]
    assert (final["track_samples"], final["track_levels"]) == (HandTrackSettings.samples, HandTrackSettings.levels)
    assert (final["train_scan_points"], final["train_icp_iterations"]) == (StateSettings.max_points,
                                                                          StateSettings.icp_iterations)
    # the operator's own defaults (shown before the preset fills them in) are Final's
    defaults = bpy.ops.hoi.track_hand.get_rna_type().properties
    assert (defaults["samples"].default, defaults["levels"].default) == (final["track_samples"], final["track_levels"])
    assert (draft["track_samples"], draft["track_levels"]) == (32, 5)
    assert all(draft[k] < final[k] for k in final)


def test_track_hand_takes_samples_and_levels_from_the_preset_unless_set(prefs, recording, captured_tracking):
    _imported_rig(recording)
    prefs.quality = 'DRAFT'
    with pytest.raises(RuntimeError, match="stopped by the test"):
        bpy.ops.hoi.track_hand()
    with pytest.raises(RuntimeError, match="stopped by the test"):
        bpy.ops.hoi.track_hand(samples=7)                      # set explicitly: kept
    prefs.quality = 'FINAL'
    with pytest.raises(RuntimeError, match="stopped by the test"):
        bpy.ops.hoi.track_hand(levels=3)
    got = [(s.samples, s.levels) for s in captured_tracking]
    assert got == [(32, 5), (7, 5), (64, 3)]
    assert not bpy.data.actions or all(not a.name.endswith("_tracked") for a in bpy.data.actions)


def test_train_object_takes_the_scan_cost_from_the_preset(prefs, recording, tmp_path, monkeypatch):
    from hoi_animator.core import animation
    from hoi_animator.core.errors import InvalidInputError

    seen = []

    def iter_train_object(paths, **kwargs):
        seen.append(kwargs["state_settings"])
        raise InvalidInputError("stopped by the test after reading the settings")
        yield

    monkeypatch.setattr(animation, "iter_train_object", iter_train_object)
    bpy.ops.mesh.primitive_cube_add(size=0.1)
    for quality in ("DRAFT", "FINAL"):
        prefs.quality = quality
        with pytest.raises(RuntimeError, match="stopped by the test"):
            bpy.ops.hoi.train_object(filepath=str(recording), model_path=str(tmp_path / "cube.hoimodel"))
    assert [(s.max_points, s.icp_iterations) for s in seen] == [(100, 5), (200, 10)]
    assert not (tmp_path / "cube.hoimodel").exists()


def test_threads_reach_the_blas_libraries_and_child_processes(prefs):
    from hoi_animator.hoi_addon import preferences

    before = {name: os.environ.get(name) for name in preferences.THREAD_VARIABLES}
    prefs.threads = 1                                          # the update callback applies it
    assert all(os.environ[name] == "1" for name in preferences.THREAD_VARIABLES)
    applied = preferences.apply_thread_preference()
    numpy_blas = [p for p in applied["blas"] if "numpy" in p]
    assert numpy_blas, f"numpy's OpenBLAS was not found among {sorted(applied['blas'])}"
    assert set(applied["blas"].values()) == {1}
    np.linalg.svd(np.random.default_rng(0).normal(size=(200, 200)))    # BLAS still works with 1 thread
    prefs.threads = 0                                          # automatic: the environment as before
    assert {name: os.environ.get(name) for name in preferences.THREAD_VARIABLES} == before
    automatic = preferences.apply_thread_preference()["blas"]
    assert all(n >= 1 for n in automatic.values())
    with pytest.raises(ValueError):
        preferences.apply_threads(-1)


@pytest.mark.filterwarnings("ignore:.*blend relative:RuntimeWarning")  # Blender's note on "//" in preferences
def test_cache_folder_choices(prefs, tmp_path, monkeypatch):
    from hoi_animator.core.errors import ExportError
    from hoi_animator.hoi_addon import preferences

    assert preferences.cache_folder() is None                  # unsaved, not an extension, none chosen
    prefs.cache_folder = str(tmp_path / "my cache")
    assert preferences.cache_folder() == str(tmp_path / "my cache") and (tmp_path / "my cache").is_dir()
    prefs.cache_folder = "//relative"
    assert preferences.cache_folder() is None                  # relative to an unsaved .blend: none yet
    blend = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    assert preferences.cache_folder(create=False) == str(tmp_path / "relative")
    prefs.cache_folder = ""
    assert preferences.cache_folder(create=False) == str(tmp_path / preferences.CACHE_BESIDE_BLEND)
    prefs.cache_folder = str(preferences.ADDON_FOLDER / "cache")
    with pytest.raises(ExportError, match="inside the add-on's folder"):
        preferences.cache_folder(create=False)
    assert not (preferences.ADDON_FOLDER / "cache").exists()
    # as an extension: the extension's user folder (bpy.utils.extension_path_user), not created here
    prefs.cache_folder = ""
    monkeypatch.setattr(preferences, "ROOT_PACKAGE", "bl_ext.user_default.hoi_animator")
    folder = preferences.cache_folder(create=False)
    assert folder.endswith(os.path.join(".user", "user_default", "hoi_animator", "cache"))
    assert not preferences.is_inside_addon(folder)


def test_train_object_model_of_an_unsaved_blend_goes_to_the_cache_folder(prefs, tmp_path):
    from hoi_animator.operators.train_object import HOI_OT_train_object

    bpy.ops.mesh.primitive_cube_add(size=0.1)
    cube = bpy.context.active_object
    op = type("Op", (), {"model_path": ""})()
    prefs.cache_folder = str(tmp_path / "cache")
    path, make = HOI_OT_train_object._resolve_model_path(op, cube)
    assert path == str(tmp_path / "cache" / "models" / "Cube.hoimodel") and make == str(tmp_path / "cache" / "models")
    assert not (tmp_path / "cache").exists()                   # nothing is created before training ends


def test_default_output_locations_are_never_inside_the_addon_folder(prefs, tmp_path, monkeypatch):
    """Train Object's model and Build Prior's prior default beside the saved .blend; a .blend saved
    inside the add-on's folder (simulated: the add-on's folder taken to be the .blend's) or a model
    path chosen there is refused instead of writing into the folder Blender replaces on updates."""
    from hoi_animator.core.errors import ExportError
    from hoi_animator.hoi_addon import grasping, preferences
    from hoi_animator.operators.train_object import HOI_OT_train_object

    bpy.ops.mesh.primitive_cube_add(size=0.1)
    cube = bpy.context.active_object
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    op = type("Op", (), {"model_path": ""})()
    model, _ = HOI_OT_train_object._resolve_model_path(op, cube)
    prior, _ = grasping.prior_output_path(cube)
    assert model == str(tmp_path / "models" / "Cube.hoimodel")
    assert os.path.dirname(prior) == str(tmp_path / grasping.PRIORS_FOLDER)
    for path in (model, prior, preferences.cache_folder(create=False)):
        assert not preferences.is_inside_addon(path), path
    inside = type("Op", (), {"model_path": str(preferences.ADDON_FOLDER / "cube.hoimodel")})()
    with pytest.raises(ExportError, match="inside the add-on's folder"):
        HOI_OT_train_object._resolve_model_path(inside, cube)
    monkeypatch.setattr(preferences, "ADDON_FOLDER", tmp_path)
    with pytest.raises(ExportError, match="inside the add-on's folder"):
        HOI_OT_train_object._resolve_model_path(op, cube)
    assert not (tmp_path / "models").exists()
