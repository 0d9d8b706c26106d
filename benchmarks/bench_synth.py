"""Benchmark: synthetic capture speed (issue 3: >= 20 frames/s at 320x240).

A synthetic capture (``core.synth.synth_capture``) per frame skins the hand
(LBS of about 8.4k vertices), builds open3d's ray-casting scene from the
hand and object meshes and casts the rays of the meshes' image box, shades
the hits, computes the surface's image-space motion, applies the sensor
model (noise, quantisation, grazing dropout, motion artefacts, color noise)
and writes the frame's messages (depth 16UC1, color rgb8, ground truth) into
the zstd-chunked MCAP. The figure is frames per second of that per-frame
work, summed over the stages; the set-up (imports, scenario, mesh
adaptation, albedo) is reported apart. Each run is a capture in this
process, after one untimed warm-up capture.
"""

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import bench_main, statistics, summary  # noqa: E402

GOAL_FPS = 20.0
RUNS = 3
CASES = [  # (scenario, frames, resolution)
    ("fist", 160, (320, 240)),
    ("cup", 150, (320, 240)),
    ("fist", 60, (640, 480)),
    ("cup", 60, (640, 480)),
]
STAGES = ("skinning", "scene build + ray casting", "motion", "sensor", "writing")


def one(scenario, frames, resolution, out):
    from core.jobs import run
    from core.synth import synth_capture

    return run(synth_capture(scenario, out, frames=frames, resolution=resolution, seed=0))


def run():
    from core.errors import HoiError

    rows, notes = [], []
    with tempfile.TemporaryDirectory(prefix="hoi-bench-synth-") as tmp:
        out = str(Path(tmp) / "capture.mcap")
        one("fist", 10, (320, 240), out)  # warm-up: imports, template, caches
        for scenario, frames, resolution in CASES:
            try:
                results = [one(scenario, frames, resolution, out) for _ in range(RUNS)]
            except HoiError as exc:
                notes.append(f"`{scenario}` was not measured: {exc}")
                continue
            fps = [r.frames_per_second for r in results]
            w, h = resolution
            goal = f">= {GOAL_FPS:g} frames/s" if resolution == (320, 240) else "-"
            met = ""
            if resolution == (320, 240):
                met = ", met" if statistics.median(fps) >= GOAL_FPS else ", MISSED"
            rows.append((f"`{scenario}` at {w}x{h}, {frames} frames: frames/s", goal,
                         summary(fps, "frames/s", 1) + met))
            per_frame = {s: statistics.median(r.timings[s] / r.frames * 1000 for r in results) for s in STAGES}
            split = ", ".join(f"{s} {per_frame[s]:.1f}" for s in STAGES)
            rows.append((f"`{scenario}` at {w}x{h}: ms per frame by stage", "-", split))
            end_to_end = [r.frames / r.seconds for r in results]
            rows.append((f"`{scenario}` at {w}x{h}: end to end, set-up included", "-",
                         summary(end_to_end, "frames/s", 1)))
            setup = [r.seconds - sum(r.timings.values()) for r in results]
            rows.append((f"`{scenario}` at {w}x{h}: set-up (scenario, meshes, albedo)", "-",
                         summary(setup, "s", 2)))
            mb = statistics.median(r.bytes for r in results) / 1e6
            rows.append((f"`{scenario}` at {w}x{h}: file size", "-", f"{mb:.2f} MB ({mb * 1e3 / frames:.1f} kB/frame)"))
    notes.insert(0, f"Median of {RUNS} captures in one process after one warm-up capture; default sensor "
                    "model, seed 0. frames/s counts the per-frame work (skinning to writing), not the set-up.")
    return {"title": "Synthetic capture", "rows": rows, "notes": notes}


if __name__ == "__main__":
    bench_main("synth", run)
