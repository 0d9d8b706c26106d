"""Benchmark: hand tracking (issue 4, thesis chapter 4) against the thesis's figures.

* ``fist`` (160 frames, 640x480, hand about 0.7 m from the camera, default sensor noise),
  initialised from the first frame's ground truth as in the thesis (4.4.1): mean frame error
  <= 1.04 mm, median <= 0.92 mm (thesis: mean 1.04, median 0.92, range 0.24-2.77 mm); also at
  320x240.
* ``occlusion`` levels 0-6 (45 frames each, 320x240 and the thesis's 640x480): a table and a box
  plot like figure 4.12 for each;
  levels 0-4 at most 20 % above level 0.
* Mean gap between adjacent segments <= 1.0 mm (thesis 1.0042 mm, 4.4.2).
* The ``cup``, ``phone`` and ``camera`` samples (sample_scenes/recordings) tracked with the
  same settings (tuned only on ``fist``), with their errors.
* Speed on this 2-core machine: at most 0.5 s per frame at 320x240 with the settings that meet
  the accuracy above, aim 0.1 s (thesis 6.2 s per frame on a GPU, 4.4); how time and error change
  with N samples and with the number of levels.
* Ours, beyond the issue: where the sequence's error comes from (one frame from the true past,
  from a past moved along the hand) and what an animator's corrections buy (the fist set right on
  two frames every 40 or 20 frames and tracked on from there, ``core.handtracking.TrackResume``).

Captures are made by ``core.synth.synth_capture`` into a temporary folder. The tracker reads
depth, colour, calibration and the first frame's /hand/keypoints only; the ground truth of the
other frames is read only to score (``core.handtracking.evaluate_track``).

    python benchmarks/bench_handtracking.py [--quick]
"""

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import ROOT, bench_main  # noqa: E402

sys.path.insert(0, str(ROOT))

QUICK = "--quick" in sys.argv
if QUICK:
    sys.argv.remove("--quick")
SAMPLES = ROOT / "sample_scenes" / "recordings"
IMAGES = ROOT / "docs" / "images"


def _track(path, settings, stop=None, out=None):
    from core.handtracking import evaluate_track, track_recording
    from core.jobs import run

    began = time.perf_counter()
    result = run(track_recording(path, settings, stop=stop, out_path=out))
    elapsed = (time.perf_counter() - began) / len(result)
    evaluation = evaluate_track(out, path)
    return result, evaluation, elapsed


def _one_frame(path, frames, settings, shift_m=0.0, axis=1):
    """One frame tracked from the true poses of the two frames before, moved rigidly by
    ``shift_m`` along the true palm's ``axis`` (1: along the hand): (mean frame error (m), mean
    residual of that shift over the palm and the four fingers' proximal phalanges (m)) over
    ``frames``. The tracker's palm template is the first frame's, as in tracking."""
    import numpy as np

    from core.handmetrics import segment_endpoints, segment_errors
    from core.handmodel import ROOT_SEGMENTS
    from core.handtracking import HandTracker, frame_skin, initial_state
    from core.recording import open_recording

    with open_recording(path) as rec:
        first = rec.frame(0)
        anatomy, initial = initial_state(first.hand_keypoints, rec.hand_side)
        tracker = HandTracker(anatomy, initial, rec.calibration.K, rec.calibration.shape, settings)
        tracker.step(np.asarray(first.depth, dtype=float), frame_skin(first, settings.skin_theta, color_first=True))
        errors, residuals = [], []
        roots = [0, *ROOT_SEGMENTS[1:]]       # the palm and the four fingers' proximal phalanges
        for f in frames:
            before, last, frame = rec.frame(f - 2), rec.frame(f - 1), rec.frame(f)
            move = np.eye(4)
            move[:3, 3] = last.hand_segments[0][:3, axis] * shift_m
            tracker.resume(move @ before.hand_segments, move @ last.hand_segments, np.asarray(last.depth, dtype=float),
                           frame_skin(last, settings.skin_theta, color_first=True))
            estimate, _ = tracker.step(np.asarray(frame.depth, dtype=float),
                                       frame_skin(frame, settings.skin_theta, color_first=True))
            truth = frame.hand_segments
            errors.append(segment_errors(segment_endpoints(estimate, anatomy.segment_lengths),
                                         segment_endpoints(truth, anatomy.segment_lengths)).mean())
            residuals.append(np.mean((estimate[roots, :3, 3] - truth[roots, :3, 3]) @ truth[0][:3, axis]))
    return float(np.mean(errors)), float(np.mean(residuals))


