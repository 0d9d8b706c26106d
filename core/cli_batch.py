"""``hoi batch``: synthesize, export and render many .blend shots headless, several at a time, resumable.

``hoi batch SHOT.blend... [--export DIR] [--render DIR [--render-frames]] [--metrics DIR]
[--jobs N] [--resume] [--logs DIR] [--engine cycles|workbench] [--frames N] [--tile WxH]
[--columns N] [--preset RIGIFY|MIXAMO|UNREAL] [-q] [-v]``

Every shot is what ``hoi animate`` does for one scene (core/cli_animate.py; issue #6's synthesis
through ``hoi.synthesize_hand``, the FBX export, the contact sheet, the shot metrics): one fresh
Blender child process (``hoi_addon/animate_child.py``) per shot, ``--jobs`` of them at a time
(a pool of worker threads, each waiting on its child). Options, checks and the child protocol
are cli_animate's (:func:`core.cli_animate.add_shot_options`, :func:`~core.cli_animate.run_child`).

Outputs (the folders must exist): ``EXPORT/<shot>.fbx``, ``RENDER/<shot>_contact_sheet.png``
(and ``RENDER/<shot>_frames/``), ``METRICS/<shot>_metrics.json`` and ``.png``. A shot's child
writes them into a hidden staging folder ``.hoi_batch_<shot>.tmp`` inside each output folder;
only when the child has finished do they get their final names (``os.replace``, a folder by
:func:`core.cli_animate.replace_folder`), and last, the shot's manifest ``LOGS/<shot>.json`` is
written (``core.files.write_atomic``). So an interrupted batch leaves no half file under a final
name, and the manifest says a shot is complete.

``--resume`` skips a shot whose manifest matches: the same input (size and SHA-256 of the .blend),
the same options (engine, frames, tile, columns, preset, the output folders, --render-frames) and
every output still there with the size and modification time the manifest recorded. Anything else
(no manifest, a changed .blend, other options, an output deleted or rewritten) runs the shot again.
The manifest does not know the object model file the .blend names (``hoi_model``): after training
a model again, run without ``--resume``.

A failed shot does not stop the others; its progress line says so, followed by its log's path and
its last lines. Each shot's log ``LOGS/<shot>.log`` has the progress lines, Blender's own output
and the error. Ctrl-C or SIGTERM stops the batch: the running children are terminated (they
remove what they wrote), the shots not started are not started, finished shots keep their outputs
and manifests; ``--resume`` then does the rest.

Exit status: 0 every shot finished (or was skipped as finished); 1 one or more shots failed;
2 the command was refused before any shot started (a missing .blend or folder, bad options);
130 stopped by Ctrl-C (SIGINT), 143 stopped by SIGTERM.
"""

from __future__ import annotations

import concurrent.futures
import datetime
import json
import os
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import cli_animate
from .errors import ExportError, FileFormatError, InvalidInputError
from .files import file_sha256, write_atomic

MANIFEST_FORMAT = "hoi-batch-shot"
MANIFEST_VERSION = 1
LOGS_FOLDER = "hoi_batch"  # the default --logs: inside the first output folder
LOG_LINES = 15  # lines of a failed shot's log shown on the console
STAGING = ".hoi_batch_{stem}.tmp"  # a shot's staging folder inside each output folder
EXIT_FAILED = 1
EXIT_SIGNAL = 128  # + the signal's number: 130 for SIGINT, 143 for SIGTERM


@dataclass
class Shot:
    """One shot of the batch: its input, final outputs and bookkeeping files (all absolute)."""

    index: int
    blend: Path
    outputs: dict  # kind ("fbx", "png", "frames_dir", "metrics_json", "metrics_png") -> final path
    folders: dict  # option ("export", "render", "metrics") -> final output folder
    manifest: Path
    log: Path
    options: dict  # what the outputs depend on besides the input (recorded in the manifest)
    staging: dict = field(default_factory=dict)  # output folder -> its staging folder, while running

    @property
    def name(self) -> str:
        return self.blend.name

    @property
    def stem(self) -> str:
        return self.blend.stem


# -- planning: everything checked before a child starts ---------------------------------------------------------
def output_folder(option: str, value) -> Path | None:
    """An existing, writable output folder given as ``--<option> DIR`` (absolute), or None."""
    if value is None:
        return None
    folder = Path(value)
    if folder.exists() and not folder.is_dir():
        raise ExportError(f"--{option} {value}: is a file; hoi batch writes every shot's outputs into a folder: "
                          "give an existing folder")
    if not folder.is_dir():
        raise ExportError(f"--{option} {value}: the folder does not exist; create it or choose another")
    if not os.access(folder, os.W_OK):
        raise ExportError(f"--{option} {value}: the folder is not writable; choose another")
    return folder.absolute()


