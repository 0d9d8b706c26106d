"""One shot, headless: open a .blend, synthesize the hand, export FBX, render a contact sheet, save a copy.

:func:`animate_shot` is what ``hoi animate`` runs for every SCENE.blend (in a child process, see
``core/cli_animate.py``); scripts running Blender or the bpy module may call it directly:

    from hoi_animator.hoi_addon.shots import animate_shot
    result = animate_shot("shot.blend", export="out/shot.fbx", render_dir="out", engine="workbench")

Steps, each announced by one progress line: open the .blend (``bpy.ops.wm.open_mainfile``); switch
to Object Mode if it was saved in another mode; run Synthesize Hand (``bpy.ops.hoi.synthesize_hand``,
synchronous in the background; its progress lines come through) on the pairing of
``hoi_addon.scene_input.find_pairing`` (shared/spec/scene.md), which writes a new Action
``HOI_<object>_<n>`` on the hand; export the hand to FBX (``hoi_addon.fbx_export.export_hand_fbx``,
bones named by ``preset`` or the scene's HOI setting, the action's frames baked); render a contact
sheet (``hoi_addon.contact_sheet.render_contact_sheet``); save the animated scene as a NEW .blend
(a copy: the open file stays the input; ``hoi_model`` paths relative to the input (``//``) are
rewritten relative to the new file so that it still finds its model).

The input .blend is never written: a ``save`` path naming it is refused before anything runs, and
its size and modification time are checked at the end. Paths are checked before the file is opened
(``core.cli_animate.check_shot``) and the render options before the synthesis, so bad input fails
fast. Errors the user can fix raise the project's HoiError subclasses with the .blend named (the
operator's own refusal or poll message comes through); a failed shot removes the outputs it wrote.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import sys
import tempfile
import time

import bpy

from ..core.cli_animate import check_shot, replace_folder
from ..core.errors import FileFormatError, HoiError, InvalidInputError, SceneError
from ..core.naming import PRESETS
from . import contact_sheet
from .fbx_export import export_hand_fbx
from .scene_input import PROP_MODEL, find_pairing

PREFIX = "hoi animate"
_OPERATOR_PREFIXES = ("Operator bpy.ops.hoi.synthesize_hand.poll() ", "Error: ")


class _Lines(io.TextIOBase):
    """A text stream that hands every complete line to ``sink`` (for the synthesis job's progress)."""

    def __init__(self, sink):
        self.sink, self.pending = sink, ""

    def write(self, text):
        self.pending += text
        while "\n" in self.pending:
            line, self.pending = self.pending.split("\n", 1)
            if line.strip():
                self.sink(line)
        return len(text)

    def flush(self):
        pass

    def close_pending(self):
        if self.pending.strip():
            self.sink(self.pending)
        self.pending = ""


def _operator_error(exc: RuntimeError):
    """bpy's RuntimeError of a refused or failed hoi.synthesize_hand -> SceneError, or the error itself
    when the operator crashed (a Python traceback inside)."""
    text = str(exc).strip()
    if "Traceback" in text:
        return exc
    for prefix in _OPERATOR_PREFIXES:
        if text.startswith(prefix):
            text = text[len(prefix):].strip()
    return SceneError(text)


def _stamp(path):
    info = os.stat(path)
    return info.st_size, info.st_mtime_ns


def _scene_preset(scene) -> str:
    settings = getattr(scene, "hoi", None)
    value = getattr(settings, "naming_preset", None) if settings is not None else None
    return value if value in PRESETS else "RIGIFY"


def _remap_model_paths(old_blend: str, new_blend: str) -> list:
    """Rewrite ``//`` relative ``hoi_model`` paths for ``new_blend``; returns [(object, old value)] to undo."""
    changed = []
    old_folder, new_folder = os.path.dirname(old_blend), os.path.dirname(new_blend)
    if os.path.normcase(os.path.realpath(old_folder)) == os.path.normcase(os.path.realpath(new_folder)):
        return changed
    for obj in bpy.data.objects:
        value = obj.get(PROP_MODEL)
        if isinstance(value, str) and value.startswith("//"):
            absolute = os.path.normpath(bpy.path.abspath(value, start=old_folder))
            try:
                relative = bpy.path.relpath(absolute, start=new_folder)
            except ValueError:  # another drive
                relative = absolute
            changed.append((obj, value))
            obj[PROP_MODEL] = relative
    return changed


def _remove_quietly(path):
    try:
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.remove(path)
    except OSError:
        pass


def measure_shot(scene, rig, obj, action=None):
    """core.shotmetrics of the hand's Action against the object as the scene animates it.

    The pose is read back from the Action (hoi_addon.actions.read_pose_action) over the Action's
    frame range, the object's pose, parts (its closed meshes) and contact empties from
    hoi_addon.scene_input.read_object_animation. Returns (ShotMetrics, first frame).
    Raises SceneError when the object has no closed mesh to measure against.
    """
    import numpy as np

    from ..core.shotmetrics import shot_metrics
    from .actions import read_pose_action
    from .rig import anatomy_of
    from .scene_input import read_object_animation

    action = action or (rig.animation_data.action if rig.animation_data is not None else None)
    if action is None:
        raise SceneError(f"hand {rig.name!r} has no action to measure")
    start, end = (int(round(v)) for v in action.frame_range)
    animation, _ = read_object_animation(scene, obj, start, end)
    if not animation.parts:
        raise SceneError(f"object {obj.name!r} has no closed mesh to measure the hand against")
    pose = read_pose_action(rig, action, frames=range(start, end + 1))
    world = np.array(rig.matrix_world, dtype=float) @ pose.palm
    palm_object = np.linalg.inv(animation.object_pose) @ world
    metrics = shot_metrics(anatomy_of(rig), palm_object, pose.angles, animation.parts, animation.contacts)
    return metrics, start


def animate_shot(blend_path, export=None, render_dir=None, save=None, frames=None, engine="cycles",
                 tile=contact_sheet.TILE, columns=contact_sheet.COLUMNS, preset=None, progress=None,
                 metrics_dir=None, keep_frames=False) -> dict:
    """Synthesize the hand of the shot ``blend_path`` and write the outputs asked for.

    blend_path : the input .blend (never written)
    export : an FBX path to write, or None; its folder must exist
    render_dir : an existing folder for ``<blend stem>_contact_sheet.png``, or None
    save : a NEW .blend path for the animated scene (not the input), or None
    frames : contact sheet tiles: None (8), a number, or a list of frames
    engine, tile, columns : of the contact sheet ("cycles" or "workbench", (width, height) px, tiles a row)
    preset : FBX bone names (core.naming.PRESETS); None: the scene's HOI setting (RIGIFY by default)
    progress : a callable taking one line per step (default: print)
    metrics_dir : an existing folder for ``<blend stem>_metrics.json`` and ``_metrics.png``
        (core.shotmetrics: penetration, contact distance and joint steps per frame), or None
    keep_frames : with render_dir, also keep the contact sheet's rendered frames in the folder
        ``render_dir/<blend stem>_frames`` (``frame_NNNN.png``), rendered into a temporary folder
        beside it and renamed into place when complete (an earlier folder of that name is replaced)

    Returns {"blend", "scene", "hand", "object", "action", "frames" [start, end], "frame_count",
    "fbx", "bones", "png", "sheet_frames", "frames_dir", "saved", "metrics" (summary dict), "metrics_json",
    "metrics_png", "seconds" {"open", "synthesize", "export", "render", "save", "metrics", "total"}} (paths absolute, None where not asked). Raises HoiError subclasses
    (FileFormatError, SceneError, InvalidInputError, ExportError) naming the .blend or the path.

    It opens ``blend_path`` in the running Blender: the file open before is closed, unsaved.
    """
    started = time.monotonic()
    if progress is None:
        # the stream of the call, not sys.stdout at the time of a line: the synthesis's own progress
        # is read through a redirected stdout, which would hand each line back to this printer
        stream = sys.stdout

        def say(line):
            print(line, file=stream, flush=True)
    else:
        say = progress
    paths = check_shot(blend_path, export=export, render_dir=render_dir, save=save)
    blend = paths["blend"]
    if metrics_dir is not None and not os.path.isdir(metrics_dir):
        from ..core.errors import ExportError

        raise ExportError(f"{metrics_dir}: the metrics folder does not exist; create it or choose another folder")
    name = os.path.basename(blend)
    if preset is not None and preset not in PRESETS:
        raise InvalidInputError(f"unknown bone naming preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if paths["sheet"]:
        engine = contact_sheet._engine_id(engine)
        tile = contact_sheet._check_tile(tile)
        if isinstance(columns, bool) or not isinstance(columns, int) or columns < 1:
            raise InvalidInputError(f"the contact sheet needs a whole number of columns >= 1, not {columns!r}")
    stamp = _stamp(blend)
    seconds = dict.fromkeys(("open", "synthesize", "export", "render", "save", "metrics"), 0.0)
    written = []
    result = {"blend": blend, "fbx": None, "bones": None, "png": None, "sheet_frames": None, "frames_dir": None,
              "saved": None,
              "metrics": None, "metrics_json": None, "metrics_png": None}
    try:
        t = time.monotonic()
        say(f"{PREFIX}: open {blend}")
        try:
            bpy.ops.wm.open_mainfile(filepath=blend, load_ui=False)
        except RuntimeError as exc:
            message = str(exc).strip().removeprefix("Error: ").strip()
            raise FileFormatError(f"{blend}: Blender cannot open it as a .blend file ({message})") from None
        context = bpy.context
        scene = context.scene
        if context.mode not in {"OBJECT", "POSE"} and context.view_layer.objects.active is not None:
            bpy.ops.object.mode_set(mode="OBJECT")
        seconds["open"] = time.monotonic() - t

        t = time.monotonic()
        say(f"{PREFIX}: synthesize the hand of scene {scene.name!r}, frames {scene.frame_start}-{scene.frame_end}")
        lines = _Lines(say)
        try:
            with contextlib.redirect_stdout(lines):
                state = bpy.ops.hoi.synthesize_hand(write_metrics=False)   # its own --metrics, never beside the input
        except RuntimeError as exc:
            raise _operator_error(exc) from None
        finally:
            lines.close_pending()
        if state != {"FINISHED"}:
            raise SceneError(f"Synthesize Hand did not finish ({', '.join(sorted(state))})")
        rig, obj = find_pairing(scene, getattr(context, "active_object", None))
        action = rig.animation_data.action if rig.animation_data is not None else None
        if action is None:
            raise SceneError(f"hand {rig.name!r} has no action after Synthesize Hand")
        start, end = (int(v) for v in action.frame_range)
        result.update(scene=scene.name, hand=rig.name, object=obj.name, action=action.name,
                      frames=[start, end], frame_count=end - start + 1)
        seconds["synthesize"] = time.monotonic() - t

        if paths["export"]:
            t = time.monotonic()
            chosen = preset or _scene_preset(scene)
            say(f"{PREFIX}: export {rig.name!r} ({chosen} bone names) to {paths['export']}")
            with contextlib.redirect_stdout(io.StringIO()):  # the exporter's own chatter
                summary = export_hand_fbx(context, paths["export"], rig=rig, preset=chosen)
            written.append(summary["path"])
            result.update(fbx=summary["path"], bones=summary["bones"])
            seconds["export"] = time.monotonic() - t

        if paths["sheet"]:
            t = time.monotonic()
            label = {v: k for k, v in contact_sheet.ENGINES.items()}.get(engine, engine)
            say(f"{PREFIX}: contact sheet ({label}) to {paths['sheet']}")
            staged = tempfile.mkdtemp(prefix=f".{os.path.splitext(name)[0]}_frames.", suffix=".tmp",
                                      dir=paths["render_dir"]) if keep_frames else None
            try:
                sheet = contact_sheet.render_contact_sheet(scene, paths["sheet"], frames=frames, tile=tile,
                                                           engine=engine, columns=columns, progress=say,
                                                           frames_dir=staged)
                written.append(sheet["path"])
                if staged:
                    folder = os.path.join(paths["render_dir"], f"{os.path.splitext(name)[0]}_frames")
                    replace_folder(staged, folder)
                    staged = None
                    written.append(folder)
                    result["frames_dir"] = folder
            finally:
                if staged:
                    shutil.rmtree(staged, ignore_errors=True)
            result.update(png=sheet["path"], sheet_frames=sheet["frames"])
            seconds["render"] = time.monotonic() - t

        if metrics_dir is not None:
            from ..core.shotmetrics import plot_shot_metrics, write_shot_metrics

            t = time.monotonic()
            stem = os.path.splitext(name)[0]
            json_path = os.path.abspath(os.path.join(metrics_dir, f"{stem}_metrics.json"))
            png_path = os.path.abspath(os.path.join(metrics_dir, f"{stem}_metrics.png"))
            say(f"{PREFIX}: metrics of every frame to {json_path}")
            metrics, first = measure_shot(scene, rig, obj, action)
            write_shot_metrics(json_path, metrics, shot=name)
            written.append(json_path)
            plot_shot_metrics(metrics, png_path, title=f"{name}: {action.name}", first_frame=first)
            written.append(png_path)
            summary = metrics.summary()
            result.update(metrics=summary, metrics_json=json_path, metrics_png=png_path)
            say(f"{PREFIX}: max penetration {summary['max_penetration_mm']:.2f} mm ({summary['frames_over_2mm']} "
                f"frames over 2 mm), max contact distance {summary['max_contact_mm']:.2f} mm, max joint step "
                f"{summary['max_joint_step_deg']:.1f} deg")
            seconds["metrics"] = time.monotonic() - t

        if paths["save"]:
            t = time.monotonic()
            say(f"{PREFIX}: save the animated scene to {paths['save']}")
            changed = _remap_model_paths(blend, paths["save"])
            try:
                bpy.ops.wm.save_as_mainfile(filepath=paths["save"], copy=True)
                written.append(paths["save"])
            except RuntimeError as exc:
                from ..core.errors import ExportError

                raise ExportError(f"{paths['save']}: cannot be saved ({str(exc).strip()})") from None
            finally:
                for owner, value in changed:
                    owner[PROP_MODEL] = value
            result["saved"] = paths["save"]
            seconds["save"] = time.monotonic() - t
    except HoiError as exc:
        for path in written:
            _remove_quietly(path)
        message = str(exc)
        if blend not in message and name not in message:
            raise type(exc)(f"{name}: {message}") from None
        raise
    except BaseException:
        for path in written:
            _remove_quietly(path)
        raise
    if _stamp(blend) != stamp:  # never expected: nothing here writes the input
        raise RuntimeError(f"{blend} changed while it was animated")
    seconds["total"] = time.monotonic() - started
    result["seconds"] = seconds
    say(f"{PREFIX}: {name} done in {seconds['total']:.1f} s")
    return result


__all__ = ["animate_shot", "measure_shot"]
