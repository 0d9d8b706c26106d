"""Add-on preferences of HOI Animator (Edit > Preferences > Add-ons > HOI Animator).

- **Quality** (DRAFT / FINAL): the defaults of the costly settings an operator takes when the
  user did not set them (:data:`QUALITY_PRESETS`; docs/workflow.md lists the values). FINAL is
  the tracker's own settings (hand tracking: 15 levels of sampling and inference, the thesis's
  4.3.4 had 10);
  DRAFT tracks about three times as fast (measured in docs/workflow.md) for a first look.
- **Threads** (0 = automatic): applied when a job starts (:func:`apply_threads`) to the OpenBLAS
  libraries loaded in Blender's process (numpy's and scipy's; ``core.threads``: their own
  ``*_set_num_threads`` calls, as threadpoolctl does, which Blender does not ship) and, through
  OMP_NUM_THREADS / OPENBLAS_NUM_THREADS / MKL_NUM_THREADS, to the child processes the add-on
  starts. open3d's ray casting (the tracker's renderer) is not limited by it.
- **Cache folder**: where files the add-on can make again go (:func:`cache_folder`); empty:
  the extension's user folder (``bpy.utils.extension_path_user``) when the add-on runs as an
  extension, else ``hoi_cache`` beside the saved .blend. Never the add-on's own folder, which
  Blender replaces on every update (:func:`refuse_addon_folder`).

Without the preferences (the add-on not enabled under its package name, e.g. registered by a
script) every function here falls back to FINAL, automatic threads and no chosen cache folder.
"""

from __future__ import annotations

import os
from pathlib import Path

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty

from ..core.errors import ExportError
from ..core.threads import set_blas_threads

#: the extension's root package: ``bl_ext.<repo>.hoi_animator`` inside Blender,
#: ``hoi_animator`` in the tests (this module lives in ``<root>.hoi_addon``)
ROOT_PACKAGE = __package__.rpartition(".")[0]
#: the add-on's own folder (the repository, or the installed extension's folder)
ADDON_FOLDER = Path(__file__).resolve().parents[1]

#: preset -> setting -> value. FINAL equals the settings' own defaults (core.handtracking's
#: HandTrackSettings, core.objectstates' StateSettings; a test checks it).
#: track_samples, track_levels : Track Hand's pose samples per segment and level, and levels per
#:     frame (thesis 4.3.4: 10 levels; the tracker's default 15); time per frame grows with their product
#: train_scan_points, train_icp_iterations : Train Object's query points per depth scan and ICP
#:     iterations per scan pair in the object-state distance matrix (thesis 6.2.2, equation 6.1)
QUALITY_PRESETS = {
    "DRAFT": {"track_samples": 32, "track_levels": 5, "train_scan_points": 100, "train_icp_iterations": 5},
    "FINAL": {"track_samples": 64, "track_levels": 15, "train_scan_points": 200, "train_icp_iterations": 10},
}
DEFAULT_QUALITY = "FINAL"
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
CACHE_BESIDE_BLEND = "hoi_cache"


def _threads_changed(self, context):
    apply_threads(int(self.threads))


class HOI_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ROOT_PACKAGE

    export_folder: StringProperty(
        name="Export Folder",
        description="Default folder for FBX exports; empty means beside the .blend file",
        subtype='DIR_PATH',
        default="",
    )
    quality: EnumProperty(
        name="Quality",
        description="Defaults of the costly settings (tracking samples and levels, training scan "
                    "points and ICP iterations) where an operator's own value is not set",
        items=(('DRAFT', "Draft", "32 samples and 5 levels per tracked frame, 100 scan points and 5 ICP "
                                  "iterations in training: tracking about three times as fast, for a first look"),
               ('FINAL', "Final", "The tracker's own settings: 64 samples and 15 levels per tracked frame, "
                                  "200 scan points and 10 ICP iterations in training")),
        default=DEFAULT_QUALITY,
    )
    threads: IntProperty(
        name="Threads", default=0, min=0, soft_max=64, update=_threads_changed,
        description="Threads of the linear algebra (numpy/scipy OpenBLAS) in Blender and in the "
                    "processes the add-on starts; 0: automatic (every core)",
    )
    cache_folder: StringProperty(
        name="Cache Folder", subtype='DIR_PATH', default="",
        description="Where the add-on keeps files it can make again (and a trained model of an "
                    "unsaved .blend); empty: the extension's user folder, or hoi_cache beside the .blend",
    )

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "quality")
        layout.prop(self, "threads")
        layout.prop(self, "cache_folder")
        layout.prop(self, "export_folder")


def get_preferences(context=None):
    """The add-on's preferences, or None when the add-on is not enabled under its package name."""
    # stand-in contexts (tests, the runner's) may lack .preferences: Blender's own then
    preferences = getattr(context, "preferences", None) or bpy.context.preferences
    addon = preferences.addons.get(ROOT_PACKAGE)
    return addon.preferences if addon is not None else None


# -- quality -------------------------------------------------------------------------------------

def quality(context=None) -> str:
    """The quality preset's name ('DRAFT' or 'FINAL'; FINAL without preferences)."""
    prefs = get_preferences(context)
    return prefs.quality if prefs is not None else DEFAULT_QUALITY


