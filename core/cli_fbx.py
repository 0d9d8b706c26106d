"""``hoi fbx-import``: another program's hand animation (FBX) as a recording of our hand model (issue #8).

``hoi fbx-import IN.fbx -o OUT.mcap [--mapping MAP.json] [--side auto|right|left|both] [--armature NAME]
[--object NAME | --no-object] [--rectify] [-q] [-v]``

The FBX is read by Blender's own importer in a child process (``hoi_addon/fbx_import_child.py``, the
Python of ``sys.executable`` with the bpy module), because ``core`` never imports bpy. The child
finds the hand's bones (Rigify, Mixamo or Unreal names, or ``--mapping``), converts every frame with
``core.fbxmotion`` and writes OUT.mcap per ``shared/spec/recording.md``: /hand/segments,
/hand/keypoints, /hand/joints, the fitted anatomy as "hand_anatomy.json", and /object/pose with the
object's mesh as "object.ply" when the FBX carries one animated object (``--object`` picks one of
several). With ``--side both`` and two hands it writes ``OUT_right.mcap`` and ``OUT_left.mcap``.

Everything that needs no Blender is checked here first (the input is a binary FBX, the output's
name and folder, the mapping file), so that bad input costs no Blender start-up. The child answers
with JSON lines (progress, then a result, an error or a crash); errors print one line
``hoi fbx-import: error: ...`` and exit with status 2, a crash prints Blender's last output and exits
with status 1.
"""

from __future__ import annotations

import os
from pathlib import Path

from . import cli_animate
from .errors import ExportError, HoiError, InvalidInputError

#: the child process's script, relative to the repository (see the module docstring)
CHILD_SCRIPT = Path(__file__).resolve().parent.parent / "hoi_addon" / "fbx_import_child.py"
SIDES = ("auto", "right", "left", "both")


class FbxImportError(HoiError):
    """The child process refused the FBX (its message: bones, animation, sides)."""


def check_output(value) -> str:
    """The output .mcap as an absolute path; its folder must exist and be writable."""
    path = Path(value)
    if not path.name.lower().endswith(".mcap") or path.name.lower() == ".mcap":
        raise InvalidInputError(f"-o {value}: the recording needs a file name ending in .mcap")
    if path.is_dir():
        raise ExportError(f"-o {value}: is a folder; choose a file name ending in .mcap")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ExportError(f"-o {value}: the folder {folder} does not exist; create it or choose another path")
    if not os.access(folder, os.W_OK):
        raise ExportError(f"-o {value}: the folder {folder} is not writable; choose another path")
    return str(path.absolute())


def make_job(args) -> dict:
    """The child's JSON job from the parsed arguments, after the checks that need no Blender."""
    from .fbxmotion import check_fbx_file, load_mapping

    source = check_fbx_file(args.input)
    output = check_output(args.output)
    if Path(output).exists() and Path(output).resolve() == source.resolve():
        raise InvalidInputError(f"-o {args.output}: is the input; choose another file name")
    mapping = load_mapping(args.mapping) if args.mapping else None
    return {"input": str(source.absolute()), "output": output, "mapping": mapping, "side": args.side,
            "armature": args.armature, "object": False if args.no_object else args.object,
            "rectify": bool(args.rectify)}


def run_child(job: dict, progress=None, verbose: bool = False) -> dict:
    """Run the child on ``job``; return its result dict. FbxImportError for its refusals, HoiError for a crash.

    The child protocol is ``hoi animate``'s (:func:`core.cli_animate.run_child` with this command's script).
    """
    status, value = cli_animate.run_child(job, progress=progress, verbose=verbose, script=CHILD_SCRIPT)
    if status == 0:
        return value
    if status == 2:
        raise FbxImportError(value)
    raise HoiError(value)


def cmd_fbx_import(args) -> int:
    job = make_job(args)
    result = run_child(job, progress=None if args.quiet else lambda line: print(line, flush=True),
                       verbose=args.verbose)
    first, last = result["frames"]
    for out in result["outputs"]:
        obj = f", object {out['object']!r}" if out["object"] else ""
        print(f"{Path(job['input']).name}: {out['side']} hand of {out['armature']!r} ({out['preset']} bones, "
              f"hand length {1e3 * out['hand_length']:.0f} mm), frames {first}-{last} at {result['fps']:g} fps"
              f"{obj} -> {out['path']}")
    for warning in result.get("warnings", []):
        print(f"  warning: {warning}")
    if not any(out["object"] for out in result["outputs"]) and job["object"] is not False:
        print("  no animated object in the FBX: the recording has no /object/pose (hoi prior build and hoi "
              "train need one: give --object OBJECT.mcap there)")
    return 0


def add_commands(sub) -> None:
    """Add ``hoi fbx-import`` to the ``hoi`` parser's subparsers."""
    p = sub.add_parser("fbx-import", help="another program's hand animation (FBX) as a recording",
                       description="Read a hand animation from an FBX file with Blender's importer, find the "
                                   "hand's bones (Rigify, Mixamo or Unreal names, or a mapping), fit the hand's "
                                   "anatomy to the rig's rest pose and write every frame's segment poses, "
                                   "keypoints and joint angles as a recording (and the object's poses when the "
                                   "FBX carries an animated object), usable by 'hoi prior build' and 'hoi "
                                   "train' like a tracked sequence.")
    p.add_argument("input", metavar="IN.fbx")
    p.add_argument("-o", "--output", metavar="OUT.mcap", required=True)
    p.add_argument("--mapping", metavar="MAP.json",
                   help="bone mapping: a JSON object {\"palm\": \"<bone>\", \"thumb_mc\": ..., \"little_dp\": ...} "
                        "from our 16 segment names to the rig's bone names (left-out segments: the presets)")
    p.add_argument("--side", choices=SIDES, default="auto",
                   help="which hand (auto: the only one; both: two recordings OUT_right.mcap, OUT_left.mcap)")
    p.add_argument("--armature", metavar="NAME", help="the armature, when several carry a hand")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--object", metavar="NAME", help="the animated object to record (default: the only one)")
    group.add_argument("--no-object", action="store_true", help="record no object pose")
    p.add_argument("--rectify", action="store_true",
                   help="fit the anatomy with Hamilton & Dunsmuir's phalanx proportions (moves the joints off "
                        "the rig's)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.add_argument("-v", "--verbose", action="store_true", help="show Blender's own output")
    p.set_defaults(func=cmd_fbx_import)
