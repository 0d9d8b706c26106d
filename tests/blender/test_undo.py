"""Undo for every scene-changing operator of the add-on (issue #7, Safety).

Each case prepares a fresh file with the smallest input its operator accepts, takes
``scene_fingerprint()`` (objects with names, types, parents, transforms, custom properties,
active Actions; names and counts of the data-blocks; every Action's key counts), runs the
operator, checks that the fingerprint changed (else the case would prove nothing), undoes it
the way the UI does (``ed.undo_push`` after the operator, then ``ed.undo``) and compares the
fingerprint with the one before. Export FBX changes nothing, so it is checked without undo.

An operator that is not registered (yet) is skipped with the reason, so the gap shows in the
test report rather than passing silently.
"""

import shutil
from pathlib import Path

import bpy
import numpy as np
import pytest
from tests.blender.scene_tools import camera_object, cup_capture, scene_fingerprint

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]
CAMERA = ROOT / "sample_scenes" / "recordings" / "camera.mcap"
CUP_MEDIUM = ROOT / "sample_scenes" / "meshes" / "cup_medium.ply"


def registered(op_id: str) -> bool:
    try:
        getattr(bpy.ops.hoi, op_id).get_rna_type()
    except (AttributeError, KeyError):
        return False
    return True


def operator_class(op_id: str):
    """The registered Python class of ``hoi.<op_id>``."""
    def subclasses(cls):
        for sub in cls.__subclasses__():
            yield sub
            yield from subclasses(sub)
    return next((c for c in subclasses(bpy.types.Operator) if getattr(c, "bl_idname", None) == f"hoi.{op_id}"
                 and getattr(c, "is_registered", False)), None)


# -- inputs shared by the cases (made once) ---------------------------------------------------------------
class Inputs:
    """Small files made on first use: a 3-frame cup capture, its prior, a camera model, a PNG, an FBX."""

    def __init__(self, folder: Path):
        self.folder = folder
        self._made = {}

    def _once(self, key, make):
        if key not in self._made:
            self._made[key] = make()
        return self._made[key]

    @property
    def capture(self):
        return self._once("capture", lambda: cup_capture(self.folder / "cup.mcap", start=84, stop=87))

    @property
    def prior(self):
        def make():
            from hoi_animator.core.prior import iter_build_prior
            from hoi_animator.hoi_addon.runner import run_job
            path = self.folder / "cup_prior.npz"
            run_job(iter_build_prior([str(self.capture)], frames=(0, 3))).save(path)
            return path
        return self._once("prior", make)

    @property
    def camera_model(self):
        def make():
            from hoi_animator.core.animation import demonstration_from_scenario, train_object
            from hoi_animator.core.scenarios import make_scenario
            path = self.folder / "camera.hoimodel"
            train_object([demonstration_from_scenario(make_scenario("camera"))]).save(path)
            return path
        return self._once("camera_model", make)

    @property
    def picture(self):
        def make():
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
            path = self.folder / "picture.png"
            plt.imsave(path, np.linspace(0.0, 1.0, 64).reshape(8, 8), cmap="viridis")
            return path
        return self._once("picture", make)

    @property
    def hand_fbx(self):
        def make():
            path = self.folder / "hand.fbx"
            bpy.ops.wm.read_homefile(use_empty=True)
            animated_hand()
            assert bpy.ops.hoi.export_fbx(filepath=str(path), preset='MIXAMO') == {'FINISHED'}
            return path
        return self._once("hand_fbx", make)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, addon):
    return Inputs(tmp_path_factory.mktemp("undo"))


def select(active, *others):
    view_layer = bpy.context.view_layer
    for obj in view_layer.objects:
        obj.select_set(False)
    for obj in (active, *others):
        if obj is not None:
            obj.select_set(True)
    view_layer.objects.active = active


def animated_hand(frames=3):
    """A HOI hand with a short Action (a curl), active and selected."""
    from hoi_animator.core.anatomy import default_anatomy
    from hoi_animator.core.kinematics import HandPose
    from hoi_animator.hoi_addon.actions import write_pose_action
    from hoi_animator.hoi_addon.rig import build_hand

    rig, _ = build_hand(bpy.context, default_anatomy("right"), location=(0.1, 0.2, 0.3))
    angles = np.zeros((frames, 15, 3))
    angles[..., 0] = np.radians(30.0) * np.linspace(0.0, 1.0, frames)[:, None]
    write_pose_action(rig, HandPose(np.tile(np.eye(4), (frames, 1, 1)), angles), frame_start=1)
    select(rig)
    return rig


def imported_cup(inputs, tmp_path):
    """The 3-frame cup capture imported from a private copy; returns its object."""
    path = tmp_path / "cup.mcap"
    shutil.copyfile(inputs.capture, path)
    assert bpy.ops.hoi.import_recording(filepath=str(path)) == {'FINISHED'}
    return bpy.data.objects["cup Object"]


# -- the cases: prepare the scene, return the operator's keyword arguments ----------------------------------
def case_add_hand(inputs, tmp_path):
    return {}