def preset_value(key: str, context=None):
    """The current quality preset's value of ``key`` (a key of QUALITY_PRESETS' entries)."""
    return QUALITY_PRESETS[quality(context)][key]


def fill_from_preset(operator, settings: dict, context=None) -> dict:
    """Give the operator's properties that the user did not set the quality preset's values.

    settings : {operator property name: QUALITY_PRESETS key}. A property set explicitly (typed
    in the dialog or redo panel, or passed to the operator call) keeps its value. Returns
    {property: value now}.
    """
    values = {}
    # a plain object standing in for the operator (tests) has no RNA properties: all count as set
    is_set = getattr(getattr(operator, "properties", None), "is_property_set", lambda prop: True)
    for prop, key in settings.items():
        if not is_set(prop):
            setattr(operator, prop, preset_value(key, context))
        values[prop] = getattr(operator, prop)
    return values


# -- threads -------------------------------------------------------------------------------------

_ORIGINAL_ENV: dict = {}


def apply_threads(count: int) -> dict:
    """Use ``count`` threads (0: automatic, every core) for the linear algebra.

    In this process: every loaded OpenBLAS library (numpy's, scipy's) through its own set call.
    For child processes: OMP_NUM_THREADS, OPENBLAS_NUM_THREADS, MKL_NUM_THREADS (0 restores the
    values they had before the first call). Returns {"blas": {library path: threads it now
    reports}, "env": {variable: value or None}}.
    """
    count = int(count)
    if count < 0:
        raise ValueError(f"threads must be 0 (automatic) or more, not {count}")
    for name in THREAD_VARIABLES:
        _ORIGINAL_ENV.setdefault(name, os.environ.get(name))
        if count > 0:
            os.environ[name] = str(count)
        elif _ORIGINAL_ENV[name] is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = _ORIGINAL_ENV[name]
    # automatic: what the user's own OPENBLAS_NUM_THREADS said before, else every core
    original = _ORIGINAL_ENV.get("OPENBLAS_NUM_THREADS")
    wanted = count if count > 0 else (int(original) if original and original.isdigit() and int(original) > 0
                                      else os.cpu_count() or 1)
    blas = set_blas_threads(int(wanted))
    return {"blas": blas, "env": {name: os.environ.get(name) for name in THREAD_VARIABLES}}


def apply_thread_preference(context=None) -> dict:
    """Apply the Threads preference (automatic without preferences); called when a job starts."""
    prefs = get_preferences(context)
    return apply_threads(int(prefs.threads) if prefs is not None else 0)


# -- folders -------------------------------------------------------------------------------------

def is_inside_addon(path) -> bool:
    """Whether ``path`` lies in the add-on's own folder (which Blender replaces on every update)."""
    try:
        target = Path(os.path.abspath(path)).resolve()
    except (OSError, RuntimeError):
        return False
    return target == ADDON_FOLDER or ADDON_FOLDER in target.parents


def refuse_addon_folder(path, what: str = "the file") -> str:
    """``path`` unchanged, or ExportError when it lies inside the add-on's folder."""
    if is_inside_addon(path):
        raise ExportError(f"{path}: is inside the add-on's folder {ADDON_FOLDER}, which Blender replaces on "
                          f"every update; choose another place for {what} (beside the .blend, or set a "
                          f"Cache Folder in Edit > Preferences > Add-ons > HOI Animator)")
    return str(path)


def runs_as_extension() -> bool:
    """Whether the add-on was loaded by Blender's extension system (``bl_ext.<repo>.<id>``)."""
    return ROOT_PACKAGE.startswith("bl_ext.")


def cache_folder(context=None, create: bool = True) -> str | None:
    """The folder for the add-on's cache (absolute), or None when there is none yet.

    The preference when set (``//`` relative to the saved .blend); else the extension's user
    folder ``extension_path_user(<package>, path="cache")`` when running as an extension; else
    ``hoi_cache`` beside the saved .blend; None for an unsaved .blend outside an extension.
    ExportError when the folder lies inside the add-on's folder or cannot be created.
    """
    prefs = get_preferences(context)
    chosen = prefs.cache_folder.strip() if prefs is not None else ""
    if chosen:
        if chosen.startswith("//") and not bpy.data.filepath:
            return None
        folder = os.path.abspath(bpy.path.abspath(chosen))
    elif runs_as_extension():
        folder = bpy.utils.extension_path_user(ROOT_PACKAGE, path="cache", create=create) or None
        if folder is None:
            raise ExportError("the extension's user folder for the cache cannot be created; set a Cache "
                              "Folder in Edit > Preferences > Add-ons > HOI Animator")
    elif bpy.data.filepath:
        folder = os.path.join(os.path.dirname(os.path.abspath(bpy.data.filepath)), CACHE_BESIDE_BLEND)
    else:
        return None
    refuse_addon_folder(folder, "the cache")
    if create and not os.path.isdir(folder):
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as exc:
            raise ExportError(f"{folder}: the cache folder cannot be created ({exc.strerror or exc}); choose "
                              "another in Edit > Preferences > Add-ons > HOI Animator") from None
    return folder


register, unregister = bpy.utils.register_classes_factory((HOI_AddonPreferences,))