def plan(args) -> list[Shot]:
    """The shots of ``hoi batch``'s arguments, every path and option checked; raises HoiError subclasses."""
    tile = cli_animate.check_render_options(args)
    if args.jobs < 1:
        raise InvalidInputError(f"--jobs {args.jobs}: at least 1 shot at a time")
    folders = {option: output_folder(option, getattr(args, option)) for option in ("export", "render", "metrics")}
    if not any(folders.values()):
        raise InvalidInputError("hoi batch needs at least one output: --export DIR, --render DIR or --metrics DIR")
    if args.render_frames and folders["render"] is None:
        raise InvalidInputError("--render-frames keeps the rendered frames of --render DIR: give --render DIR too")
    logs = Path(args.logs) if args.logs else next(f for f in folders.values() if f) / LOGS_FOLDER
    if logs.exists() and not logs.is_dir():
        raise ExportError(f"--logs {logs}: is a file; give a folder for the shots' logs and manifests")
    if not logs.parent.is_dir():
        raise ExportError(f"--logs {logs}: the folder {logs.parent} does not exist; create it or choose another")
    scenes = [Path(p) for p in args.scenes]
    cli_animate.check_scene_names(scenes)
    options = {"engine": args.engine, "frames": args.frames, "tile": list(tile), "columns": args.columns,
               "preset": args.preset, "render_frames": bool(args.render_frames),
               **{option: str(folder) if folder else None for option, folder in folders.items()}}
    shots = []
    for index, scene in enumerate(scenes, 1):
        export = folders["export"] / f"{scene.stem}.fbx" if folders["export"] else None
        paths = cli_animate.check_shot(scene, export=export, render_dir=folders["render"])
        if scene.suffix.lower() != ".blend":
            raise FileFormatError(f"{scene}: not a .blend file (hoi batch takes saved Blender scenes)")
        outputs = {}
        if export:
            outputs["fbx"] = export
        if folders["render"]:
            outputs["png"] = Path(paths["sheet"])
            if args.render_frames:
                outputs["frames_dir"] = folders["render"] / f"{scene.stem}{cli_animate.FRAMES_SUFFIX}"
        if folders["metrics"]:
            outputs["metrics_json"] = folders["metrics"] / f"{scene.stem}_metrics.json"
            outputs["metrics_png"] = folders["metrics"] / f"{scene.stem}_metrics.png"
        shots.append(Shot(index=index, blend=Path(paths["blend"]), outputs=outputs, folders=folders,
                          manifest=(logs / f"{scene.stem}.json").absolute(), log=(logs / f"{scene.stem}.log").absolute(),
                          options=options))
    return shots


# -- the manifest: what says a shot is complete ------------------------------------------------------------------
def input_stamp(path) -> dict:
    """{"size" (bytes), "sha256"} of a shot's input file."""
    return {"size": os.path.getsize(path), "sha256": file_sha256(path)}


def output_stamp(path) -> dict | None:
    """What an output looks like now: {"size", "mtime_ns"} of a file, {"files": {name: [size, mtime_ns]}}
    of a folder, None when it is missing."""
    path = Path(path)
    try:
        if path.is_dir():
            return {"files": {p.name: [p.stat().st_size, p.stat().st_mtime_ns] for p in sorted(path.iterdir())}}
        info = path.stat()
    except OSError:
        return None
    return {"size": info.st_size, "mtime_ns": info.st_mtime_ns}


def write_manifest(shot: Shot, result: dict, seconds: float) -> dict:
    """Write ``shot``'s manifest (atomically, last of all its files); returns it."""
    manifest = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "blend": str(shot.blend),
                "input": input_stamp(shot.blend), "options": shot.options,
                "outputs": {kind: {"path": str(path), **(output_stamp(path) or {})}
                            for kind, path in shot.outputs.items()},
                "action": result.get("action"), "frames": result.get("frames"), "metrics": result.get("metrics"),
                "seconds": round(seconds, 3),
                "finished": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    write_atomic(shot.manifest, lambda fh: fh.write(json.dumps(manifest, indent=2) + "\n"), mode="w")
    return manifest