def case_import_recording(inputs, tmp_path):
    return dict(filepath=str(inputs.capture))


def case_import_scan(inputs, tmp_path):
    return dict(filepath=str(CUP_MEDIUM))


def case_track_hand(inputs, tmp_path):
    imported_cup(inputs, tmp_path)
    select(bpy.data.objects["HOI Hand.R"])
    return dict(samples=8, levels=1, end_frame=0, stride=2)


def case_train_object(inputs, tmp_path):
    body = camera_object()
    select(body)
    return dict(filepath=str(CAMERA), model_path=str(tmp_path / "camera.hoimodel"))


def case_synthesize_hand(inputs, tmp_path):
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 8
    assert bpy.ops.hoi.add_hand() == {'FINISHED'}
    body = camera_object()
    body["hoi_model"] = str(inputs.camera_model)
    for frame, x in ((1, 0.0), (8, 0.03)):
        body.location = (x, 0.0, 0.1)
        body.keyframe_insert("location", frame=frame)
    body["hoi_articulation_lens"] = 0.0
    body.keyframe_insert('["hoi_articulation_lens"]', frame=1)
    return dict(avoid_intersections=False)


def case_track_object(inputs, tmp_path):
    select(imported_cup(inputs, tmp_path))
    return dict(end_frame=1)


def case_build_prior(inputs, tmp_path):
    select(imported_cup(inputs, tmp_path))
    return dict(filepath=str(tmp_path / "prior.npz"), all_frames=True)


def case_synthesize_grasp(inputs, tmp_path):
    obj = imported_cup(inputs, tmp_path)
    obj["hoi_prior"] = str(inputs.prior)
    select(obj)
    return dict(samples=8, levels=1)


def case_show_prior(inputs, tmp_path):
    obj = imported_cup(inputs, tmp_path)
    obj["hoi_prior"] = str(inputs.prior)
    select(obj)
    return {}


def case_add_pair(inputs, tmp_path):
    cup = imported_cup(inputs, tmp_path)
    bpy.ops.mesh.primitive_cube_add(size=0.1, location=(0.3, 0.0, 0.0))
    select(bpy.context.view_layer.objects.active, cup)
    bpy.context.scene.cursor.location = (0.2, 0.0, 0.0)
    return {}


def case_import_fbx_animation(inputs, tmp_path):
    path = inputs.hand_fbx           # made in its own file, before this case's fresh one
    bpy.ops.wm.read_homefile(use_empty=True)
    return dict(filepath=str(path))


def case_retarget_to_rig(inputs, tmp_path):
    from sample_scenes._bootstrap import load_addon

    load_addon()
    from tests.blender import foreign_rigs

    hand = animated_hand()
    character = foreign_rigs.build_foreign_hand("MIXAMO", "right", name="Character")
    select(hand, character)
    return {}


def case_view_picture(inputs, tmp_path):
    return dict(filepath=str(inputs.picture))


CASES = {name[len("case_"):]: f for name, f in sorted(globals().items()) if name.startswith("case_")}


@pytest.mark.parametrize("op_id", sorted(CASES))
def test_undo_restores_the_scene(fresh_file, inputs, tmp_path, op_id):
    if not registered(op_id):
        pytest.skip(f"hoi.{op_id} is not registered: its module is not in operators/__init__.py")
    operator = getattr(bpy.ops.hoi, op_id)
    kwargs = CASES[op_id](inputs, tmp_path)
    assert {'REGISTER', 'UNDO'} <= operator_class(op_id).bl_options, f"hoi.{op_id} records no undo step"
    before = scene_fingerprint()
    bpy.ops.ed.undo_push(message=f"before {op_id}")
    assert operator(**kwargs) == {'FINISHED'}
    changed = scene_fingerprint()
    assert changed != before, f"hoi.{op_id} changed nothing the fingerprint sees; the case proves nothing"
    bpy.ops.ed.undo_push(message=op_id)  # what the UI pushes after an UNDO operator finishes
    assert bpy.ops.ed.undo() == {'FINISHED'}
    assert scene_fingerprint() == before


def test_every_registered_scene_changing_operator_has_a_case():
    """A new hoi.* operator with UNDO needs a case here (export_fbx writes a file only)."""
    ids = {name for name in dir(bpy.ops.hoi) if registered(name)}
    assert {"add_hand", "export_fbx"} <= ids
    undoable = {name for name in ids if 'UNDO' in getattr(operator_class(name), "bl_options", set())}
    assert undoable <= set(CASES), f"operators without an undo case: {sorted(undoable - set(CASES))}"


def test_export_fbx_changes_nothing(fresh_file, tmp_path):
    animated_hand()
    before = scene_fingerprint()
    assert bpy.ops.hoi.export_fbx(filepath=str(tmp_path / "hand.fbx")) == {'FINISHED'}
    assert (tmp_path / "hand.fbx").is_file()
    assert scene_fingerprint() == before
