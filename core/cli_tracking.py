"""``hoi`` subcommands of hand tracking (thesis chapter 4): track, eval."""

from __future__ import annotations

import sys
from pathlib import Path

from .errors import FileFormatError, InvalidInputError
from .jobs import Progress, drive


def parse_frames(text: str | None) -> tuple[int, int | None]:
    """``A:B`` (either side may be empty) -> (start, stop); stop exclusive, None = to the end."""
    if not text:
        return 0, None
    first, sep, last = text.partition(":")
    try:
        start = int(first) if first.strip() else 0
        stop = int(last) if sep and last.strip() else (None if sep else start + 1)
    except ValueError:
        raise InvalidInputError(f"--frames {text!r}: expected A:B with whole numbers, e.g. 0:100") from None
    if start < 0 or (stop is not None and stop <= start):
        raise InvalidInputError(f"--frames {text!r}: expected 0 <= A < B")
    return start, stop


def _exists(path: str, what: str) -> None:
    if not Path(path).is_file():
        raise FileFormatError(f"{path}: {what} not found")


def cmd_track(args) -> int:
    from .handtracking import HandTrackSettings, read_init_keypoints, read_resume, track_recording

    _exists(args.recording, "recording")
    if not args.output.lower().endswith(".mcap"):
        raise InvalidInputError(f"{args.output}: choose a .mcap file name for the tracking result")
    start, stop = parse_frames(args.frames)
    if args.init and args.resume:
        raise InvalidInputError("--init starts from keypoints, --resume from an earlier track's poses: give one")
    init = read_init_keypoints(args.init) if args.init else None
    resume = None
    if args.resume:
        _exists(args.resume, "tracking result to resume from")
        if Path(args.resume).resolve() == Path(args.output).resolve():
            raise InvalidInputError(f"{args.output}: would overwrite the track it resumes from; choose "
                                    f"another -o")
        resume = read_resume(args.resume, args.recording, start)
    options = {"stride": args.stride}
    if args.samples is not None:
        # the user's N holds on every frame, those where the prior acts too
        options["samples"] = options["prior_samples"] = args.samples
    if args.passes is not None:
        options["passes"] = args.passes
    if args.smooth is not None:
        options["smooth_frames"] = args.smooth
    if args.levels is not None:
        options["levels"] = args.levels
    if args.sigma_obs is not None:
        options["sigma_obs"] = args.sigma_obs / 1000.0
    if args.broadness == "fit":
        options["fit_broadness"] = True
    elif args.broadness is not None:
        try:
            options["broadness_scale"] = float(args.broadness)
        except ValueError:
            raise InvalidInputError(f"--broadness {args.broadness!r}: give a factor (e.g. 1.0) or \"fit\"") from None
    if args.prior_min_sigma is not None:
        if not args.prior:
            raise InvalidInputError("--prior-min-sigma widens the kernels of --prior; give --prior PRIOR.npz too")
        options["prior_min_sigma"] = args.prior_min_sigma / 1000.0
    settings = HandTrackSettings(**options)
    prior = load_tracking_prior(args.prior, args.recording, args.mesh, args.correspondences) if args.prior else None
    if args.object and not args.prior:
        raise InvalidInputError("--object gives the object's poses for --prior; give --prior PRIOR.npz too")
    if args.object:
        _exists(args.object, "object tracking result")
    result = drive(track_recording(args.recording, settings, init, start, stop, out_path=args.output,
                                   prior=prior, object_path=args.object, resume=resume),
                   None if args.quiet else Progress("track"))
    seconds = sum(result.seconds) / max(len(result.seconds), 1)
    gaps = result.gaps()
    print(f"{len(result)} frames tracked ({seconds:.2f} s per frame), mean gap between adjacent "
          f"segments {1e3 * gaps.mean():.2f} mm -> {args.output}")
    if args.broadness == "fit":
        print(f"the fingers' primitives are {result.broadness:.2f} times as broad as thick (fitted to the "
              f"first frame)" if result.broadness is not None else
              "too little of the hand was seen on the first frame to fit the primitives' broadness: "
              "the default ratio (1.1) was used")
    if prior is not None:
        print(f"the prior acted on {sum(result.prior_used)} of {len(result)} frames (those where the "
              f"hand is near a grasp it has seen), with {settings.prior_samples} samples a segment there")
        narrow = prior.sigma < settings.prior_min_sigma
        if narrow.any():
            print(f"{int(narrow.sum())} of the prior's 16 kernels ({1e3 * prior.sigma.min():.1f} mm and up) were "
                  f"widened to {1e3 * settings.prior_min_sigma:.0f} mm while tracking, as a prior from tracked "
                  f"frames has (--prior-min-sigma)")
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return 0


