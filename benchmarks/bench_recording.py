"""Benchmark: recordings stream (core.recording, issue 3).

Issue 3 asks that reading streams: the peak memory of ``hoi info`` on a
600-frame 640x480 recording is at most 1.5x that on 60 frames. Both files are
written here, in a temporary folder, with plausible content: depth of a tilted
table plane with a moving bump (a hand-sized sphere) and 1.5 mm noise, holes
at the border, and a smooth color image with sensor noise. Each reading
figure is a fresh Python process, whose ``VmHWM`` (Linux's high-water mark of
its resident memory) is its peak: ``hoi info`` (which decodes every frame as a check), ``hoi info
--quick`` (index and frame 0), and iterating every frame with
``Recording.iter_frames``. Also measured: write and read throughput, and the
time of one random ``Recording.frame(i)``.
"""

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import ROOT, bench_main, run_python  # noqa: E402

sys.path.insert(0, str(ROOT))

from core.recording import CHUNK_CACHE  # noqa: E402

WIDTH, HEIGHT = 640, 480
COUNTS = (60, 600)
GOAL_RATIO = 1.5

CHILD = r"""
import contextlib, io, json, resource, sys, time
sys.path.insert(0, {root!r})
mode, path = {mode!r}, {path!r}
def rss():
    # the peak resident memory of this process's own address space (VmHWM): ru_maxrss would
    # also count the parent's memory that a forked child held until its exec
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
from core import cli
from core.recording import _pb, open_recording
import mcap.records, zstandard  # noqa: E401  (what reading imports: measured apart from reading)
_pb()
imported = rss()
t0 = time.perf_counter()
frames = 0
if mode.startswith("info"):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli.main(["info", path] + (["--quick"] if mode == "info-quick" else []))
    assert code == 0, out.getvalue()
elif mode == "iterate":
    with open_recording(path) as rec:
        for frame in rec.iter_frames():
            frames += 1
elif mode == "random":
    import numpy as np
    with open_recording(path) as rec:
        t0 = time.perf_counter()
        for i in np.random.default_rng(0).integers(0, rec.frame_count, 40):
            rec.frame(int(i))
            frames += 1
seconds = time.perf_counter() - t0
print(json.dumps({{"maxrss_mb": rss(), "imported_mb": imported, "seconds": seconds, "frames": frames}}))
"""


def scene(rng, i, count):
    """Depth (H, W) metres and color (H, W, 3) uint8 of frame i."""
    import numpy as np

    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32)
    depth = 0.9 + 0.0004 * (v - HEIGHT / 2) - 0.0001 * (u - WIDTH / 2)      # a tilted table
    cu = WIDTH * (0.3 + 0.4 * i / max(count - 1, 1))
    cv = HEIGHT * (0.5 + 0.1 * np.sin(i / 10))
    r2 = ((u - cu) ** 2 + (v - cv) ** 2) / 90.0 ** 2
    bump = np.where(r2 < 1, 0.08 * np.sqrt(np.clip(1 - r2, 0, 1)), 0)      # a hand-sized sphere
    depth = depth - bump + rng.normal(0, 0.0015, depth.shape).astype(np.float32)
    depth[:, :8] = np.nan                                                     # no data at the border
    shade = (120 + 60 * np.cos(u / 97.0) * np.sin(v / 71.0)).astype(np.float32)
    color = np.stack([shade + 40 * (bump > 0), shade * 0.9, shade * 0.8], -1)
    color += rng.normal(0, 2.0, color.shape).astype(np.float32)
    return depth, np.clip(color, 0, 255).astype(np.uint8)


def write_recording(path, count):
    """Write ``count`` frames; the seconds spent in the writer (not in making the images)."""
    import numpy as np

    from core.recording import CameraCalibration, RecordingWriter

    rng = np.random.default_rng(7)
    cal = CameraCalibration.from_intrinsics(575.8, 575.8, 319.5, 239.5, WIDTH, HEIGHT)
    spent = 0.0
    writer = RecordingWriter(path, cal, source="bench_recording.py")
    for i in range(count):
        depth, color = scene(rng, i, count)
        pose = np.eye(4)
        pose[:3, 3] = [0.0, 0.05, 0.8]
        t = time.perf_counter()
        writer.write_frame(i * 33_333_333, depth, color, object_pose=pose,
                           hand_keypoints=np.zeros((21, 3)) + [0, 0, 0.7])
        spent += time.perf_counter() - t
    t = time.perf_counter()
    writer.close()
    return spent + time.perf_counter() - t


