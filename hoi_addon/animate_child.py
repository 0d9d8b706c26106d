"""The child process of ``hoi animate`` (core/cli_animate.py): one shot in a fresh Blender (the bpy module).

Run as a script, not imported: ``python hoi_addon/animate_child.py JOB_JSON``, where JOB_JSON is
one JSON object of keyword arguments for ``hoi_addon.shots.animate_shot`` (``blend_path``,
``export``, ``render_dir``, ``save``, ``frames``, ``engine``, ``tile``, ``columns``, ``preset``).
The Python running it must have the bpy module (``make setup`` installs bpy 5.0.1 in .venv).

It loads the repository (this file's folder's parent) as the package ``hoi_animator`` -- as
sample_scenes/_bootstrap.py does and as Blender loads the extension -- and registers the add-on.

It answers on its stdout with JSON lines, one object each: ``{"progress": LINE}`` for every step,
then one of ``{"result": DICT}`` (exit status 0), ``{"error": MESSAGE}`` (a HoiError, or bpy
missing: exit status 2) or ``{"crash": TRACEBACK}`` (exit status 1). Everything else Blender and
its Python code print is sent to stderr (file descriptor 1 is pointed at 2 once the answer channel
is set aside), so that stdout carries only these lines.

``hoi batch`` (core/cli_batch.py) runs this script too, one child per shot; it stops children
with SIGTERM, which this script turns into KeyboardInterrupt (exit status 130, outputs removed).
"""

import importlib
import importlib.util
import json
import os
import signal
import sys
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "hoi_animator"
BPY_MISSING = ("the bpy module (Blender 5.0 as a Python module) cannot be imported by {python} ({error}); "
               "install it with 'make setup' (bpy==5.0.1 from requirements.lock, Python 3.11) and run "
               "hoi from .venv/bin/hoi")


def _channel():
    """The answer channel (the original stdout); fd 1 (C and Python prints) goes to stderr from now on."""
    sys.stdout.flush()
    channel = os.fdopen(os.dup(1), "w", buffering=1, encoding="utf-8")
    os.dup2(2, 1)
    return channel


def load_addon():
    """Import the repository as the package ``hoi_animator`` (once) and return it."""
    if PACKAGE in sys.modules:
        return sys.modules[PACKAGE]
    spec = importlib.util.spec_from_file_location(PACKAGE, ROOT / "__init__.py",
                                                  submodule_search_locations=[str(ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = module
    spec.loader.exec_module(module)
    return module


_stopped = []  # the signal that asked this child to stop, once it came


def _interrupt(signum, frame):
    _stopped.append(signum)
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv) -> int:
    # SIGTERM (hoi batch stopping its children) ends the shot as Ctrl-C does: animate_shot removes
    # the outputs it wrote. Python runs the handler between bytecodes, so a render that is running
    # finishes its frame first; the parent kills the child after a grace period. Blender swallows an
    # exception raised inside its own handlers (e.g. a load_post handler while the .blend opens), so
    # the signal is also remembered: the next progress line raises again, and a stopped child never
    # answers with a result.
    signal.signal(signal.SIGTERM, _interrupt)
    channel = _channel()

    def send(kind, value):
        channel.write(json.dumps({kind: value}) + "\n")
        channel.flush()

    def progress(line):
        send("progress", line)
        if _stopped:
            raise KeyboardInterrupt(f"signal {_stopped[0]}")

    if len(argv) != 1:
        send("crash", f"usage: {Path(__file__).name} JOB_JSON (got {len(argv)} arguments)")
        return 1
    try:
        job = json.loads(argv[0])
    except json.JSONDecodeError as exc:
        send("crash", f"the job is not valid JSON: {exc}")
        return 1
    try:
        importlib.import_module("bpy")  # the bpy module must be importable before anything else
    except ImportError as exc:
        send("error", BPY_MISSING.format(python=sys.executable, error=exc))
        return 2
    try:
        load_addon().register()
        shots = importlib.import_module(f"{PACKAGE}.hoi_addon.shots")
        errors = importlib.import_module(f"{PACKAGE}.core.errors")
    except Exception:
        send("crash", traceback.format_exc())
        return 1
    try:
        result = shots.animate_shot(**job, progress=progress)
        if _stopped:
            raise KeyboardInterrupt(f"signal {_stopped[0]}")
    except errors.HoiError as exc:
        send("error", str(exc))
        return 2
    except KeyboardInterrupt:
        send("error", "interrupted")
        return 130
    except Exception:
        send("crash", traceback.format_exc())
        return 1
    send("result", result)
    return 0


if __name__ == "__main__":
    status = main(sys.argv[1:])
    sys.stderr.flush()
    os._exit(status)  # the answer is sent; skip the bpy module's slow teardown
