"""hoi.train_object: a model of the active object trained from a tracked recording, set as its hoi_model.

The demonstration is the committed camera sample (/hand/segments, /object/pose, /object/articulation,
object.ply); the model goes to tmp_path or beside a .blend saved in tmp_path.
"""

import os
import types
from pathlib import Path

import bpy
import pytest

pytestmark = pytest.mark.blender

CAMERA = Path(__file__).resolve().parents[2] / "sample_scenes" / "recordings" / "camera.mcap"


def fingerprint():
    data = bpy.data
    return {kind: sorted(b.name for b in getattr(data, kind)) for kind in ("objects", "actions", "meshes")} | {
        "props": {o.name: sorted((k, str(o[k])) for k in o.keys()) for o in data.objects}}


def _empty(name="Camera Body"):
    empty = bpy.data.objects.new(name, None)
    bpy.context.scene.collection.objects.link(empty)
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    empty.select_set(True)
    bpy.context.view_layer.objects.active = empty
    return empty


@pytest.fixture(scope="module")
def object_only_recording(tmp_path_factory, addon):
    """Five frames of the camera sample with /object/pose only (no /hand/segments)."""
    from hoi_animator.core.recording import open_recording, write_derived
    from hoi_animator.hoi_addon.runner import run_job

    path = tmp_path_factory.mktemp("train") / "object_only.mcap"
    with open_recording(CAMERA) as rec:
        mesh = rec.object_mesh()
        poses = [f.object_pose for f, _ in zip(rec.iter_frames(), range(5))]
    run_job(write_derived(CAMERA, path, lambda i: {"object_pose": poses[i]}, 5, keep_color=False, mesh=mesh))
    return path


def test_train_onto_an_empty(fresh_file, tmp_path):
    from hoi_animator.core.animation import TrainedObject

    empty = _empty()
    model = tmp_path / "camera.hoimodel"
    assert bpy.ops.hoi.train_object.poll()
    assert bpy.ops.hoi.train_object(filepath=str(CAMERA), model_path=str(model)) == {'FINISHED'}
    assert model.is_file()
    loaded = TrainedObject.load(model)
    assert loaded.name == "Camera Body"
    assert [s.name for s in loaded.states] == ["lens=0.000", "lens=0.020"]
    assert len(loaded.transitions) == 2
    assert empty["hoi_model"] == str(model)  # unsaved .blend: absolute


def test_undo_restores_the_property(fresh_file, tmp_path):
    """The operator's only scene change is hoi_model; undoing it removes the property again."""
    from hoi_animator.operators.train_object import HOI_OT_train_object

    assert {'REGISTER', 'UNDO'} <= HOI_OT_train_object.bl_options
    _empty()
    bpy.ops.ed.undo_push(message="the empty")
    model = tmp_path / "camera.hoimodel"
    assert bpy.ops.hoi.train_object(filepath=str(CAMERA), model_path=str(model)) == {'FINISHED'}
    assert "hoi_model" in bpy.data.objects["Camera Body"].keys()
    bpy.ops.ed.undo_push(message="Train Object")  # what the UI pushes after an UNDO operator finishes
    assert bpy.ops.ed.undo() == {'FINISHED'}
    assert "hoi_model" not in bpy.data.objects["Camera Body"].keys()
    assert model.is_file()                          # the model file stays (files are not undone)


def test_default_model_path_beside_the_blend(fresh_file, tmp_path):
    from hoi_animator.core.animation import TrainedObject

    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    empty = _empty("Lens/Cam")
    other = tmp_path / "elsewhere"
    other.mkdir()
    mesh = other / "camera.ply"
    from hoi_animator.core.recording import open_recording, ply_bytes

    with open_recording(CAMERA) as rec:
        vertices, faces = rec.object_mesh()
    mesh.write_bytes(ply_bytes(vertices, faces))
    assert bpy.ops.hoi.train_object(filepath=str(CAMERA), mesh_path=str(mesh)) == {'FINISHED'}
    path = tmp_path / "models" / "Lens_Cam.hoimodel"
    assert empty["hoi_model"] == "//models/Lens_Cam.hoimodel"
    assert TrainedObject.load(path).name == "Lens/Cam"
    assert os.path.samefile(bpy.path.abspath(empty["hoi_model"]), path)


