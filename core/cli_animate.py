"""``hoi animate``: synthesize the hand of saved shots headless, export FBX, render a contact sheet.

``hoi animate SCENE.blend... [--export OUT.fbx|DIR] [--render DIR] [--engine cycles|workbench]
[--frames N] [--tile WxH] [--columns N] [--render-frames] [--preset RIGIFY|MIXAMO|UNREAL]
[--metrics DIR] [--save OUT.blend|DIR] [--json] [-q] [-v]``

A .blend that follows ``shared/spec/scene.md`` (a HOI hand, an object with ``hoi_model``, its
keyed motion) synthesizes with no other input. For every SCENE.blend, in one child process:
open it, run Synthesize Hand (``hoi.synthesize_hand``, a new Action ``HOI_<object>_<n>``), write
the FBX (``hoi_addon.fbx_export.export_hand_fbx``) when ``--export`` is given, render
``DIR/<blend stem>_contact_sheet.png`` (``hoi_addon.contact_sheet``) when ``--render`` is given
(and keep its frames in ``DIR/<blend stem>_frames/`` with ``--render-frames``), and save the result to a NEW .blend when ``--save`` is given. The input .blend is never written:
``--save`` naming it is refused. With several scenes, ``--export`` and ``--save`` name existing
folders (``DIR/<blend stem>.fbx``, ``DIR/<blend stem>.blend``); with one, a folder works too.

Why a child process: ``core`` never imports bpy (tests/core/test_no_bpy.py), and one fresh
Blender per shot keeps shots independent. The child is ``sys.executable`` (the Python that has the
bpy module, ``make setup``) running the script :data:`CHILD_SCRIPT`, found beside this package in
the repository (``core/../hoi_addon/animate_child.py``). It loads the repository as the package
``hoi_animator``, registers the add-on and calls ``hoi_addon.shots.animate_shot``. Its arguments
are one JSON object on its command line (:func:`child_job`); it answers on its stdout with JSON
lines, one object each: ``{"progress": LINE}`` (one per step: opening, the synthesis job's
``(step, total, label)`` lines, export, every rendered frame, save), then ``{"result": {...}}``
(animate_shot's dict), or ``{"error": MESSAGE}`` (a HoiError: exit status 2) or ``{"crash":
TRACEBACK}`` (anything else: exit status 1). Blender's own output (the child's stdout and stderr
of C and Python code) goes to the child's stderr, which this process keeps in a temporary file
and shows after a crash, or lets through with ``-v``. Progress lines go to stdout, errors to
stderr as one line ``hoi animate: error: ...``; the exit status is 0 when every shot worked, 2
when some failed on bad input, 1 when some crashed. All checks of paths that need no Blender
(:func:`check_shot`) run in this process first, before any child starts, so that a bad path
costs no Blender start-up.

``hoi batch`` (core/cli_batch.py) runs the same child for every shot, several at a time: it shares
this module's options (:func:`add_shot_options`), checks and :func:`run_child`.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from .errors import ExportError, FileFormatError, HoiError, InvalidInputError

#: the child process's script, relative to the repository (see the module docstring)
CHILD_SCRIPT = Path(__file__).resolve().parent.parent / "hoi_addon" / "animate_child.py"
ENGINES = ("cycles", "workbench")
PRESETS = ("RIGIFY", "MIXAMO", "UNREAL")  # core.naming.PRESETS, listed here to keep --help light
SHEET_SUFFIX = "_contact_sheet.png"
FRAMES_SUFFIX = "_frames"  # the folder of --render-frames: <stem>_frames/frame_NNNN.png
LOG_TAIL_LINES = 40
OUTPUT_MARK = "\n--- Blender's output (last lines) ---\n"  # between a crash's traceback and Blender's output


class ShotError(HoiError):
    """A shot failed in its child process on bad input (the child's message)."""


# -- paths: checked without Blender ------------------------------------------------------------------------------
def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.normcase(os.path.realpath(a)) == os.path.normcase(os.path.realpath(b))


def _output(option: str, value, blend: Path, suffix: str, several: bool) -> Path | None:
    """The output file for ``blend`` from ``--<option> value``: a file, or ``value/<stem><suffix>`` for a folder."""
    if value is None:
        return None
    path = Path(value)
    if path.is_dir():
        return (path / f"{blend.stem}{suffix}").absolute()
    if several:
        raise InvalidInputError(f"--{option} {value}: with several scenes, give an existing folder "
                                f"(each scene writes <scene name>{suffix} there)")
    return path.absolute()


def check_shot(blend, export=None, render_dir=None, save=None) -> dict:
    """Check the paths of one shot before Blender starts; return them absolute.

    blend : the input .blend (must exist); export : the FBX to write (its folder must exist, a name
    ending in .fbx); render_dir : an existing folder for ``<stem>_contact_sheet.png``; save : a NEW
    .blend to write (its folder must exist; never the input). Returns {"blend", "export", "render_dir",
    "sheet", "save"} (None where not given). Raises FileFormatError (input), InvalidInputError
    (names) or ExportError (folders), naming the path.
    """
    blend = Path(blend)
    if not blend.exists():
        raise FileFormatError(f"{blend}: no such .blend file")
    if blend.is_dir():
        raise FileFormatError(f"{blend}: is a folder, not a .blend file")
    out = {"blend": str(blend.absolute()), "export": None, "render_dir": None, "sheet": None, "save": None}
    for key, suffix, what in (("export", ".fbx", "FBX export"), ("save", ".blend", "saved scene")):
        value = {"export": export, "save": save}[key]
        if value is None:
            continue
        path = Path(value)
        if not path.name or not path.name.lower().endswith(suffix) or path.name.lower() == suffix:
            raise InvalidInputError(f"{value}: the {what} needs a file name ending in {suffix}")
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise ExportError(f"{value}: the folder {folder} does not exist; create it or choose another path")
        if not os.access(folder, os.W_OK):
            raise ExportError(f"{value}: the folder {folder} is not writable; choose another path")
        if path.is_dir():
            raise ExportError(f"{value}: is a folder; choose a file name ending in {suffix}")
        if _same_file(path, blend):
            raise InvalidInputError(f"{value}: the {what} would overwrite the input {blend}; hoi animate never "
                                    "writes its input: choose another file name")
        out[key] = str(path.absolute())
    if render_dir is not None:
        folder = Path(render_dir)
        if folder.exists() and not folder.is_dir():
            raise ExportError(f"{render_dir}: is a file, not a folder for the contact sheet; choose a folder")
        if not folder.is_dir():
            raise ExportError(f"{render_dir}: the contact sheet folder does not exist; create it or choose "
                              "another folder")
        if not os.access(folder, os.W_OK):
            raise ExportError(f"{render_dir}: the contact sheet folder is not writable; choose another folder")
        out["render_dir"] = str(folder.absolute())
        out["sheet"] = str((folder / f"{blend.stem}{SHEET_SUFFIX}").absolute())
    return out


def replace_folder(staged, folder) -> None:
    """Rename the complete folder ``staged`` to ``folder`` (same file system); an earlier ``folder`` is
    moved aside first and then removed, so that ``folder`` is always the old complete set or the new one."""
    import shutil

    umask = os.umask(0)
    os.umask(umask)
    os.chmod(staged, 0o777 & ~umask)  # mkdtemp's 0700 widened as a new folder would be
    old = None
    if os.path.lexists(folder):
        old = tempfile.mkdtemp(prefix=f".{os.path.basename(folder)}.", suffix=".old", dir=os.path.dirname(folder))
        os.rmdir(old)
        os.rename(folder, old)
    os.rename(staged, folder)
    if old:
        shutil.rmtree(old, ignore_errors=True)


# -- the child process ---------------------------------------------------------------------------------------------
def child_job(paths: dict, engine="cycles", frames=None, tile=(320, 240), columns=4, preset=None,
              metrics_dir=None, keep_frames=False) -> dict:
    """The JSON object the child passes to ``hoi_addon.shots.animate_shot`` as keyword arguments."""
    job = {"blend_path": paths["blend"], "export": paths["export"], "render_dir": paths["render_dir"],
           "save": paths["save"], "frames": frames, "engine": engine, "tile": list(tile), "columns": columns,
           "preset": preset, "metrics_dir": metrics_dir}
    if keep_frames:
        job["keep_frames"] = True
    return job


def child_command(job: dict, script=None) -> list[str]:
    """The child's command line: the bpy Python, ``script`` (default :data:`CHILD_SCRIPT`), the job as JSON."""
    script = Path(script) if script is not None else CHILD_SCRIPT
    if not script.is_file():
        raise HoiError(f"{script}: the script hoi runs in Blender is missing; run hoi from a "
                       "checkout of the repository")
    return [sys.executable, str(script), json.dumps(job)]


def _tail(log, count: int = LOG_TAIL_LINES) -> str:
    """The last ``count`` lines of an open binary log file."""
    log.seek(0)
    lines = log.read().decode("utf-8", "replace").splitlines()
    return "\n".join(lines[-count:])


DRAIN_SECONDS = 10.0  # how long the child's last output may take to arrive once it has ended


def _copy_lines(source, log, lock) -> None:
    """Copy a child's binary output into ``log`` line by line, each line one write under ``lock``."""
    for line in iter(source.readline, b""):
        with lock:
            log.write(line)


def run_child(job: dict, progress=None, verbose: bool = False, out=None, log=None, started=None,
              script=None) -> tuple[int, object]:
    """Run one shot in a child process. Returns (exit status, result dict | error message | traceback).

    progress : a callable taking each progress line (None: dropped); out : where crash reports go
    (default sys.stderr); verbose : let Blender's own output through to this process's stderr.
    log : an open binary file for Blender's own output (default: a temporary file, shown after a
    crash); started : a callable taking the subprocess.Popen once it runs (``hoi batch`` keeps
    them to terminate them on Ctrl-C or SIGTERM); script : another child script speaking the same
    JSON-lines protocol (default :data:`CHILD_SCRIPT`).
    """
    out = out or sys.stderr
    command = child_command(job, script)
    with contextlib.ExitStack() as stack:
        if log is None:
            log = stack.enter_context(tempfile.TemporaryFile())
        # Blender's output comes through a pipe and is written to the log a whole line at a time,
        # under the same lock as the progress lines: with the child writing into the log itself,
        # an unbuffered child (PYTHONUNBUFFERED, C's stderr) split its lines around ours
        lock = threading.Lock()
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=None if verbose else subprocess.PIPE,
                                   stdin=subprocess.DEVNULL, text=True, encoding="utf-8", errors="replace",
                                   bufsize=1)
        drain = None
        if not verbose:
            drain = threading.Thread(target=_copy_lines, args=(process.stderr.buffer, log, lock),
                                     name="hoi-child-output", daemon=True)
            drain.start()
        if started is not None:
            started(process)
        answer = {}
        try:
            for line in process.stdout:
                try:
                    message = json.loads(line)
                except json.JSONDecodeError:
                    message = None
                if not isinstance(message, dict):
                    message = {"progress": line.rstrip("\n")} if line.strip() else {}
                if "progress" in message:
                    if progress is not None:
                        with lock:
                            progress(str(message["progress"]))
                else:
                    answer.update(message)
            status = process.wait()
        except KeyboardInterrupt:
            stop_child(process)
            raise
        finally:
            process.stdout.close()
            if drain is not None:
                drain.join(timeout=DRAIN_SECONDS)  # a grandchild may hold the pipe open: do not wait for it
                if not drain.is_alive():
                    process.stderr.close()
        if status == 0 and "result" in answer:
            return 0, answer["result"]
        if status == 2 and "error" in answer:
            return 2, answer["error"]
        report = answer.get("crash") or answer.get("error") or ""
        if not verbose:
            tail = _tail(log)
            if tail:
                report = f"{report}{OUTPUT_MARK}{tail}" if report else OUTPUT_MARK.lstrip("\n") + tail
        return 1, f"the Blender child process ended with exit status {status}\n{report}".rstrip()