def load_tracking_prior(prior_path, recording_path, mesh_path=None, pairs_path=None):
    """The prior of ``hoi track --prior``: loaded, and warped onto the tracked object when
    correspondences are given (its mesh: ``mesh_path`` or the recording's "object.ply")."""
    from .prior import HandPrior
    from .recording import open_recording
    from .scanning import read_mesh
    from .warp import MeshWarp, check_object_mesh, read_correspondences

    _exists(prior_path, "prior")
    prior = HandPrior.load(prior_path)
    if pairs_path is None:
        if mesh_path is not None:
            raise InvalidInputError("--mesh names the tracked object's mesh for warping the prior; "
                                    "give --correspondences PAIRS.json too")
        return prior
    _exists(pairs_path, "correspondence file")
    if mesh_path is not None:
        vertices, faces = read_mesh(mesh_path)
        what = str(mesh_path)
    else:
        with open_recording(recording_path) as recording:
            mesh = recording.object_mesh()
        if mesh is None:
            raise InvalidInputError(f"{recording_path}: carries no object mesh (attachment object.ply) to "
                                    f"warp the prior onto; give the tracked object's mesh with --mesh MESH.ply")
        vertices, faces = mesh
        what = f"{recording_path} (object.ply)"
    check_object_mesh(vertices, faces, what)
    warp = MeshWarp.fit(prior.mesh_vertices, prior.mesh_faces, vertices, faces, read_correspondences(pairs_path))
    return prior.warped(warp)


def cmd_eval(args) -> int:
    from .handmetrics import THESIS_FIST_MM, THESIS_GAP_MM, ErrorSummary, plot_frame_errors
    from .handtracking import evaluate_track

    _exists(args.track, "tracking result")
    _exists(args.truth, "ground-truth recording")
    evaluation = evaluate_track(args.track, args.truth)
    summary = ErrorSummary.of(evaluation.errors).millimetres()
    print(f"frame error over {len(evaluation.errors)} frames (thesis 4.4.1: mean distance of each "
          f"segment's two end points, averaged over the 16 segments), millimetres:")
    print(f"  {'':8s}{'ours':>8s}{'thesis fist':>13s}")
    for key in ("mean", "median", "min", "max"):
        print(f"  {key:8s}{summary[key]:8.2f}{THESIS_FIST_MM[key]:13.2f}")
    if evaluation.gaps is not None:
        print(f"  mean gap between adjacent segments {1e3 * evaluation.gaps.mean():.2f} mm "
              f"(thesis {THESIS_GAP_MM:.2f} mm)")
    plot = args.plot or str(Path(args.track).with_suffix("")) + "_error.png"
    plot_frame_errors(evaluation.errors, plot, title=f"Frame error: {Path(args.track).name}",
                      frames=evaluation.frames, reference_mm=THESIS_FIST_MM if args.thesis_lines else None)
    print(f"per-frame error curve -> {plot}")
    return 0


