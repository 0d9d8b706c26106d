"""What the bpy child processes of ``hoi`` share: start-up, the JSON-lines answer, stopping on SIGTERM.

The child scripts (``hoi_addon/animate_child.py`` for ``hoi animate`` and ``hoi batch``,
``hoi_addon/fbx_import_child.py`` for ``hoi fbx-import``) import this file by its name, before the
repository is a package: Python puts a script's folder first on ``sys.path``. It is no part of the
add-on Blender registers. The parent side is ``core/cli_animate.py: run_child``.

A child is run as ``python hoi_addon/<child>.py JOB_JSON`` by a Python that has the bpy module
(``make setup`` installs bpy 5.0.1 in .venv). :func:`serve` loads the repository (this file's
folder's parent) as the package ``hoi_animator`` -- as sample_scenes/_bootstrap.py does and as
Blender loads the extension -- optionally registers the add-on, and calls the child's own work.

It answers on its stdout with JSON lines, one object each: ``{"progress": LINE}`` for every step,
then one of ``{"result": DICT}`` (exit status 0), ``{"error": MESSAGE}`` (a HoiError, or bpy
missing: exit status 2) or ``{"crash": TRACEBACK}`` (exit status 1). Everything else Blender and
its Python code print is sent to stderr (file descriptor 1 is pointed at 2 once the answer channel
is set aside), so that stdout carries only these lines. SIGTERM (``hoi batch`` stopping its
children, or a parent interrupted by Ctrl-C) becomes KeyboardInterrupt: ``{"error": "interrupted"}``,
exit status 130.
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


def serve(argv, script, work, register: bool = False) -> int:
    """Run one child's job; return its exit status (0 result, 2 error, 1 crash, 130 interrupted).

    argv : the command line after the script (one JSON object, the job); script : the child script's
    path (for the usage message); work : ``work(job, progress) -> dict``, the child's own part, called
    once bpy imports and the repository is loaded (``progress(line)`` sends a progress line; the
    dict is the answer, JSON-able); register : register the add-on before ``work``.
    """
    # SIGTERM ends the job as Ctrl-C does: the work removes the outputs it wrote. Python runs the
    # handler between bytecodes, so a render that is running finishes its frame first; the parent
    # kills the child after a grace period. Blender swallows an exception raised inside its own
    # handlers (e.g. a load_post handler while a .blend opens), so the signal is also remembered:
    # the next progress line raises again, and a stopped child never answers with a result.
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
        send("crash", f"usage: {Path(script).name} JOB_JSON (got {len(argv)} arguments)")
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
        addon = load_addon()
        if register:
            addon.register()
        errors = importlib.import_module(f"{PACKAGE}.core.errors")
    except Exception:
        send("crash", traceback.format_exc())
        return 1
    try:
        result = work(job, progress)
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


def run(script, work, register: bool = False):
    """The child script's entry: :func:`serve` on ``sys.argv``, then exit at once with its status."""
    status = serve(sys.argv[1:], script, work, register=register)
    sys.stderr.flush()
    os._exit(status)  # the answer is sent; skip the bpy module's slow teardown