def child(mode, path=""):
    return run_python(CHILD.format(root=str(ROOT), mode=mode, path=str(path)), timeout=1800)


def run():
    rows, notes, results = [], [], {}
    with tempfile.TemporaryDirectory(prefix="hoi-bench-recording-") as tmp:
        for count in COUNTS:
            path = Path(tmp) / f"rec_{count}.mcap"
            write_s = write_recording(path, count)
            child("iterate", path)        # warm-up: bytecode caches, the file in the page cache
            results[count] = {
                "write_fps": count / write_s, "mb": path.stat().st_size / 1e6,
                "info": child("info", path), "quick": child("info-quick", path),
                "iterate": child("iterate", path), "random": child("random", path)}
    small, large = results[COUNTS[0]], results[COUNTS[1]]
    ok = True
    for key, what in (("info", "`hoi info` (decodes every frame as a check)"),
                      ("quick", "`hoi info --quick` (index and frame 0)"),
                      ("iterate", "iterating every frame (`Recording.iter_frames`)")):
        a, b = small[key]["maxrss_mb"], large[key]["maxrss_mb"]
        ga, gb = (r[key]["maxrss_mb"] - r[key]["imported_mb"] for r in (small, large))
        ratio = b / a
        met = ratio <= GOAL_RATIO
        ok = ok and (met or key != "info")
        rows.append((f"peak memory of {what}, {COUNTS[1]} vs {COUNTS[0]} frames",
                     f"<= {GOAL_RATIO}x" if key == "info" else "(same goal)",
                     f"{b:.0f} MB vs {a:.0f} MB = {ratio:.2f}x, {'met' if met else 'MISSED'} "
                     f"(above the imports: {gb:.0f} MB vs {ga:.0f} MB)"))
    rows += [
        ("write throughput (RecordingWriter.write_frame: depth, color, pose, keypoints)", "-",
         f"{large['write_fps']:.0f} frames/s"),
        ("read throughput (iter_frames: decompress, CRC, decode, depth to metres)", "-",
         f"{large['iterate']['frames'] / large['iterate']['seconds']:.0f} frames/s"),
        ("`hoi info` full check", "-", f"{large['info']['seconds']:.1f} s for {COUNTS[1]} frames, "
         f"{small['info']['seconds']:.1f} s for {COUNTS[0]}"),
        ("`hoi info --quick`", "-", f"{large['quick']['seconds'] * 1000:.0f} ms for {COUNTS[1]} frames, "
         f"{small['quick']['seconds'] * 1000:.0f} ms for {COUNTS[0]}"),
        ("one random `Recording.frame(i)`", "-",
         f"{large['random']['seconds'] / large['random']['frames'] * 1000:.1f} ms"),
        ("file size", "-", f"{large['mb']:.0f} MB for {COUNTS[1]} frames, {small['mb']:.0f} MB for {COUNTS[0]}"),
    ]
    notes.append(
        f"Recordings of {WIDTH}x{HEIGHT} depth (16UC1) and color (rgb8), an object pose and hand "
        f"keypoints per frame, written by `RecordingWriter` (zstd chunks of about 1 MiB that end at frame "
        f"ends). Peak memory is the high-water mark of resident memory (`VmHWM`) of a fresh Python "
        f"process per figure, after one warm-up run; "
        f"\"above the imports\" subtracts the peak the process reached by importing what reading needs "
        f"(`core.cli` and its subcommand modules, `core.recording`, numpy, mcap, zstandard, the protobuf "
        f"schemas: {large['iterate']['imported_mb']:.0f} MB). Reading keeps at most {CHUNK_CACHE} decompressed "
        f"chunks of about one frame each, so the peak does not grow with the recording's length.")
    return {"title": "Recordings: streaming memory and throughput", "rows": rows, "notes": notes, "ok": ok}


if __name__ == "__main__":
    bench_main("recording", run)