def done_reason(shot: Shot) -> tuple[bool, str]:
    """(True, why) when ``shot``'s manifest says its outputs are complete for this input and these
    options; else (False, what differs)."""
    try:
        manifest = json.loads(shot.manifest.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return False, "not finished before"
    except (OSError, ValueError):
        return False, f"its manifest {shot.manifest} is unreadable"
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT \
            or manifest.get("version") != MANIFEST_VERSION:
        return False, f"{shot.manifest} is not a hoi batch manifest of version {MANIFEST_VERSION}"
    if manifest.get("blend") != str(shot.blend) or manifest.get("input") != input_stamp(shot.blend):
        return False, "the .blend changed since it was finished"
    if manifest.get("options") != shot.options:
        return False, "the options differ from the finished run's"
    recorded = manifest.get("outputs") or {}
    if set(recorded) != set(shot.outputs):
        return False, "other outputs were asked for"
    for kind, path in shot.outputs.items():
        entry = dict(recorded[kind])
        if entry.pop("path", None) != str(path) or output_stamp(path) != entry:
            return False, f"{path} is missing or changed"
    return True, f"finished before with the same input and options ({shot.manifest})"


# -- one shot ------------------------------------------------------------------------------------------------------
def clear_staging(shot: Shot) -> None:
    """Remove the shot's staging folders (a run that was killed may have left them)."""
    for folder in {f for f in shot.folders.values() if f}:
        shutil.rmtree(folder / STAGING.format(stem=shot.stem), ignore_errors=True)
    shot.staging = {}


def stage(shot: Shot) -> dict:
    """Make the shot's empty staging folders; return the child's job writing into them."""
    clear_staging(shot)
    for folder in {f for f in shot.folders.values() if f}:
        staged = folder / STAGING.format(stem=shot.stem)
        staged.mkdir()
        shot.staging[folder] = staged
    folders = {option: (shot.staging[f] if f else None) for option, f in shot.folders.items()}
    paths = {"blend": str(shot.blend), "save": None, "render_dir": str(folders["render"]) if folders["render"] else None,
             "export": str(folders["export"] / f"{shot.stem}.fbx") if folders["export"] else None}
    o = shot.options
    return cli_animate.child_job(paths, engine=o["engine"], frames=o["frames"], tile=o["tile"], columns=o["columns"],
                                 preset=o["preset"], metrics_dir=str(folders["metrics"]) if folders["metrics"] else None,
                                 keep_frames=o["render_frames"])


def publish(shot: Shot) -> None:
    """Give the staged outputs their final names (each one complete, by a rename)."""
    for kind, final in shot.outputs.items():
        staged = shot.staging[final.parent] / final.name
        if not staged.exists():
            raise ExportError(f"{shot.name}: the child finished but wrote no {staged.name}")
        if staged.is_dir():
            cli_animate.replace_folder(str(staged), str(final))
        else:
            os.replace(staged, final)


def tail(path, count: int = LOG_LINES) -> list[str]:
    try:
        with open(path, "rb") as fh:
            return fh.read().decode("utf-8", "replace").splitlines()[-count:]
    except OSError:
        return []


class Batch:
    """The running batch: the console, the children running, and whether it is being stopped."""

    def __init__(self, shots, quiet=False, verbose=False, print_line=print):
        self.shots, self.quiet, self.verbose = shots, quiet, verbose
        self.stopping = threading.Event()
        self._lock = threading.Lock()
        self._children = set()
        self._print = print_line

    def say(self, text, always=False):
        if always or not self.quiet:
            with self._lock:
                self._print(text, flush=True)

    def head(self, shot):
        return f"hoi batch: [{shot.index}/{len(self.shots)}] {shot.name}"

    def _started(self, process):
        with self._lock:
            self._children.add(process)
            stopping = self.stopping.is_set()
        if stopping:  # the batch was stopped while this child was starting
            cli_animate.stop_child(process)

    def stop(self):
        """Terminate every running child (SIGTERM, then SIGKILL after a grace period)."""
        self.stopping.set()
        with self._lock:
            children = list(self._children)
        for process in children:
            if process.poll() is None:
                process.terminate()
        for process in children:
            cli_animate.stop_child(process)

    def run(self, shot) -> str:
        """Run one shot; returns "finished", "failed" or "stopped"."""
        if self.stopping.is_set():
            return "stopped"
        started = time.monotonic()
        self.say(f"{self.head(shot)}: started (log {shot.log})")
        shot.manifest.unlink(missing_ok=True)  # from now on the shot is not finished
        shot.log.write_bytes(b"")
        with open(shot.log, "a+b", buffering=0) as log:
            def note(line):
                log.write((line + "\n").encode("utf-8", "replace"))
                if self.verbose:
                    self.say(f"{shot.stem}: {line}")

            note(f"hoi batch: {shot.blend}, started {datetime.datetime.now().isoformat(timespec='seconds')}")
            try:
                job = stage(shot)
                status, value = cli_animate.run_child(job, progress=note, log=log, started=self._started)
                if status == 0:
                    publish(shot)
                    write_manifest(shot, value, time.monotonic() - started)
            except Exception as exc:  # noqa: BLE001 - one shot's failure must not stop the batch
                status, value = 1, f"{type(exc).__name__}: {exc}"
            finally:
                clear_staging(shot)
            seconds = time.monotonic() - started
            if status == 0:
                note(f"hoi batch: finished in {seconds:.1f} s")
                self.say(f"{self.head(shot)}: finished in {seconds:.1f} s")
                return "finished"
            # the child's message and traceback; Blender's output that run_child appends is in the log already
            note(f"hoi batch: failed (status {status}): " + str(value).split(cli_animate.OUTPUT_MARK)[0])
        if self.stopping.is_set():
            self.say(f"{self.head(shot)}: stopped after {seconds:.1f} s (log {shot.log})", always=True)
            return "stopped"
        first = str(value).strip().splitlines()[0] if str(value).strip() else "no message"
        lines = [f"{self.head(shot)}: failed after {seconds:.1f} s: {first}", f"  log: {shot.log}"]
        lines += [f"  | {line}" for line in tail(shot.log)]
        self.say("\n".join(lines), always=True)
        return "failed"


class _Stopped(Exception):
    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _raise_stopped(signum, frame):
    raise _Stopped(signum)


def cmd_batch(args) -> int:
    shots = plan(args)
    shots[0].manifest.parent.mkdir(exist_ok=True)
    for shot in shots:
        clear_staging(shot)  # leftovers of a batch that was killed
    batch = Batch(shots, quiet=args.quiet, verbose=args.verbose)
    started = time.monotonic()
    outcome = {}
    todo = []
    for shot in shots:
        if args.resume:
            done, why = done_reason(shot)
            if done:
                outcome[shot.index] = "skipped"
                batch.say(f"{batch.head(shot)}: skipped, {why}")
                continue
            batch.say(f"{batch.head(shot)}: to do, {why}")
        todo.append(shot)
    handlers = {s: signal.signal(s, _raise_stopped) for s in (signal.SIGINT, signal.SIGTERM)}
    stopped_by = None
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs, thread_name_prefix="hoi-batch")
    futures = {}
    try:
        futures = {pool.submit(batch.run, shot): shot for shot in todo}
        pending = set(futures)
        while pending:  # short waits: the signal handler runs in this thread between them
            _, pending = concurrent.futures.wait(pending, timeout=0.25)
    except _Stopped as exc:
        stopped_by = exc.signum
        for s in handlers:
            signal.signal(s, signal.SIG_IGN)  # a second Ctrl-C must not break the clean-up
        batch.say(f"hoi batch: stopping ({signal.Signals(stopped_by).name}): terminating the running shots",
                  always=True)
        batch.stop()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        for s, handler in handlers.items():
            signal.signal(s, handler)
    for future, shot in futures.items():
        outcome[shot.index] = "stopped" if future.cancelled() else future.result()
    counts = {k: sum(1 for v in outcome.values() if v == k) for k in ("finished", "skipped", "failed", "stopped")}
    counts["stopped"] += len(shots) - len(outcome)
    summary = ", ".join(f"{n} {k}" for k, n in counts.items() if n or k in ("finished", "failed"))
    batch.say(f"hoi batch: {summary} of {len(shots)} shots in {time.monotonic() - started:.1f} s", always=True)
    failed = [s for s in shots if outcome.get(s.index) == "failed"]
    if failed:
        batch.say("hoi batch: error: failed: " + ", ".join(f"{s.name} (log {s.log})" for s in failed), always=True)
    if stopped_by is not None:
        batch.say("hoi batch: run it again with --resume to do the shots not finished", always=True)
        return EXIT_SIGNAL + stopped_by
    return EXIT_FAILED if failed else 0