def _corrected(path, settings, every):
    """The capture tracked as an animator would with corrections (Track Hand, Start From: Rig's
    Pose): every ``every`` frames the hand is set right on two frames (here the ground truth) and
    tracked on from the next one. Returns (frame errors (F,) m, with the corrected frames' 0,
    the number of corrected frames)."""
    import numpy as np

    from core.handmetrics import keypoint_endpoints, segment_endpoints, segment_errors
    from core.handtracking import TrackResume, initial_state, track_recording
    from core.jobs import run
    from core.recording import open_recording

    with open_recording(path) as rec:
        count = rec.frame_count
        truth = np.array([rec.frame(i).hand_segments for i in range(count)])
        keypoints = np.array([rec.frame(i).hand_keypoints for i in range(count)])
        anatomy, _ = initial_state(keypoints[0], rec.hand_side)
    estimate = np.empty_like(truth)
    corrected = 0
    start = 0
    while start < count:
        stop = min(start + every, count)
        resume = None if start == 0 else TrackResume(anatomy, truth[start - 2], truth[start - 1])
        result = run(track_recording(path, settings, start=start, stop=stop, resume=resume))
        estimate[start:stop] = result.segment_array()
        if stop < count:                       # the two frames before the next start, set right
            estimate[stop - 2:stop] = truth[stop - 2:stop]
            corrected += 2
        start = stop
    errors = segment_errors(segment_endpoints(estimate, anatomy.segment_lengths), keypoint_endpoints(keypoints))
    return errors.mean(axis=1), corrected


def _mm(values):
    import numpy as np
    v = 1e3 * np.asarray(values)
    return f"mean {v.mean():.2f}, median {np.median(v):.2f}, range {v.min():.2f}-{v.max():.2f} mm"


