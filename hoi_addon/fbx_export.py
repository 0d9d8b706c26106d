"""FBX export of a HOI hand for game engines, usable headless.

:func:`export_hand_fbx` writes one HOI hand (its armature and the meshes it
skins) with the rig's Action baked on every frame, under a bone naming
preset of :mod:`core.naming` (RIGIFY, MIXAMO, UNREAL). The exporter options
are pinned in :data:`FBX_OPTIONS` so that every file the add-on writes looks
the same to Unity, Unreal and Blender's own importer; see the comments there.

The user's scene is left exactly as it was: bones are renamed for the export
only (vertex groups and F-Curves follow the rename, as Blender does for any
bone rename) and renamed back in a ``finally`` block, and the frame range,
current frame, selection, active object and mode are restored. The file is
written to a temporary file beside the target and renamed over it only on
success, so a failed export never leaves a partial file nor clobbers an
existing one.
"""

from __future__ import annotations

import os
import tempfile

import bpy

from ..core.errors import ExportError, HoiError, InvalidInputError, SceneError
from ..core.naming import PRESETS, bone_names
from . import rig as rig_module

#: Options passed to Blender's FBX exporter (``bpy.ops.export_scene.fbx``).
FBX_OPTIONS = {
    # what is written: the rig and its skinned meshes only (the selection is
    # set to them for the export and restored afterwards)
    "use_selection": True,
    "use_visible": False,
    "use_active_collection": False,
    "collection": "",
    "batch_mode": "OFF",
    # space: Blender metres, written as FBX with UnitScaleFactor 100 (1 unit =
    # 1 m) and object scales left at 1, instead of an armature scaled by 100
    # ("FBX_SCALE_NONE"), which engines show as a 100x or 0.01x rig
    "global_scale": 1.0,
    "apply_unit_scale": True,
    "apply_scale_options": "FBX_SCALE_UNITS",
    # the FBX default frame: -Z forward, Y up (Unity and Unreal convert from it)
    "axis_forward": "-Z",
    "axis_up": "Y",
    "use_space_transform": True,
    "bake_space_transform": False,  # "known to be broken with armatures/animations"
    # mesh: modifiers except the Armature one applied, face smoothing written
    # (engines warn without smoothing information), no custom properties
    "use_mesh_modifiers": True,
    "mesh_smooth_type": "FACE",
    "use_tspace": False,
    "use_triangles": False,
    "use_custom_props": False,
    "path_mode": "AUTO",
    "embed_textures": False,
    # skeleton: no "_end" leaf bones, deform bones only, bones keep Blender's
    # axes (+Y along the bone), so the file's joint frames are the rig's
    "add_leaf_bones": False,
    "use_armature_deform_only": True,
    "primary_bone_axis": "Y",
    "secondary_bone_axis": "X",
    "armature_nodetype": "NULL",
    # animation: one take baked from the scene frame range (set to the
    # action's), a key on every frame and every bone, no simplification
    "bake_anim": True,
    "bake_anim_use_all_bones": True,
    "bake_anim_use_nla_strips": False,
    "bake_anim_use_all_actions": False,
    "bake_anim_force_startend_keying": True,
    "bake_anim_step": 1.0,
    "bake_anim_simplify_factor": 0.0,
    "check_existing": False,
}


# -- choosing what to export --------------------------------------------------------------------------------------

def _hands_in(scene) -> list:
    return list(rig_module.find_hands(scene))


def _hand_of(obj):
    """The HOI hand ``obj`` is, or skins (a mesh with an Armature modifier on a hand), or None."""
    if obj is None:
        return None
    if rig_module.is_hoi_hand(obj):
        return obj
    if obj.type == "MESH":
        for modifier in obj.modifiers:
            if modifier.type == "ARMATURE" and modifier.object is not None \
                    and rig_module.is_hoi_hand(modifier.object):
                return modifier.object
    return None


def pick_rig(context, rig=None):
    """The HOI hand to export.

    ``rig`` if given; else the active object if it is selected and is a hand (or a
    mesh a hand skins); else the one selected hand; else the only hand in the
    scene. Raises SceneError when there is none, or several and none selected.
    """
    scene = context.scene
    if rig is not None:
        if not rig_module.is_hoi_hand(rig):
            raise SceneError(f"object '{rig.name}' is not a HOI hand: add one with Add > HOI Hand")
        if scene.objects.get(rig.name) is not rig:
            raise SceneError(f"HOI hand '{rig.name}' is not in the scene '{scene.name}'")
        return _check_in_view_layer(context, rig)
    active = context.view_layer.objects.active
    hand = _hand_of(active) if active is not None and active.select_get() else None
    if hand is not None and hand.name in scene.objects:
        return _check_in_view_layer(context, hand)
    selected = []
    for obj in scene.objects:
        hand = _hand_of(obj) if obj.select_get() else None
        if hand is not None and hand not in selected:
            selected.append(hand)
    if len(selected) == 1:
        return _check_in_view_layer(context, selected[0])
    if len(selected) > 1:
        names = ", ".join(f"'{h.name}'" for h in selected)
        raise SceneError(f"several HOI hands are selected ({names}): make the one to export active")
    hands = _hands_in(scene)
    if not hands:
        raise SceneError("no HOI hand in the scene: add one with Add > HOI Hand")
    if len(hands) > 1:
        names = ", ".join(f"'{h.name}'" for h in hands)
        raise SceneError(f"several HOI hands in the scene ({names}) and none selected: "
                         "select the one to export")
    return _check_in_view_layer(context, hands[0])