def add_commands(sub) -> None:
    """Add ``hoi batch`` to the ``hoi`` parser's subparsers."""
    p = sub.add_parser("batch", help="synthesize, export and render many .blend shots, N at a time, resumable",
                       description="For every SHOT.blend, in its own Blender child process, --jobs at a time: "
                                   "synthesize the hand (as hoi animate does), export DIR/<shot>.fbx (--export), "
                                   "render DIR/<shot>_contact_sheet.png (--render) and write the shot metrics "
                                   "(--metrics). Outputs get their final names only when the shot is complete; "
                                   "--resume skips shots finished before with the same input and options. "
                                   "Exit status: 0 all finished, 1 some failed, 2 refused before starting, "
                                   "130/143 stopped by Ctrl-C/SIGTERM.")
    p.add_argument("scenes", nargs="+", metavar="SHOT.blend")
    cli_animate.add_shot_options(p, folders=True)
    p.add_argument("--jobs", "-j", type=int, default=1, metavar="N",
                   help="shots at a time, one Blender process each (default 1: each Blender already renders on "
                        "every core)")
    p.add_argument("--resume", action="store_true",
                   help="skip the shots whose manifest says they finished with the same .blend and options and "
                        "whose outputs are unchanged")
    p.add_argument("--logs", metavar="DIR", help="the shots' logs and manifests (default: hoi_batch/ in the first "
                                                 "of the --export, --render, --metrics folders)")
    p.set_defaults(func=cmd_batch)
