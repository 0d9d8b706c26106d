"""Regenerate the sample recordings in ``sample_scenes/recordings/`` (issue 3, item 7).

Each sample is a synthetic capture made by ``hoi synth-capture``; beside each
``NAME.mcap`` lies ``NAME.cmd``, its exact command line (run from the
repository's root), and ``README.md`` lists them all with their sizes. The
samples must stay under 10 MB in all, which sets their frame counts.

    .venv/bin/python sample_scenes/make_recordings.py            # write them all
    .venv/bin/python sample_scenes/make_recordings.py fist cup   # only these
    .venv/bin/python sample_scenes/make_recordings.py --check    # regenerate into a temporary
                                                                 # folder, compare decoded frames
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUT = ROOT / "sample_scenes" / "recordings"
LIMIT_BYTES = 10_000_000

#: name -> (the options of ``hoi synth-capture`` after the scenario, why these)
SAMPLES = {
    "fist": ("fist --frames 160 --seed 0 --resolution 320x240 --noise default",
             "the whole 160-frame fist sequence (thesis figure 4.9)"),
    "cup": ("cup --frames 180 --seed 0 --resolution 320x240 --noise default --cup cup_big --color blue",
            "approach, grasp the big (blue) cup's handle, lift, put back, release (figure 4.15)"),
    "phone": ("phone --frames 240 --seed 0 --resolution 320x240 --noise default --color green",
              "the (green) clamshell phone: open with the thumb, dial, close (figure 6.13); "
              "240 frames instead of the scenario's 300 (the same script, a little faster) "
              "to keep the samples under 10 MB"),
    "camera": ("camera --frames 150 --seed 0 --resolution 320x240 --noise default",
               "press the button, the lens emerges after a delay, twice (figures 6.5, 6.6)"),
}


def command_line(name: str) -> str:
    options, _ = SAMPLES[name]
    return f"hoi synth-capture {options} -o sample_scenes/recordings/{name}.mcap"


def make(name: str, out_dir: Path, quiet: bool = False):
    """Run the sample's command line (through the CLI's own parser) with the output in ``out_dir``."""
    from core.cli import build_parser
    from core.cli_synth import Progress, drive, synth_job

    words = shlex.split(command_line(name))
    args = build_parser().parse_args(words[1:])
    args.output = str(out_dir / f"{name}.mcap")
    return drive(synth_job(args), None if quiet else Progress(f"sample {name}"))


def same_frames(a: Path, b: Path) -> str | None:
    """None when the two recordings decode to the same frames, else what differs."""
    import numpy as np

    from core.recording import open_recording

    with open_recording(a) as ra, open_recording(b) as rb:
        if ra.frame_count != rb.frame_count:
            return f"{ra.frame_count} frames against {rb.frame_count}"
        for fa, fb in zip(ra.iter_frames(), rb.iter_frames()):
            for field in ("timestamp_ns", "depth", "color", "object_pose", "hand_segments", "hand_keypoints"):
                x, y = getattr(fa, field), getattr(fb, field)
                if (x is None) != (y is None) or (x is not None and not np.array_equal(x, y, equal_nan=True)):
                    return f"frame {fa.index}: {field} differs"
            for field in ("articulation", "hand_joints"):
                if getattr(fa, field) != getattr(fb, field):
                    return f"frame {fa.index}: {field} differs"
    return None


def write_readme(results: dict) -> None:
    lines = ["# Sample recordings", "",
             "Synthetic captures with exact ground truth, made by `hoi synth-capture` (320x240, the",
             "Kinect-like camera of `core/synth.py`, the default sensor model of `core/sensor.py`).",
             "Each `NAME.cmd` holds the command line that makes `NAME.mcap` (run it from the",
             "repository's root); `sample_scenes/make_recordings.py` regenerates them all and",
             "`--check` verifies that they are reproduced frame by frame.", "",
             "| sample | frames | size | what | command |", "|---|---|---|---|---|"]
    total = 0
    for name in SAMPLES:
        path = OUT / f"{name}.mcap"
        if not path.exists():
            continue
        size = path.stat().st_size
        total += size
        frames = results.get(name)
        if frames is None:
            from core.recording import open_recording

            with open_recording(path) as rec:
                frames = rec.frame_count
        lines.append(f"| `{name}.mcap` | {frames} | {size / 1e6:.2f} MB | {SAMPLES[name][1]} | "
                     f"`{command_line(name)}` |")
    lines += ["", f"In all {total / 1e6:.2f} MB (the limit: 10 MB). The samples follow the scenario",
              "scripts of `core/scenarios.py`: when a script changes, run this script again.", ""]
    (OUT / "README.md").write_text("\n".join(lines))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"samples to make (default all: {', '.join(SAMPLES)})")
    parser.add_argument("--check", action="store_true",
                        help="regenerate into a temporary folder and compare with the committed files")
    parser.add_argument("-q", "--quiet", action="store_true")
    args = parser.parse_args(argv)
    names = args.names or list(SAMPLES)
    unknown = [n for n in names if n not in SAMPLES]
    if unknown:
        parser.error(f"unknown sample {unknown[0]!r}; choose from {', '.join(SAMPLES)}")
    from core.errors import HoiError

    try:
        if args.check:
            failures = 0
            with tempfile.TemporaryDirectory(prefix="hoi-samples-") as tmp:
                for name in names:
                    make(name, Path(tmp), args.quiet)
                    problem = same_frames(Path(tmp) / f"{name}.mcap", OUT / f"{name}.mcap")
                    print(f"{name}: {'reproduced' if problem is None else 'DIFFERS: ' + problem}")
                    failures += problem is not None
            return 1 if failures else 0
        OUT.mkdir(parents=True, exist_ok=True)
        results = {}
        for name in names:
            summary = make(name, OUT, args.quiet)
            (OUT / f"{name}.cmd").write_text(
                f"# {SAMPLES[name][1]}; run from the repository's root\n{command_line(name)}\n")
            results[name] = summary.frames
            print(f"{name}: {summary.frames} frames, {summary.bytes / 1e6:.2f} MB")
        write_readme(results)
    except HoiError as exc:
        print(f"make_recordings: error: {exc}", file=sys.stderr)
        return 2
    total = sum(p.stat().st_size for p in OUT.glob("*.mcap"))
    print(f"samples in all: {total / 1e6:.2f} MB (limit {LIMIT_BYTES / 1e6:.2f} MB)")
    return 0 if total <= LIMIT_BYTES else 1


if __name__ == "__main__":
    sys.exit(main())