def _check_in_view_layer(context, rig):
    # the view layer syncs with collection exclusion lazily: sync it before asking
    context.view_layer.update()
    if context.view_layer.objects.get(rig.name) is not rig:
        raise SceneError(f"HOI hand '{rig.name}' is not in the view layer '{context.view_layer.name}' "
                         "(its collection is excluded): include it to export it")
    return rig


def skinned_meshes(scene, rig) -> list:
    """Mesh objects of ``scene`` deformed by ``rig`` through an Armature modifier."""
    return [obj for obj in scene.objects if obj.type == "MESH" and any(
        m.type == "ARMATURE" and m.object is rig for m in obj.modifiers)]


# -- the output path ----------------------------------------------------------------------------------------------

def _reserve_temporary(filepath: str) -> tuple[str, str]:
    """Check that ``filepath`` can be written and create the temporary file beside it.

    Returns (absolute target path, temporary path). Raises ExportError naming
    the path and what to do.
    """
    if not filepath or not str(filepath).strip():
        raise ExportError("no export path given: choose a file name ending in .fbx")
    if str(filepath).startswith("//") and not bpy.data.filepath:
        raise ExportError(f"cannot export to {filepath}: the path is relative to the .blend file, "
                          "which is not saved yet; save the file or choose an absolute path")
    path = os.path.abspath(bpy.path.abspath(str(filepath)))
    folder, name = os.path.split(path)
    if os.path.isdir(path):
        raise ExportError(f"cannot export to {path}: it is a folder; choose a file name ending in .fbx")
    if not name:
        raise ExportError(f"cannot export to {path}: no file name; choose a file name ending in .fbx")
    if not os.path.exists(folder):
        raise ExportError(f"cannot export to {path}: the folder {folder} does not exist; "
                          "create it or choose another folder")
    if not os.path.isdir(folder):
        raise ExportError(f"cannot export to {path}: {folder} is not a folder; choose another folder")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise ExportError(f"cannot export to {path}: the existing file is read-only; "
                          "make it writable or choose another name")
    try:
        handle, temporary = tempfile.mkstemp(prefix=f".{name}.", suffix=".part.fbx", dir=folder)
    except OSError as exc:
        raise ExportError(f"cannot export to {path}: cannot write in the folder {folder} "
                          f"({exc.strerror or exc}); choose a folder you can write to") from None
    os.close(handle)
    return path, temporary


def _final_mode(path: str) -> int:
    """Permissions for the new file: the replaced file's, else what the umask gives a new file."""
    try:
        return os.stat(path).st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def _remove_quietly(path: str) -> None:
    try:
        os.remove(path)
    except OSError:
        pass


def run_exporter(context, filepath: str, options: dict) -> None:
    """Run Blender's FBX exporter on the current selection (a seam for tests)."""
    result = bpy.ops.export_scene.fbx(filepath=filepath, **options)
    if "FINISHED" not in result:
        raise ExportError(f"Blender's FBX exporter did not finish writing {filepath} ({', '.join(result)})")


# -- the scene state an export touches ---------------------------------------------------------------------------

class _SceneState:
    """Selection, active object, mode and frames, saved and restored around an export."""

    def __init__(self, context):
        self.scene = context.scene
        self.view_layer = context.view_layer
        self.active = self.view_layer.objects.active
        self.mode = self.active.mode if self.active is not None else "OBJECT"
        self.selected = [obj for obj in self.view_layer.objects if obj.select_get()]
        self.frames = (self.scene.frame_start, self.scene.frame_end,
                       self.scene.frame_current, self.scene.frame_subframe)

    def restore(self):
        scene = self.scene
        if self.view_layer.objects.active is not None and self.view_layer.objects.active.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        for obj in self.view_layer.objects:
            obj.select_set(obj in self.selected)
        self.view_layer.objects.active = self.active
        if self.active is not None and self.mode != "OBJECT" and self.active.mode != self.mode:
            bpy.ops.object.mode_set(mode=self.mode)
        scene.frame_start, scene.frame_end = self.frames[0], self.frames[1]
        if (scene.frame_current, scene.frame_subframe) != (self.frames[2], self.frames[3]):
            scene.frame_set(self.frames[2], subframe=self.frames[3])


