"""The child process of ``hoi fbx-import`` (core/cli_fbx.py): one FBX read in a fresh Blender (the bpy module).

Run as a script, not imported: ``python hoi_addon/fbx_import_child.py JOB_JSON``, where JOB_JSON is one
JSON object: ``input`` (the .fbx), ``output`` (the .mcap; with two hands ``<stem>_right.mcap`` and
``<stem>_left.mcap`` beside it), ``mapping`` ({segment: bone} or null), ``side`` ("auto", "right",
"left", "both"), ``armature`` (a name or null), ``object`` (the animated object to record, a name, null
for the only one, or false for none) and ``rectify`` (bool). The Python running it must have the bpy
module.

The start-up, the answer and the stopping are ``hoi_addon/child_process.py``'s, as for
``hoi_addon/animate_child.py``: it answers on its stdout with JSON lines, ``{"progress": LINE}`` per
step, then ``{"result": DICT}`` (exit status 0), ``{"error": MESSAGE}`` (a HoiError: exit status 2)
or ``{"crash": TRACEBACK}`` (exit status 1). Blender's own output goes to stderr.
"""

import importlib
from pathlib import Path

import child_process  # this script's folder is the first entry of sys.path

PACKAGE = child_process.PACKAGE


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


def convert(job, progress) -> dict:
    """Read the FBX of ``job`` in an empty scene, write the recordings; the answer's dict."""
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
    motion = runner.run_job(reading, "hoi fbx-import", out=progress, min_interval=0.2)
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
        progress(f"hoi fbx-import: wrote {path}")
        written.append({"path": str(Path(path).absolute()), "side": hand.side, "preset": hand.info["preset"],
                        "armature": hand.info["armature"], "hand_length": hand.anatomy.hand_length,
                        "object": None if obj is None else obj.name})
    return {"outputs": written, "frames": [int(motion.frames[0]), int(motion.frames[-1])],
            "frame_count": len(motion.frames), "fps": motion.fps,
            "animated_objects": [o.name for o in motion.objects], "warnings": motion.warnings()}


if __name__ == "__main__":
    child_process.run(__file__, convert)