def stop_child(process, grace: float = 10.0) -> None:
    """Terminate a child (SIGTERM: it removes what it wrote), then kill it after ``grace`` seconds."""
    if process.poll() is not None:
        return
    process.terminate()
    try:
        process.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


# -- the command -----------------------------------------------------------------------------------------------------
def parse_tile(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InvalidInputError(f"--tile {text}: give the tile size as WIDTHxHEIGHT in pixels, e.g. 320x240") from None
    if width < 16 or height < 16 or width > 4096 or height > 4096:
        raise InvalidInputError(f"--tile {text}: a tile is 16 to 4096 pixels a side")
    return width, height


def _summary(result: dict) -> list[str]:
    first, last = result["frames"]
    lines = [f"{Path(result['blend']).name}: action {result['action']!r} on {result['hand']!r} for "
             f"{result['object']!r}, frames {first}-{last} ({result['frame_count']}), "
             f"{result['seconds']['total']:.1f} s"]
    for key, what in (("fbx", "fbx"), ("png", "contact sheet"), ("frames_dir", "frames"), ("metrics_json", "metrics"),
                      ("metrics_png", "metrics plot"), ("saved", "saved")):
        if result.get(key):
            lines.append(f"  {what}: {result[key]}")
    return lines


def check_render_options(args) -> tuple[int, int]:
    """The contact sheet options shared by ``hoi animate`` and ``hoi batch``; returns the tile (w, h) px."""
    if args.frames is not None and args.frames < 1:
        raise InvalidInputError(f"--frames {args.frames}: the contact sheet needs at least 1 tile")
    if args.columns < 1:
        raise InvalidInputError(f"--columns {args.columns}: at least 1 column")
    return parse_tile(args.tile)


def check_scene_names(scenes) -> None:
    """Refuse two scenes of the same file name (their outputs ``<stem>...`` would overwrite each other)."""
    stems = {}
    for scene in scenes:
        if scene.stem in stems and not _same_file(stems[scene.stem], scene):
            raise InvalidInputError(f"{scene} and {stems[scene.stem]} have the same name; their outputs would "
                                    "overwrite each other: rename one or run them separately")
        stems[scene.stem] = scene


def metrics_folder(value) -> str | None:
    """``--metrics DIR`` absolute (None when not given); the folder must exist."""
    if value is None:
        return None
    folder = Path(value)
    if not folder.is_dir():
        raise ExportError(f"{value}: the metrics folder does not exist; create it or choose another")
    return str(folder.absolute())


def cmd_animate(args) -> int:
    tile = check_render_options(args)
    scenes = [Path(p) for p in args.scenes]
    several = len(scenes) > 1
    check_scene_names(scenes)
    jobs = []
    for scene in scenes:
        if not scene.exists():
            raise FileFormatError(f"{scene}: no such .blend file")
        paths = check_shot(scene, export=_output("export", args.export, scene, ".fbx", several),
                           render_dir=args.render, save=_output("save", args.save, scene, ".blend", several))
        jobs.append(child_job(paths, engine=args.engine, frames=args.frames, tile=tile, columns=args.columns,
                              preset=args.preset, metrics_dir=metrics_folder(args.metrics),
                              keep_frames=args.render_frames))
    if not jobs:
        raise InvalidInputError("no scene given")

    def show(line):
        print(line, flush=True)

    results, statuses = [], []
    for job in jobs:
        try:
            status, value = run_child(job, progress=None if args.quiet else show, verbose=args.verbose)
        except KeyboardInterrupt:  # the child got the interrupt too; the outputs are written atomically
            print(f"hoi animate: interrupted during {Path(job['blend_path']).name}", file=sys.stderr, flush=True)
            return 130
        statuses.append(status)
        if status == 0:
            results.append(value)
            if not args.json:
                for line in _summary(value):
                    print(line, flush=True)
        elif status == 2 and not several:
            raise ShotError(value)  # hoi's main prints "hoi animate: error: ..." and exits with 2
        else:
            print(f"hoi animate: error: {value}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(results if several else (results[0] if results else None), indent=2))
    if several and any(statuses):
        failed = sum(1 for s in statuses if s)
        print(f"hoi animate: {failed} of {len(statuses)} scenes failed", file=sys.stderr, flush=True)
    return 1 if 1 in statuses else (2 if any(statuses) else 0)


def add_shot_options(p, folders: bool = False) -> None:
    """The options ``hoi animate`` and ``hoi batch`` share (outputs, bone names, contact sheet, output level).

    folders : the outputs are folders only (``hoi batch``), not a file for one scene.
    """
    if folders:
        p.add_argument("--export", metavar="DIR", help="write DIR/<scene>.fbx: the animated hand (armature, mesh, "
                                                       "baked action)")
    else:
        p.add_argument("--export", metavar="OUT.fbx", help="write the animated hand (armature, mesh, baked action) "
                                                           "to this FBX; a folder: <scene>.fbx in it")
    p.add_argument("--preset", choices=PRESETS, help="FBX bone names (default: the scene's HOI setting, RIGIFY)")
    p.add_argument("--render", metavar="DIR", help="render a contact sheet DIR/<scene>_contact_sheet.png")
    p.add_argument("--render-frames", action="store_true",
                   help="with --render: also keep every rendered frame as DIR/<scene>_frames/frame_NNNN.png "
                        "(N the frame number)")
    p.add_argument("--metrics", metavar="DIR",
                   help="write DIR/<scene>_metrics.json and _metrics.png: penetration of the hand into the object, "
                        "contact distances and joint steps on every frame (core.shotmetrics)")
    p.add_argument("--engine", choices=ENGINES, default="cycles",
                   help="contact sheet renderer: cycles (CPU, 16 samples, denoised; about 1-2 s a tile) or "
                        "workbench (about 0.2 s a tile); default cycles")
    p.add_argument("--frames", type=int, metavar="N", help="tiles of the contact sheet (rendered frames), evenly "
                                                           "spaced over the scene's frame range (default 8)")
    p.add_argument("--tile", default="320x240", metavar="WxH", help="tile size in pixels (default 320x240); through the scene's "
                                                                 "camera the height follows the scene's aspect ratio")
    p.add_argument("--columns", type=int, default=4, metavar="N", help="tiles per row (default 4)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="print every shot's progress lines, prefixed by its name (Blender's own output stays in "
                        "the shot's log)" if folders else "show Blender's own output (on stderr)")


def add_commands(sub) -> None:
    """Add ``hoi animate`` to the ``hoi`` parser's subparsers."""
    p = sub.add_parser("animate", help="synthesize the hand of .blend shots headless; FBX, contact sheet",
                       description="For every SCENE.blend (shared/spec/scene.md: a HOI hand, an object with "
                                   "hoi_model and its keyed motion), in a Blender child process: synthesize the "
                                   "hand (a new Action HOI_<object>_<n>), export it to FBX (--export), render a "
                                   "contact sheet DIR/<scene>_contact_sheet.png (--render) and save the "
                                   "result as a new .blend (--save). The input .blend is never written.")
    p.add_argument("scenes", nargs="+", metavar="SCENE.blend")
    add_shot_options(p)
    p.add_argument("--save", metavar="OUT.blend", help="save the animated scene to this NEW .blend (never the "
                                                       "input); a folder: <scene>.blend in it")
    p.add_argument("--json", action="store_true", help="print the outputs as JSON instead of a summary")
    p.set_defaults(func=cmd_animate)