def _refused(match, **kw):
    before = fingerprint()
    with pytest.raises(RuntimeError, match=match):  # bpy raises the ERROR report of a {'CANCELLED'}
        bpy.ops.hoi.train_object(**kw)
    assert fingerprint() == before


def test_refusals_leave_the_scene_unchanged(fresh_file, tmp_path, object_only_recording):
    empty = _empty()
    model = tmp_path / "m.hoimodel"
    _refused(r"no /hand/segments; track the hand first", filepath=str(object_only_recording), model_path=str(model))
    _refused(r"nowhere\.mcap: no such file", filepath=str(tmp_path / "nowhere.mcap"), model_path=str(model))
    _refused(r"missing\.ply: no such file", filepath=str(CAMERA), mesh_path=str(tmp_path / "missing.ply"),
             model_path=str(model))
    _refused(r"not saved: save it .* or give a model path", filepath=str(CAMERA))
    _refused(r"folder .*no_folder does not exist", filepath=str(CAMERA), model_path=str(tmp_path / "no_folder" / "m"))
    assert not model.exists()
    assert "hoi_model" not in empty.keys()


def test_poll_needs_an_object_that_is_not_a_hand(fresh_file):
    op = bpy.ops.hoi.train_object
    assert not op.poll()  # no active object
    assert bpy.ops.hoi.add_hand() == {'FINISHED'}
    assert bpy.context.view_layer.objects.active.get("hoi_hand") is not None
    assert not op.poll()  # a HOI hand
    before = fingerprint()
    with pytest.raises(RuntimeError, match="HOI hand"):
        op(filepath=str(CAMERA))
    assert fingerprint() == before
    _empty()
    assert op.poll()


def test_the_sidebar_has_a_train_object_button_above_synthesize(fresh_file):
    from tests.blender.ui_stubs import draw_panels

    operators = [(op.idname, op.text) for op in draw_panels(fresh_file).operators]
    train = operators.index(("hoi.train_object", "Train Object"))
    assert operators.index(("hoi.synthesize_hand", "Synthesize Hand")) == train + 1


def test_modal_escape_changes_nothing(fresh_file, tmp_path):
    from hoi_animator.hoi_addon.runner import ModalJobMixin
    from hoi_animator.operators.train_object import HOI_OT_train_object as Op
    from tests.blender.ui_stubs import Context

    class Modal(ModalJobMixin):
        job_name = Op.job_name
        make_job, finish, cleanup, _resolve_model_path = Op.make_job, Op.finish, Op.cleanup, Op._resolve_model_path

        def __init__(self, model_path):
            self.reports, self.filepath, self.mesh_path, self.model_path = [], str(CAMERA), "", model_path

        def report(self, kind, text):
            self.reports.append((kind, text))

    empty = _empty()
    context = Context()
    model = tmp_path / "camera.hoimodel"
    op = Modal(str(model))
    before = fingerprint()
    assert op.start_job(context) == {'RUNNING_MODAL'}
    assert op.step(context, budget=0.0) == {'RUNNING_MODAL'}
    assert op.modal(context, types.SimpleNamespace(type='ESC', value='PRESS')) == {'CANCELLED'}
    assert fingerprint() == before and not model.exists()
    op = Modal(str(model))
    assert op.start_job(context) == {'RUNNING_MODAL'}
    state = {'RUNNING_MODAL'}
    for _ in range(100000):
        state = op.step(context, budget=0.05)
        if state != {'RUNNING_MODAL'}:
            break
    assert state == {'FINISHED'} and model.is_file()
    assert empty["hoi_model"] == str(model)
