"""``hoi train``: train an object for hand animation synthesis (thesis 6.2).

``hoi train TRACK.mcap... [--object OBJECT.mcap...] [--mesh MESH.ply] -o MODEL.hoimodel [--plots DIR]
[--frames A:B] [--single-state] [--scans] [--name NAME] [-q]``
"""

from __future__ import annotations

from pathlib import Path

from .errors import FileFormatError, InvalidInputError


def cmd_train(args) -> int:
    from .animation import MODEL_SUFFIX, iter_train_object, plot_training
    from .cli_tracking import parse_frames
    from .scanning import read_mesh

    if not args.output.lower().endswith(MODEL_SUFFIX):
        raise InvalidInputError(f"{args.output}: choose a {MODEL_SUFFIX} file name for the object model")
    out_folder = Path(args.output).parent
    if str(out_folder) and not out_folder.is_dir():
        raise InvalidInputError(f"{args.output}: folder {out_folder} does not exist; create it or choose another path")
    for path in args.recordings:
        if not Path(path).is_file():
            raise FileFormatError(f"{path}: recording not found")
    for path in args.object or ():
        if not Path(path).is_file():
            raise FileFormatError(f"{path}: object recording not found")
    if args.object is not None and len(args.object) != len(args.recordings):
        raise InvalidInputError(f"{len(args.object)} --object recordings for {len(args.recordings)} hand "
                                "recordings; give one --object per TRACK.mcap, in the same order")
    if args.plots:
        plots = Path(args.plots)
        if not plots.is_dir() and not plots.parent.is_dir():
            raise InvalidInputError(f"--plots {args.plots}: its folder {plots.parent} does not exist; create it first")
    mesh = read_mesh(args.mesh) if args.mesh else None
    frames = parse_frames(args.frames) if args.frames else None
    job = iter_train_object(args.recordings, object_paths=args.object, mesh=mesh, name=args.name, frames=frames,
                            single_state=args.single_state, scans=True if args.scans else None)
    from .jobs import Progress, drive

    model = drive(job, None if args.quiet else Progress("hoi train", unit=None))
    model.save(args.output)
    print(f"{model.name}: {len(model.states)} states ({', '.join(s.name for s in model.states)}), "
          f"{len(model.transitions)} transitions from {len(model.sources)} demonstrations -> {args.output}")
    if args.plots:
        for p in plot_training(model, args.plots):
            print(f"  plot {p}")
    return 0


def add_commands(sub) -> None:
    """Add ``hoi train`` to the ``hoi`` parser's subparsers."""
    p = sub.add_parser("train", help="train an object for hand animation (thesis 6.2)",
                       description="Learn an object's states and transitions, the hand's transitions "
                                   "relative to them (delays like the camera's lens), the observed hand "
                                   "poses per state (a prior) and the observed hand transitions to replay, "
                                   "from recordings with /hand/segments ('hoi track') and /object/pose "
                                   "(ground truth, or 'hoi track-object' given with --object). States come "
                                   "from /object/articulation where the recording has it, else from the "
                                   "object's motion (still / moving).")
    p.add_argument("recordings", nargs="+", metavar="TRACK.mcap")
    p.add_argument("--object", action="append", metavar="OBJECT.mcap",
                   help="the object's poses ('hoi track-object' result) for a hand recording without "
                        "/object/pose; once per TRACK.mcap, in the same order")
    p.add_argument("--mesh", metavar="MESH.ply",
                   help="the object's mesh (object frame, metres); default the recording's object.ply")
    p.add_argument("-o", "--output", metavar="MODEL.hoimodel", required=True)
    p.add_argument("--plots", metavar="DIR",
                   help="write PNGs: per state the observed hand poses (fig. 6.9); per recording the distance "
                        "matrix and column deviation (fig. 6.4) or the object speed, the hand states (fig. 6.6)")
    p.add_argument("--frames", metavar="A:B", help="use frames A to B-1 of every recording")
    p.add_argument("--single-state", action="store_true",
                   help="allow a model with one state when no transition is found (e.g. a pestle from one frame)")
    p.add_argument("--scans", action="store_true",
                   help="compute the distance matrix of the scans (eq. 6.1) also without articulation values")
    p.add_argument("--name", help="the object's name (default: the first recording's name)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_train)