def _rename_bones(rig, mapping: dict) -> None:
    """Rename ``rig``'s bones by ``mapping`` (Blender renames vertex groups and F-Curves along)."""
    bones = rig.data.bones
    for old, new in mapping.items():
        bone = bones.get(old)
        if bone is None:  # restoring after a partial rename: this one was never renamed
            continue
        bone.name = new
        if bone.name != new:
            raise SceneError(f"HOI hand '{rig.name}': cannot rename bone '{old}' to '{new}'")


def _frame_range(scene, rig, frame_range) -> tuple[int, int]:
    if frame_range is None:
        action = rig.animation_data.action if rig.animation_data else None
        if action is None:
            return scene.frame_start, scene.frame_end
        start, end = action.frame_range
        return int(round(start)), int(round(end))
    try:
        start, end = (int(v) for v in frame_range)
    except (TypeError, ValueError):
        raise InvalidInputError(f"frame_range must be two whole frame numbers (start, end), "
                                f"not {frame_range!r}") from None
    if end < start:
        raise InvalidInputError(f"frame_range ends ({end}) before it starts ({start})")
    return start, end


# -- the export ---------------------------------------------------------------------------------------------------

def export_hand_fbx(context, filepath, rig=None, preset: str = "RIGIFY", frame_range=None,
                    include_mesh: bool = True) -> dict:
    """Write one HOI hand with its animation to an FBX file for game engines.

    context : bpy.context (headless is fine)
    filepath : target .fbx path (``//`` relative paths are resolved against the .blend)
    rig : the HOI hand's armature object; default the active or selected hand, else the
        only hand in the scene
    preset : bone names in the file, one of core.naming.PRESETS
    frame_range : (start, end) frames, inclusive; default the rig action's range (the
        scene's when the rig has no action)
    include_mesh : also write the meshes the rig skins

    Returns {"path", "rig", "objects", "preset", "bones" (16 names in segment
    order), "frames" (start, end), "frame_count"}. Raises SceneError (no or
    ambiguous hand, rig without its bones), InvalidInputError (preset, frame
    range) or ExportError (path not writable, exporter failure); the scene is
    unchanged and no file is left behind in every case.
    """
    if preset not in PRESETS:
        raise InvalidInputError(f"unknown bone naming preset {preset!r}; choose one of {', '.join(PRESETS)}")
    scene = context.scene
    rig = pick_rig(context, rig)
    side = rig_module.side_of(rig)
    source_names = bone_names("RIGIFY", side)
    target_names = bone_names(preset, side)
    missing = [n for n in source_names if n not in rig.data.bones]
    if missing:
        raise SceneError(f"HOI hand '{rig.name}' lacks the bones {', '.join(missing)}: "
                         "rebuild it with Add > HOI Hand")
    others = {b.name for b in rig.data.bones} - set(source_names)
    clashes = sorted(others & set(target_names))
    if clashes:
        raise SceneError(f"HOI hand '{rig.name}' has other bones named {', '.join(clashes)}, "
                         f"which the {preset} preset needs: rename them first")
    start, end = _frame_range(scene, rig, frame_range)
    meshes = skinned_meshes(scene, rig) if include_mesh else []
    path, temporary = _reserve_temporary(filepath)

    options = dict(FBX_OPTIONS)
    options["object_types"] = {"ARMATURE", "MESH"} if meshes else {"ARMATURE"}
    exported = [rig] + meshes
    state = _SceneState(context)
    mapping = {old: new for old, new in zip(source_names, target_names) if old != new}
    renamed = False
    succeeded = False
    try:
        if state.active is not None and state.active.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        for obj in context.view_layer.objects:
            obj.select_set(obj in exported)
        context.view_layer.objects.active = rig
        scene.frame_start, scene.frame_end = start, end
        renamed = True
        _rename_bones(rig, mapping)
        try:
            with context.temp_override(selected_objects=exported, active_object=rig, object=rig):
                run_exporter(context, temporary, options)
        except HoiError:
            raise
        except Exception as exc:  # the exporter's own failures (RuntimeError from bpy.ops, OSError, ...)
            raise ExportError(f"Blender's FBX exporter failed writing {path}: {exc}; "
                              "the existing file, if any, is unchanged") from exc
        if not os.path.exists(temporary) or os.path.getsize(temporary) == 0:
            raise ExportError(f"Blender's FBX exporter wrote nothing for {path}")
        try:
            os.chmod(temporary, _final_mode(path))  # mkstemp made it private (0600)
            os.replace(temporary, path)
        except OSError as exc:
            raise ExportError(f"cannot export to {path}: {exc.strerror or exc}; "
                              "choose another name or folder") from None
        succeeded = True
    finally:
        try:
            if renamed:
                _rename_bones(rig, {new: old for old, new in mapping.items()})
        finally:
            state.restore()
            if not succeeded:
                _remove_quietly(temporary)
    return {
        "path": path,
        "rig": rig.name,
        "objects": [obj.name for obj in exported],
        "preset": preset,
        "bones": list(target_names),
        "frames": (start, end),
        "frame_count": end - start + 1,
    }