def add_commands(sub) -> None:
    """Add this module's subcommands to the ``hoi`` parser's subparsers."""
    p = sub.add_parser("track", help="track the hand in a recording (thesis chapter 4)",
                       description="Hand tracking (thesis 4.2-4.3): 16 local segment trackers, "
                                   "rendered model patches against the depth through an extended "
                                   "distance transform, an occlusion model, belief propagation over "
                                   "the hand tree, hierarchical sampling. Initialised from the first "
                                   "frame's /hand/keypoints or --init, or going on from an earlier "
                                   "track with --resume. Writes /hand/segments, "
                                   "/hand/keypoints, /hand/joints and /hand/tracking per frame.")
    p.add_argument("recording", metavar="REC.mcap")
    p.add_argument("-o", "--output", metavar="TRACK.mcap", required=True)
    p.add_argument("--init", metavar="KEYPOINTS.json",
                   help="the 21 keypoints of the first tracked frame (list of [x, y, z], metres, camera "
                        "frame, hand-model.md order); default: the recording's /hand/keypoints")
    p.add_argument("--frames", metavar="A:B", help="track frames A to B-1 (default: all)")
    p.add_argument("--resume", metavar="TRACK.mcap",
                   help="go on from an earlier tracking result (hoi track's output, maybe corrected): "
                        "its hand and its poses on the two frames before --frames' start, instead of "
                        "keypoints; the new result holds the frames tracked now")
    p.add_argument("--samples", type=int, default=None,
                   help="samples per segment and level (default 64; 128 on the frames where --prior acts)")
    p.add_argument("--levels", type=int, default=None,
                   help="hierarchy levels per frame (default 15; the thesis uses 10)")
    p.add_argument("--stride", type=int, default=1, help="pixel stride of the model patches (default 1)")
    p.add_argument("--passes", type=int, choices=(1, 2), default=None,
                   help="2: a second pass back over the frames, each predicted from the middle of its "
                        "neighbours (less lag and jitter on fast motion, about 1.5 times the time); default 1")
    p.add_argument("--smooth", type=float, default=None, metavar="FRAMES",
                   help="smooth the tracked motion over time, a Gaussian of this many frames' standard "
                        "deviation (default 1; 0: the poses as estimated)")
    p.add_argument("--sigma-obs", type=float, default=None, metavar="MM",
                   help="accuracy of the range data in mm (the likelihood's sigma_obs)")
    p.add_argument("--broadness", default=None, metavar="FACTOR|fit",
                   help="the fingers' primitives' side-to-side radius over their front-to-back one "
                        "(default 1.1), or \"fit\": chosen from the first frame's data")
    p.add_argument("--prior", metavar="PRIOR.npz",
                   help="track with an object-dependent hand pose prior (hoi prior build; thesis 5.5: "
                        "its density, contact attraction and intersection terms): it needs the object's "
                        "pose in every frame")
    p.add_argument("--prior-min-sigma", type=float, default=None, metavar="MM",
                   help="with --prior: its kernels are at least this wide while tracking (default 15 mm, "
                        "about the narrowest a prior from tracked frames has; a prior from one clean "
                        "sequence is narrower and would overrule the tracked fingers)")
    p.add_argument("--object", metavar="OBJECT.mcap",
                   help="the object's poses for --prior (hoi track-object); default: the recording's "
                        "own /object/pose")
    p.add_argument("--correspondences", metavar="PAIRS.json",
                   help="warp the prior onto the tracked object first (hoi.correspondences: prior's "
                        "mesh -> tracked object's mesh)")
    p.add_argument("--mesh", metavar="MESH.ply",
                   help="the tracked object's mesh for --correspondences (default: the recording's "
                        "object.ply)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress")
    p.set_defaults(func=cmd_track)

    p = sub.add_parser("eval", help="tracking error against ground truth (thesis 4.4.1)",
                       description="Compare a tracking result with a ground-truth recording (frames "
                                   "paired by timestamp): the error of a segment is the mean distance "
                                   "of its two end points, the frame error the mean over the 16 "
                                   "segments. Prints mean, median, min and max and writes the "
                                   "per-frame curve as a PNG (like thesis figure 4.10).")
    p.add_argument("track", metavar="TRACK.mcap")
    p.add_argument("truth", metavar="GT.mcap")
    p.add_argument("--plot", metavar="PNG", help="where to write the curve (default TRACK_error.png)")
    p.add_argument("--thesis-lines", action="store_true",
                   help="draw the thesis's fist-sequence mean and median for comparison")
    p.set_defaults(func=cmd_eval)
