"""``hoi synth-capture``: a synthetic capture of a scripted scenario, with ground truth."""

from __future__ import annotations

from .errors import InvalidInputError
from .jobs import Progress, drive

SCENARIO_CHOICES = ("fist", "occlusion", "cup", "phone", "camera", "pestle")
CUP_CHOICES = ("cup_big", "cup_medium", "cup_tiny")


def _anatomy(args):
    if args.anatomy is None:
        return None
    from .anatomy import Anatomy
    from .cli_common import read_json

    return Anatomy.from_dict(read_json(args.anatomy), source=args.anatomy)


def synth_job(args, **extra):
    """The ``synth_capture`` job that parsed ``hoi synth-capture`` arguments describe.

    extra : further keywords of synth_capture (e.g. ``stop=`` to render the first frames only).
    """
    from .synth import parse_resolution, synth_capture

    # integer options are parsed here, with messages that name the range (argparse's would not)
    frames = None if args.frames is None else _int_in("--frames", 1)(args.frames)
    seed = _int_in("--seed", 0)(args.seed)
    level = _int_in("--occlusion-level", 0, 6)(args.occlusion_level)
    person = None if args.person is None else _int_in("--person", 0)(args.person)
    resolution = parse_resolution(args.resolution)
    if args.anatomy is not None and person is not None:
        raise InvalidInputError("give --anatomy or --person, not both")
    if args.cup and args.scenario != "cup":
        raise InvalidInputError(f"--cup applies to the cup scenario, not {args.scenario!r}")
    if args.color and args.scenario not in ("cup", "phone", "camera"):
        raise InvalidInputError(f"--color applies to the cup, phone and camera scenarios, not {args.scenario!r}")
    options = {key: value for key, value in (("cup", args.cup), ("color", args.color)) if value} or None
    return synth_capture(args.scenario, args.output, frames=frames, seed=seed, resolution=resolution,
                         noise=args.noise, occlusion_level=level, anatomy=_anatomy(args), person=person,
                         options=options, **extra)


def cmd_synth_capture(args) -> int:
    job = synth_job(args)
    summary = drive(job, None if args.quiet else Progress("synth-capture"))
    w, h = summary.resolution
    print(f"{summary.scenario}: {summary.frames} frames at {w}x{h}, {summary.frames / summary.fps:.2f} s "
          f"of capture ({summary.fps:g} fps), {summary.bytes / 1e6:.2f} MB -> {summary.path}")
    print(f"{summary.frames_per_second:.1f} frames/s ({summary.seconds:.1f} s in all, set-up included); "
          f"{100 * summary.missing_fraction:.1f}% of the surface pixels without depth (sensor model)")
    return 0


def _int_in(name, lo, hi=None):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise InvalidInputError(f"{name} {text!r}: expected an integer") from None
        if value < lo or (hi is not None and value > hi):
            bounds = f"{lo}..{hi}" if hi is not None else f">= {lo}"
            raise InvalidInputError(f"{name} {value}: must be {bounds}")
        return value
    return parse


def add_commands(sub) -> None:
    """Add ``synth-capture`` to the ``hoi`` parser's subparsers."""
    p = sub.add_parser(
        "synth-capture", help="render a scripted scenario into a recording with ground truth",
        description="Render the skinned synthetic hand (and object) of a scripted scenario with a "
                    "Kinect-like camera (fx = fy = 525 px at 640x480) and a sensor model into an MCAP "
                    "recording with ground truth (thesis 3.5.2).")
    p.add_argument("scenario", metavar="SCENARIO",
                   help=f"one of {', '.join(SCENARIO_CHOICES)}")
    p.add_argument("-o", "--output", metavar="OUT.mcap", required=True)
    p.add_argument("--frames", type=str, default=None, metavar="N",
                   help="number of frames (the scenario's timeline scales; default: its own length)")
    p.add_argument("--seed", type=str, default="0", metavar="S", help="seed of motion details, skin and noise")
    p.add_argument("--resolution", default="320x240", metavar="WxH", help="320x240 (default) or 640x480")
    p.add_argument("--noise", default="default", metavar="SPEC",
                   help="sensor model: a preset (default, none, clean, high) then key=value overrides, "
                        "e.g. 'default,noise_mm=2,motion_artefacts=off' (see core/sensor.py)")
    p.add_argument("--occlusion-level", type=str, default="0", metavar="0..6",
                   help="occluder over the fingers: occlusion scenario 0 none .. 6 full; cup scenario 1-3 "
                        "(the fingers in the handle: 1 middle distal phalanx, 2 both distal, 3 also middle phalanges)")
    p.add_argument("--anatomy", metavar="ANATOMY.json", help="the hand's anatomy (hoi anatomy, fit-anatomy)")
    p.add_argument("--person", type=str, default=None, metavar="K",
                   help="person K's hand (core.scenarios.persons; 0 the average hand)")
    p.add_argument("--cup", choices=CUP_CHOICES, help="which cup the cup scenario uses (default cup_big)")
    p.add_argument("--color", metavar="NAME", help="colour of the object (core.objects palette: red, green, "
                                                  "blue, brown, ...), e.g. for skin segmentation tests")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_synth_capture)
