"""Train Object (``hoi.train_object``): a trained model of the active object from one demonstration (thesis 6.2).

Thin: the demonstration is a tracked recording (.mcap with /hand/segments and
/object/pose, e.g. ``sample_scenes/recordings/camera.mcap``); the job is
``core.animation.iter_train_object`` named after the active object, with the
recording's object.ply or ``mesh_path`` (PLY/OBJ) as the mesh. The model is
written with ``TrainedObject.save`` (atomically) to ``model_path``, by default
``//models/<object name>.hoimodel`` beside the saved .blend (for an unsaved .blend
``models/`` in the cache folder of the add-on's preferences, when there is one; never the
add-on's own folder), and the object's
``hoi_model`` custom property (``shared/spec/scene.md``) is set to it, relative
(``//``) when it lies beside the .blend. That property is the only scene change,
so undo restores it (the model file stays on disk).

From the file browser the job runs modally (progress bar, Esc cancels and
changes nothing); in ``blender --background`` and from scripts it runs
synchronously. Errors are reported and change nothing.
"""

import os

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ImportHelper

from ..core.errors import ExportError, SceneError
from ..hoi_addon.grasping import file_name, make_folder, stored_path
from ..hoi_addon.preferences import apply_thread_preference, cache_folder, preset_value, refuse_addon_folder
from ..hoi_addon.recording_import import check_recording_path, read_mesh_file
from ..hoi_addon.rig import is_hoi_hand
from ..hoi_addon.runner import FileJobMixin
from ..hoi_addon.scene_input import PROP_MODEL
from ..hoi_addon.step_pictures import report_pictures, write_training_plots

TARGET_TYPES = {'MESH', 'EMPTY', 'ARMATURE'}
MODELS_FOLDER = "models"


class HOI_OT_train_object(FileJobMixin, bpy.types.Operator, ImportHelper):
    """Train the active object's model (states, transitions, hand priors) from a tracked recording (.mcap) and set its 'hoi_model'"""

    bl_idname = "hoi.train_object"
    bl_label = "Train Object"
    bl_options = {'REGISTER', 'UNDO'}

    job_name = "HOI train"
    filename_ext = ".mcap"
    filter_glob: StringProperty(default="*.mcap", options={'HIDDEN'})

    mesh_path: StringProperty(
        name="Object Mesh", subtype='FILE_PATH', default="",
        description="A PLY or OBJ mesh of the object (object frame, metres) instead of the "
                    "recording's object.ply attachment")
    model_path: StringProperty(
        name="Model", subtype='FILE_PATH', default="",
        description="Where to write the trained model (.hoimodel); default //models/<object name>.hoimodel "
                    "beside the saved .blend")

    _obj_name = None
    _model_path = None
    _make_folder = None
    _source = None

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            cls.poll_message_set("no scene")
            return False
        if context.mode != 'OBJECT':
            cls.poll_message_set("switch to Object Mode to train an object")
            return False
        obj = getattr(context, "active_object", None)
        if obj is None:
            cls.poll_message_set("no active object: select the object to train (a mesh, empty or armature)")
            return False
        if is_hoi_hand(obj):
            cls.poll_message_set("the active object is a HOI hand: select the object the hand handles")
            return False
        if obj.type not in TARGET_TYPES:
            cls.poll_message_set(f"the active object is a {obj.type.lower()}: select a mesh, empty or armature")
            return False
        return True

    def _resolve_model_path(self, obj):
        """(absolute model path, folder to create or None); SceneError when there is nowhere to write."""
        if not self.model_path:
            if bpy.data.filepath:
                path = os.path.abspath(bpy.path.abspath(f"//{MODELS_FOLDER}/{file_name(obj.name)}.hoimodel"))
            else:
                # an unsaved .blend: the cache folder (Preferences; the extension's user folder)
                cache = cache_folder(bpy.context, create=False)
                if cache is None:
                    raise SceneError("the .blend file is not saved: save it (the model goes beside it, in "
                                     f"//{MODELS_FOLDER}/) or give a model path (model_path), or set a "
                                     "Cache Folder in Edit > Preferences > Add-ons > HOI Animator")
                path = os.path.join(cache, MODELS_FOLDER, f"{file_name(obj.name)}.hoimodel")
            refuse_addon_folder(path, "the trained model")
            folder = os.path.dirname(path)
            return path, None if os.path.isdir(folder) else folder
        if self.model_path.startswith("//") and not bpy.data.filepath:
            raise SceneError(f"model path {self.model_path!r} is relative to the .blend, which is not saved: "
                             "save the .blend or give an absolute model path")
        path = os.path.abspath(bpy.path.abspath(self.model_path))
        if os.path.isdir(path):
            raise ExportError(f"{path}: is a folder; give a model file (.hoimodel)")
        folder = os.path.dirname(path)
        if not os.path.isdir(folder):
            raise ExportError(f"{path}: the folder {folder} does not exist; create it or choose another path")
        refuse_addon_folder(path, "the trained model")
        return path, None

    def make_job(self, context):
        from ..core.animation import iter_train_object
        from ..core.objectstates import StateSettings

        obj = getattr(context, "active_object", None)
        if obj is None or is_hoi_hand(obj) or obj.type not in TARGET_TYPES:
            raise SceneError("select the object to train (a mesh, empty or armature, not a HOI hand)")
        recording = check_recording_path(self.filepath)
        self._model_path, self._make_folder = self._resolve_model_path(obj)
        mesh = None
        if self.mesh_path:
            vertices, faces, _colors = read_mesh_file(self.mesh_path)
            mesh = (vertices, faces)
        self._obj_name = obj.name
        self._source = os.path.basename(recording)
        apply_thread_preference(context)
        # the quality preset's cost of the object-state distance matrix (thesis 6.2.2)
        states = StateSettings(max_points=preset_value("train_scan_points", context),
                               icp_iterations=preset_value("train_icp_iterations", context))
        return iter_train_object([recording], mesh=mesh, name=obj.name, state_settings=states)

    def finish(self, context, model):
        obj = bpy.data.objects.get(self._obj_name) if self._obj_name else None
        if obj is None:
            raise SceneError(f"object {self._obj_name!r} is gone; the trained model was not written")
        make_folder(self._make_folder)
        model.save(self._model_path)
        stored = stored_path(self._model_path)
        previous = obj.get(PROP_MODEL)
        obj[PROP_MODEL] = stored
        names = [s.name for s in model.states]
        transitions = [f"{names[t.before]} -> {names[t.after]}" for t in model.transitions]
        replaced = f" (was {previous!r})" if isinstance(previous, str) and previous and previous != stored else ""
        self.report({'INFO'}, f"Trained {obj.name!r} from {self._source}: {len(names)} state"
                              f"{'s' * (len(names) != 1)} ({', '.join(names)}), {len(transitions)} transition"
                              f"{'s' * (len(transitions) != 1)} ({', '.join(transitions) or 'none'}); "
                              f"model {stored!r} set as its {PROP_MODEL!r}{replaced}")
        report_pictures(self, "Training plots", write_training_plots, model, self._model_path)
        return {'FINISHED'}

    def cleanup(self, context):
        self._make_folder = None


register, unregister = bpy.utils.register_classes_factory((HOI_OT_train_object,))
