"""``hoi`` subcommands about recordings: info."""

from __future__ import annotations

import json
import warnings


def _describe(rec, checked: bool) -> dict:
    """What ``hoi info`` shows, as plain data."""
    cal = rec.calibration
    return {
        "file": rec.path,
        "frames": rec.frame_count,
        "duration_s": rec.duration_s,
        "fps": rec.fps,
        "first_timestamp_ns": int(rec.timestamps_ns[0]) if rec.frame_count else None,
        "resolution": list(rec.resolution),
        "intrinsics": {"fx": cal.fx, "fy": cal.fy, "cx": cal.cx, "cy": cal.cy},
        "distortion": {"model": cal.distortion_model, "coefficients": cal.distortion.tolist()},
        "channels": [{"topic": topic, "schema": rec.schemas.get(topic, "?"), "messages": count}
                     for topic, count in rec.channels.items()],
        "ground_truth": rec.ground_truth,
        "hand_side": rec.hand_side,
        "source": rec.source,
        "attachments": [{"name": n, "media_type": m, "bytes": b} for n, m, b in rec.attachments],
        "indexed": rec.indexed,
        "every_frame_checked": checked,
        "problems": list(rec.warnings),
    }


def _text(info: dict) -> str:
    k = info["intrinsics"]
    d = info["distortion"]
    rows = [info["file"]]

    def row(name, value):
        rows.append(f"  {name:<13}{value}".rstrip())

    row("frames", info["frames"])
    row("duration", f"{info['duration_s']:.3f} s" + (f" at {info['fps']:.2f} fps" if info["fps"] else ""))
    row("resolution", "{} x {} pixels".format(*info["resolution"]))
    row("intrinsics", f"fx {k['fx']:.3f}  fy {k['fy']:.3f}  cx {k['cx']:.3f}  cy {k['cy']:.3f} (pixels)")
    row("distortion", f"{d['model'] or 'unnamed'} {d['coefficients']}" if d["coefficients"] else "none")
    row("hand side", info["hand_side"])
    row("ground truth", "yes" if info["ground_truth"] else "no")
    row("source", info["source"] or "(not given)")
    row("channels", "")
    width = max(len(c["topic"]) for c in info["channels"])
    for c in info["channels"]:
        rows.append(f"    {c['topic']:<{width}}  {c['schema']:<27} {c['messages']:>7}")
    if info["attachments"]:
        row("attachments", ", ".join(f"{a['name']} ({a['media_type']}, {a['bytes']} bytes)"
                                     for a in info["attachments"]))
    else:
        row("attachments", "none")
    if info["problems"]:
        row("problems", "")
        rows += [f"    warning: {p}" for p in info["problems"]]
    else:
        row("problems", "none found" + ("" if info["every_frame_checked"]
                                         else " (frames not checked: --quick)"))
    if info["every_frame_checked"]:
        row("checked", "every frame decoded: CRCs, encodings, image sizes, timestamps")
    return "\n".join(rows)


def cmd_info(args) -> int:
    from .recording import open_recording

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # they are printed below, from rec.warnings
        with open_recording(args.recording) as rec:
            if not args.quick:
                for _ in rec.verify():
                    pass
            info = _describe(rec, checked=not args.quick)
    print(json.dumps(info, indent=1) if args.json else _text(info))
    return 0


def add_commands(sub) -> None:
    """Add this module's subcommands to the ``hoi`` parser's subparsers."""
    p = sub.add_parser("info", help="describe a recording (.mcap) and check every frame",
                       description="Print a recording's frames, duration, resolution, intrinsics, "
                                   "channels with message counts, ground truth, hand side, source, "
                                   "attachments and any problem found. Every frame is decoded as a "
                                   "check (CRCs, encodings, sizes, timestamps) unless --quick.")
    p.add_argument("recording", metavar="REC.mcap")
    p.add_argument("--quick", action="store_true",
                   help="read the index and frame 0 only; do not decode every frame")
    p.add_argument("--json", action="store_true", help="print the description as JSON")
    p.set_defaults(func=cmd_info)
