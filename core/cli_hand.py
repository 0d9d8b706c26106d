"""``hoi`` subcommands about the hand model: anatomy, fit-anatomy, hand-mesh."""

from __future__ import annotations

import json
from pathlib import Path

from .cli_common import read_json, write_text_atomically
from .errors import ExportError, FileFormatError


def _load_anatomy(args):
    """The anatomy the options name: a file (--anatomy), else a preset and scale."""
    from .anatomy import Anatomy, default_anatomy

    if getattr(args, "anatomy", None):
        anatomy = Anatomy.from_dict(read_json(args.anatomy), source=args.anatomy)
        if args.side and anatomy.side != args.side:
            anatomy = anatomy.mirrored()
        return anatomy
    return default_anatomy(args.side or "right", args.preset, args.scale)


def _lengths_table(anatomy) -> str:
    from .handmodel import SEGMENT_NAMES

    rows = [f"{'segment':<10} {'length mm':>9} {'thickness mm':>12}"]
    for name, length, thickness in zip(SEGMENT_NAMES, anatomy.segment_lengths, anatomy.thickness):
        rows.append(f"{name:<10} {length * 1000:9.1f} {thickness * 1000:12.1f}")
    return "\n".join(rows)


def cmd_anatomy(args) -> int:
    anatomy = _load_anatomy(args)
    text = json.dumps(anatomy.to_dict(), indent=1)
    if args.output:
        write_text_atomically(args.output, text + "\n")
        print(f"{anatomy.side} hand, hand length {anatomy.hand_length * 1000:.1f} mm -> {args.output}")
        print(_lengths_table(anatomy))
    else:
        print(text)
    return 0


def cmd_fit_anatomy(args) -> int:
    from .fitting import fit_anatomy
    from .handmodel import KEYPOINT_NAMES

    data = read_json(args.keypoints)
    keypoints = data.get("keypoints") if isinstance(data, dict) else data
    if keypoints is None:
        raise FileFormatError(f"{args.keypoints}: expected a list of 21 [x, y, z] or {{\"keypoints\": [...]}}")
    side = args.side or (data.get("hand_side", "right") if isinstance(data, dict) else "right")
    fit = fit_anatomy(keypoints, side, rectify=not args.no_rectify, source=args.keypoints)
    out = fit.anatomy.to_dict()
    write_text_atomically(args.output, json.dumps(out, indent=1) + "\n")
    print(f"fitted a {side} hand, hand length {fit.anatomy.hand_length * 1000:.1f} mm -> {args.output}")
    moved = [(KEYPOINT_NAMES[i], r) for i, r in enumerate(fit.residual) if r > 1e-4]
    if moved:
        print("rectification (Hamilton & Dunsmuir proportions) moved these keypoints:")
        for name, r in moved:
            print(f"  {name:<12} {r * 1000:6.2f} mm")
    print(_lengths_table(fit.anatomy))
    return 0


def cmd_hand_mesh(args) -> int:
    from .handmesh import hand_mesh

    anatomy = _load_anatomy(args)
    mesh = hand_mesh(anatomy)
    suffix = Path(args.output).suffix.lower()
    if suffix not in (".ply", ".obj", ".stl", ".glb"):
        raise ExportError(f"{args.output}: choose a .ply, .obj, .stl or .glb file name")
    if not Path(args.output).parent.is_dir():
        raise ExportError(f"{args.output}: the folder does not exist; create it or choose another path")
    try:
        mesh.to_trimesh().export(args.output)
    except OSError as exc:
        raise ExportError(f"{args.output}: cannot be written ({exc.strerror})") from None
    print(f"{anatomy.side} hand mesh, {len(mesh.vertices)} vertices, {len(mesh.faces)} faces "
          f"(rest pose, metres, palm frame) -> {args.output}")
    return 0


def _hand_options(p, allow_file=True) -> None:
    from .anatomy import ANATOMY_PRESETS

    p.add_argument("--side", choices=("right", "left"), help="which hand (default: right)")
    p.add_argument("--preset", choices=sorted(ANATOMY_PRESETS), default="average",
                   help="anatomy preset by hand length (default: average, 187 mm)")
    p.add_argument("--scale", type=float, default=1.0, help="overall scale of the preset (default 1)")
    if allow_file:
        p.add_argument("--anatomy", metavar="ANATOMY.json", help="an anatomy file instead of a preset")


def add_commands(sub) -> None:
    """Add this module's subcommands to the ``hoi`` parser's subparsers."""
    p = sub.add_parser("anatomy", help="write a hand anatomy (rest keypoints, thickness) as JSON",
                       description="Write the default anatomy of a preset as JSON (stdout, or -o FILE).")
    _hand_options(p, allow_file=False)
    p.add_argument("-o", "--output", metavar="ANATOMY.json")
    p.set_defaults(func=cmd_anatomy)

    p = sub.add_parser("fit-anatomy", help="fit an anatomy to 21 keypoints of one frame",
                       description="Fit an anatomy to 21 keypoints (metres, hand-model.md order), "
                                   "rectified by Hamilton & Dunsmuir's phalanx proportions (thesis 4.2.2).")
    p.add_argument("keypoints", metavar="KEYPOINTS.json")
    p.add_argument("--side", choices=("right", "left"))
    p.add_argument("--no-rectify", action="store_true", help="keep the measured phalanx lengths")
    p.add_argument("-o", "--output", metavar="ANATOMY.json", required=True)
    p.set_defaults(func=cmd_fit_anatomy)

    p = sub.add_parser("hand-mesh", help="write the synthetic hand's skinned mesh in its rest pose",
                       description="Write the procedural hand mesh of an anatomy (PLY, OBJ, STL or GLB).")
    _hand_options(p)
    p.add_argument("-o", "--output", metavar="MESH.ply", required=True)
    p.set_defaults(func=cmd_hand_mesh)
