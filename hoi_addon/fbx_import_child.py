"""The child process of ``hoi fbx-import`` (core/cli_fbx.py): one FBX read in a fresh Blender (the bpy module).

Run as a script, not imported: ``python hoi_addon/fbx_import_child.py JOB_JSON``, where JOB_JSON is one
JSON object: ``input`` (the .fbx), ``output`` (the .mcap; with two hands ``<stem>_right.mcap`` and
``<stem>_left.mcap`` beside it), ``mapping`` ({segment: bone} or null), ``side`` ("auto", "right",
"left", "both"), ``armature`` (a name or null), ``object`` (the animated object to record, a name, null
for the only one, or false for none) and ``rectify`` (bool). The Python running it must have the bpy
module.

It answers on its stdout with JSON lines, as ``hoi_addon/animate_child.py`` does: ``{"progress": LINE}``
per step, then ``{"result": DICT}`` (exit status 0), ``{"error": MESSAGE}`` (a HoiError: exit status 2)
or ``{"crash": TRACEBACK}`` (exit status 1). Blender's own output goes to stderr.
"""

import importlib
import importlib.util
import json
import os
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


def output_paths(output: str, sides) -> dict:
    """{side: path}: ``output`` for one hand, ``<stem>_<side>.mcap`` beside it for two."""
    sides = list(sides)
    if len(sides) == 1:
        return {sides[0]: output}
    path = Path(output)
    return {side: str(path.with_name(f"{path.stem}_{side}{path.suffix}")) for side in sides}


def choose_object(motion, wanted, errors):
    """The animated object to record: by name, the only one, or None (``wanted`` False or none animated)."""
    if wanted is False:
        return None
    objects = motion.objects
    if wanted:
        for obj in objects:
            if obj.name == wanted or obj.name.split(".")[0] == wanted:
                return obj
        names = ", ".join(repr(o.name) for o in objects) or "none"
        raise errors.SceneError(f"{motion.path}: no animated object named {wanted!r}; its animated objects "
                                f"are {names}")
    if len(objects) > 1:
        names = ", ".join(repr(o.name) for o in objects)
        raise errors.AmbiguousHandError(f"{motion.path}: several animated objects ({names}): choose the one the "
                                        "hand holds with --object NAME, or record none with --no-object")
    return objects[0] if objects else None


def convert(job, send):
    bpy = importlib.import_module("bpy")
    errors = importlib.import_module(f"{PACKAGE}.core.errors")
    fbx_import = importlib.import_module(f"{PACKAGE}.hoi_addon.fbx_import")
    fbxmotion = importlib.import_module(f"{PACKAGE}.core.fbxmotion")
    runner = importlib.import_module(f"{PACKAGE}.hoi_addon.runner")

    bpy.ops.wm.read_homefile(use_empty=True)
    reading = fbx_import.iter_read_fbx(bpy.context, job["input"], mapping=job.get("mapping"),
                                       side=job.get("side") or "auto", armature=job.get("armature"),
                                       rectify=bool(job.get("rectify")),
                                       how_to_map=fbx_import.HOW_TO_MAP_CLI)
    motion = runner.run_job(reading, "hoi fbx-import", out=lambda line: send("progress", line), min_interval=0.2)
    obj = choose_object(motion, job.get("object"), errors)
    paths = output_paths(job["output"], [h.side for h in motion.hands])
    written = []
    for hand in motion.hands:
        path = paths[hand.side]
        fbxmotion.write_motion_recording(
            path, hand, motion.fps, object_poses=None if obj is None else obj.poses,
            mesh=None if obj is None else obj.mesh,
            source=f"hoi fbx-import {job['input']} ({hand.side} hand of armature {hand.info['armature']!r}, "
                   f"{hand.info['preset']} bones)")
        send("progress", f"hoi fbx-import: wrote {path}")
        written.append({"path": str(Path(path).absolute()), "side": hand.side, "preset": hand.info["preset"],
                        "armature": hand.info["armature"], "hand_length": hand.anatomy.hand_length,
                        "object": None if obj is None else obj.name})
    return {"outputs": written, "frames": [int(motion.frames[0]), int(motion.frames[-1])],
            "frame_count": len(motion.frames), "fps": motion.fps,
            "animated_objects": [o.name for o in motion.objects], "warnings": motion.warnings()}


def main(argv) -> int:
    channel = _channel()

    def send(kind, value):
        channel.write(json.dumps({kind: value}) + "\n")
        channel.flush()

    if len(argv) != 1:
        send("crash", f"usage: {Path(__file__).name} JOB_JSON (got {len(argv)} arguments)")
        return 1
    try:
        job = json.loads(argv[0])
    except json.JSONDecodeError as exc:
        send("crash", f"the job is not valid JSON: {exc}")
        return 1
    try:
        importlib.import_module("bpy")
    except ImportError as exc:
        send("error", BPY_MISSING.format(python=sys.executable, error=exc))
        return 2
    try:
        load_addon()
        errors = importlib.import_module(f"{PACKAGE}.core.errors")
    except Exception:
        send("crash", traceback.format_exc())
        return 1
    try:
        result = convert(job, send)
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