def run():
    import numpy as np

    from core.handmetrics import THESIS_FIST_MM, box_plot, plot_frame_errors
    from core.handtracking import HandTrackSettings
    from core.jobs import run as run_job
    from core.synth import synth_capture

    settings = HandTrackSettings()
    rows, notes, ok = [], [], True
    fist_frames = 40 if QUICK else 160
    with tempfile.TemporaryDirectory(prefix="hoi-bench-track-") as tmp:
        tmp = Path(tmp)
        fist = {}
        for resolution in ((640, 480), (320, 240)):
            name = f"{resolution[0]}x{resolution[1]}"
            capture = tmp / f"fist_{name}.mcap"
            run_job(synth_capture("fist", capture, frames=fist_frames, resolution=resolution))
            result, evaluation, seconds = _track(capture, settings, out=tmp / f"fist_{name}_track.mcap")
            fist[name] = (result, evaluation, seconds)
            e = evaluation.errors
            met = 1e3 * e.mean() <= 1.04 and 1e3 * np.median(e) <= 0.92
            if name == "640x480":
                ok &= bool(met)
                plot_frame_errors(e, IMAGES / "track_fist_error.png", title="fist, 640x480: frame error",
                                  frames=evaluation.frames, reference_mm=THESIS_FIST_MM)
            rows.append((f"`fist` {fist_frames} frames at {name}: frame error",
                         "mean <= 1.04 mm, median <= 0.92 mm (thesis: mean 1.04, median 0.92, 0.24-2.77)",
                         _mm(e) + (", met" if met else ", MISSED")))
            gap = 1e3 * evaluation.gaps.mean()
            rows.append((f"`fist` at {name}: mean gap between adjacent segments", "<= 1.0 mm (thesis 1.0042)",
                         f"{gap:.2f} mm" + (", met" if gap <= 1.0 else ", MISSED")))
            rows.append((f"`fist` at {name}: time per frame", "<= 0.5 s at 320x240, aim 0.1 s (thesis 6.2 s, GPU)",
                         f"{seconds:.3f} s" + ("" if name != "320x240" else (", met" if seconds <= 0.5 else ", MISSED"))))
            if name == "320x240":
                ok &= gap <= 1.0 and seconds <= 0.5

        # single runs spread widely (whether a finger survives the fast closures decides it): the
        # same 320x240 capture with the tracker's sampling seeds 1 and 2
        capture = tmp / "fist_320x240.mcap"
        means = [1e3 * fist["320x240"][1].errors.mean()]
        for seed in (1, 2):
            variant = HandTrackSettings(seed=seed)
            _, evaluation, _ = _track(capture, variant, out=tmp / "seed.mcap")
            means.append(1e3 * evaluation.errors.mean())
        rows.append((f"`fist` {fist_frames} frames at 320x240, sampling seeds 0 / 1 / 2: mean frame error",
                     "(the spread of single runs)", " / ".join(f"{m:.2f}" for m in means) + " mm"))

        # where the sequence's error comes from: a single frame from the true past (the error one
        # frame makes) and from a past moved 3 mm along the hand (whether the tracker comes back)
        capture = tmp / "fist_320x240.mcap"
        single, _ = _one_frame(capture, range(4, min(fist_frames, 101), 8), settings)
        rows.append(("`fist` 320x240: one frame from the true poses of the two before (every 8th frame, 4-100)",
                     "(the thesis's sequence: mean 1.04 mm)", f"mean frame error {1e3 * single:.2f} mm"))
        if fist_frames >= 90:
            capture = tmp / "fist_640x480.mcap"
            for shift in (0.003, -0.003):
                error, residual = _one_frame(capture, range(70, 90, 4), settings, shift_m=shift)
                rows.append((f"`fist` 640x480, open hand (frames 70-86): one frame from a past moved {1e3 * shift:+.0f} mm "
                             "along the hand", "the hand comes back (residual 0 mm)",
                             f"residual {1e3 * residual:+.2f} mm (palm and proximal phalanges), frame error "
                             f"{1e3 * error:.2f} mm"))

        # what corrections buy (the tracker's error is carried, so a corrected hand stays right for
        # a while): the 320x240 fist set right on two frames every 40 / 20 frames
        capture = tmp / "fist_320x240.mcap"
        for every in ((40, 20) if fist_frames >= 80 else (20,)):
            errors, corrected = _corrected(capture, settings, every)
            rows.append((f"`fist` {fist_frames} frames at 320x240, the hand set right on two frames every {every} "
                         f"({corrected} frames corrected) and tracked on from them (Start From: Rig's Pose)",
                         "(the thesis's sequence: mean 1.04 mm)", _mm(errors)))

        # a second pass back over the frames (HandTrackSettings.passes = 2, ours): each frame
        # predicted from the middle of its neighbours instead of the velocity
        two_passes = HandTrackSettings(passes=2)
        for name in ("640x480", "320x240"):
            capture = tmp / f"fist_{name}.mcap"
            _, evaluation, seconds = _track(capture, two_passes, out=tmp / "two_passes.mcap")
            rows.append((f"`fist` {fist_frames} frames at {name}, a second pass backward (`--passes 2`)",
                         "(the thesis's sequence: mean 1.04 mm; one pass above)",
                         _mm(evaluation.errors) + f"; {seconds:.3f} s a frame"))

        # occlusion levels 0-6 (figures 4.11, 4.12), at 320x240 and at the thesis's 640x480
        for name, resolution, plot in (("320x240", (320, 240), "track_occlusion_levels.png"),
                                       ("640x480", (640, 480), "track_occlusion_levels_640.png")):
            levels = {}
            for level in range(7):
                capture = tmp / f"occlusion_{level}_{name}.mcap"
                run_job(synth_capture("occlusion", capture, occlusion_level=level, resolution=resolution))
                _, evaluation, _ = _track(capture, settings, out=tmp / f"occlusion_{level}_{name}_track.mcap")
                levels[level] = evaluation.errors
            base = float(np.median(levels[0]))
            worst = max(float(np.median(levels[k])) for k in range(5))
            met = worst <= 1.2 * base
            ok &= bool(met)
            box_plot(levels, IMAGES / plot, f"Occlusion levels 0-6, {name} (fig. 4.12)")
            for level, e in levels.items():
                rows.append((f"`occlusion` level {level} (45 frames, {name})",
                             "levels 0-4 <= 1.2 x level 0" if level <= 4 else "(fingers hidden: hallucinated)",
                             _mm(e)))
            rows.append((f"`occlusion` {name}: worst median of levels 0-4 / level 0", "<= 1.2",
                         f"{worst / base:.2f}" + (", met" if met else ", MISSED")))
        capture = tmp / "occlusion_4_320x240.mcap"
        _, evaluation, _ = _track(capture, two_passes, out=tmp / "two_passes.mcap")
        rows.append(("`occlusion` level 4, a second pass backward (`--passes 2`)", "(one pass above)",
                     _mm(evaluation.errors)))

        # the object samples, with the settings tuned on fist only
        for sample in ("cup", "phone", "camera"):
            path = SAMPLES / f"{sample}.mcap"
            stop = 40 if QUICK else None
            result, evaluation, seconds = _track(path, settings, stop=stop, out=tmp / f"{sample}_track.mcap")
            rows.append((f"`{sample}` sample ({len(result)} frames, 320x240)", "(reported)",
                         _mm(evaluation.errors) + f"; {seconds:.3f} s a frame"))

        # time and error against N and levels (the first 40 frames of fist at 320x240)
        capture = tmp / "fist_320x240.mcap"
        for samples, level_count in ((32, 10), (64, 10), (128, 10), (64, 5), (64, 15)):
            variant = HandTrackSettings(samples=samples, levels=level_count)
            _, evaluation, seconds = _track(capture, variant, stop=40, out=tmp / "variant.mcap")
            rows.append((f"N = {samples}, {level_count} levels (fist 320x240, 40 frames)", "-",
                         f"{seconds:.3f} s a frame; " + _mm(evaluation.errors)))
    notes.append(f"Settings: {settings}. Captures: core.synth.synth_capture (default sensor model, seed 0). "
                 f"Plots: docs/images/track_fist_error.png, docs/images/track_occlusion_levels.png, "
                 f"docs/images/track_occlusion_levels_640.png.")
    return {"title": "Hand tracking (thesis chapter 4)", "rows": rows, "notes": notes, "ok": bool(ok)}


if __name__ == "__main__":
    bench_main("handtracking", run)
