"""Hand tracking (core.handtracking, thesis chapter 4) on small synthetic captures.

The captures are rendered from the project's skinned synthetic hand (core.synth), never from the
tracker's own primitives; ground truth is the capture's /hand/* of every frame, which the tracker
never reads after its initial keypoints. The big runs (160-frame fist at 640x480, occlusion
levels, the object samples) are benchmarks (benchmarks/bench_handtracking.py).
"""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from core.errors import InvalidInputError
from core.handmetrics import keypoint_endpoints, segment_endpoints, segment_errors
from core.handmodel import SEGMENT_PARENT
from core.handtracking import (
    HandTrackResult, HandTrackSettings, evaluate_track, frame_skin, read_init_keypoints, track_recording,
)
from core.jobs import run
from core.recording import RecordingWriter, open_recording
from core.synth import synth_capture

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / ".venv" / "bin" / "hoi"
#: the tracker's own estimates (no smoothing of the output over time): what these tests are about
FAST = HandTrackSettings(samples=32, levels=6, passes=1, smooth_frames=0)


def hoi(*args):
    command = [str(LAUNCHER)] if LAUNCHER.exists() else [sys.executable, "-m", "core.cli"]
    return subprocess.run(command + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True)


@pytest.fixture(scope="module")
def fist(tmp_path_factory):
    """The first 8 frames of the 160-frame fist capture at 320x240 (flat hand, closing begins)."""
    path = tmp_path_factory.mktemp("track") / "fist.mcap"
    run(synth_capture("fist", path, frames=160, stop=8, resolution=(320, 240)))
    return path


def truth(path, count):
    with open_recording(path) as rec:
        return np.array([rec.frame(i).hand_keypoints for i in range(count)])


def frame_errors_of(result, path):
    est = segment_endpoints(result.segment_array(), result.anatomy.segment_lengths)
    return segment_errors(est, keypoint_endpoints(truth(path, len(result)))).mean(axis=1)


def rewrite(source, target, change):
    """Copy a recording frame by frame; ``change(i, fields)`` edits each frame's write_frame fields."""
    with open_recording(source) as rec, RecordingWriter(target, rec.calibration, rec.hand_side) as writer:
        for frame in rec.iter_frames():
            fields = dict(timestamp_ns=frame.timestamp_ns, depth=frame.depth, color=frame.color,
                          hand_keypoints=frame.hand_keypoints)
            change(frame.index, fields)
            writer.write_frame(**fields)
    return target


def test_tracking_stays_near_the_truth(fist):
    result = run(track_recording(fist, FAST, stop=6))
    errors = frame_errors_of(result, fist)
    assert len(result) == 6 and np.all(np.isfinite(result.segment_array()))
    # the thesis's 4.4.1 error is 1 mm at 640x480; a few frames at 320x240 with 32 samples
    # stay within a few millimetres (a lost hand is centimetres off)
    assert errors.max() < 0.004, errors
    assert result.gaps().mean() < 0.003


def test_a_shifted_start_is_pulled_back_to_the_data(fist):
    """Initialised 6 mm beside the hand, the tracker moves onto the depth data (from the second
    frame on the global ICP of the prediction takes the hand's points onto the data)."""
    keypoints = truth(fist, 1)[0] + np.array([0.006, 0.0, 0.0])
    result = run(track_recording(fist, FAST, init_keypoints=keypoints, stop=6))
    errors = frame_errors_of(result, fist)
    assert errors[0] < 0.0055 and errors[1:].max() < 0.0035, errors


def test_the_result_recording_and_eval(fist, tmp_path):
    out = tmp_path / "track.mcap"
    result = run(track_recording(fist, HandTrackSettings(samples=16, levels=2, passes=1), stop=3, out_path=out))
    with open_recording(out) as rec:
        assert rec.frame_count == 3 and rec.ground_truth is False
        for topic in ("/hand/segments", "/hand/keypoints", "/hand/joints", "/hand/tracking"):
            assert rec.channels[topic] == 3
        frame = rec.frame(2)
        np.testing.assert_allclose(frame.hand_segments, result.segments[2], atol=1e-9)
        assert set(frame.hand_tracking) >= {"gap_index_dp", "occluded_thumb_dp"}
        assert 0.0 <= frame.hand_tracking["occluded_index_dp"] <= 1.0
        assert rec.attachment("hand_anatomy.json") is not None
    evaluation = evaluate_track(out, fist)
    np.testing.assert_array_equal(evaluation.frames, [0, 1, 2])
    np.testing.assert_allclose(evaluation.errors, frame_errors_of(result, fist), atol=1e-9)
    assert evaluation.gaps.shape == (3, 15)


def test_hoi_track_and_eval_commands(fist, tmp_path):
    out = tmp_path / "t.mcap"
    done = hoi("track", fist, "-o", out, "--frames", "0:2", "--samples", "16", "--levels", "2", "-q")
    assert done.returncode == 0, done.stderr
    assert "2 frames tracked" in done.stdout
    plot = tmp_path / "curve.png"
    done = hoi("eval", out, fist, "--plot", plot)
    assert done.returncode == 0, done.stderr
    assert "median" in done.stdout and "thesis" in done.stdout
    assert plot.read_bytes()[:4] == b"\x89PNG"


def test_hoi_track_passes(fist, tmp_path):
    """``hoi track --passes 2`` tracks the frames a second time, backward; the track holds the
    same frames, and its poses differ from one pass's except on the last frame (the estimates,
    not smoothed over time)."""
    tracks = {}
    for passes in (1, 2):
        tracks[passes] = tmp_path / f"passes{passes}.mcap"
        done = hoi("track", fist, "-o", tracks[passes], "--frames", "0:3", "--samples", "16", "--levels", "2",
                   "--passes", passes, "--smooth", "0", "-q")
        assert done.returncode == 0, done.stderr
        assert "3 frames tracked" in done.stdout
    with open_recording(tracks[1]) as one, open_recording(tracks[2]) as two:
        assert one.frame_count == two.frame_count == 3
        assert not np.allclose(one.frame(0).hand_segments, two.frame(0).hand_segments)
        np.testing.assert_allclose(one.frame(2).hand_segments, two.frame(2).hand_segments)
    done = hoi("track", fist, "-o", tmp_path / "never.mcap", "--passes", "3")
    assert done.returncode == 2 and "--passes" in done.stderr


def test_hoi_track_broadness(fist, tmp_path):
    """``hoi track --broadness fit`` reports the broadness fitted on the first frame; a factor is
    taken as given; anything else is refused with the option named."""
    done = hoi("track", fist, "-o", tmp_path / "fit.mcap", "--frames", "0:2", "--samples", "16", "--levels", "2",
               "--broadness", "fit", "-q")
    assert done.returncode == 0, done.stderr
    assert "times as broad as thick (fitted to the first frame)" in done.stdout
    done = hoi("track", fist, "-o", tmp_path / "given.mcap", "--frames", "0:2", "--samples", "16", "--levels", "2",
               "--broadness", "1.0", "-q")
    assert done.returncode == 0, done.stderr
    assert "fitted" not in done.stdout
    done = hoi("track", fist, "-o", tmp_path / "never.mcap", "--broadness", "wide")
    assert done.returncode == 2 and "--broadness 'wide'" in done.stderr
    done = hoi("track", fist, "-o", tmp_path / "never.mcap", "--broadness", "0")
    assert done.returncode == 2 and "broadness_scale must be a positive number or None" in done.stderr
    assert not (tmp_path / "never.mcap").exists()


def test_no_initial_keypoints_says_how_to_give_them(fist, tmp_path):
    bare = rewrite(fist, tmp_path / "bare.mcap", lambda i, f: f.update(hand_keypoints=None))
    with pytest.raises(InvalidInputError, match=r"frame 0 has no /hand/keypoints.*--init KEYPOINTS\.json"):
        run(track_recording(bare, FAST))
    done = hoi("track", bare, "-o", tmp_path / "x.mcap")
    assert done.returncode == 2 and "--init" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "x.mcap").exists()
    # the keypoints from a file instead
    init = tmp_path / "init.json"
    init.write_text(json.dumps({"keypoints": truth(fist, 1)[0].tolist()}))
    result = run(track_recording(bare, HandTrackSettings(samples=16, levels=2, passes=1),
                                 init_keypoints=read_init_keypoints(init), stop=2))
    assert len(result) == 2


@pytest.mark.parametrize("content, message", [
    ([[0.0, 0.0, 0.5]] * 20, r"shape \(20, 3\).*21 rows"),
    ({"points": []}, r"\"keypoints\""),
    ([["a", "b", "c"]] * 21, r"must be numbers"),
    ([[0.0, float("nan"), 0.5]] * 21, r"NaN"),
])
def test_a_bad_keypoint_file_is_named(tmp_path, content, message):
    path = tmp_path / "kp.json"
    path.write_text(json.dumps(content))
    with pytest.raises(InvalidInputError, match=message) as error:
        read_init_keypoints(path)
    assert str(path) in str(error.value)


def test_frames_without_skin_keep_the_prediction(fist, tmp_path):
    """Colour that is nowhere skin (blue): every likelihood is flat, segments stay put, no NaN."""
    def blue(i, fields):
        if i >= 2:
            fields["color"] = np.broadcast_to(np.array([40, 60, 200], np.uint8), fields["color"].shape).copy()
    path = rewrite(fist, tmp_path / "blue.mcap", blue)
    # no velocity: the prediction of a frame is the last estimate, so "keeps its prediction"
    # means the segments stay where frame 1 left them (the tracker's own poses: not smoothed)
    result = run(track_recording(path, HandTrackSettings(samples=32, levels=6, velocity=0.0, passes=1,
                                                         smooth_frames=0), stop=5))
    poses = result.segment_array()
    assert np.all(np.isfinite(poses)) and np.all(np.isfinite(np.array(result.occluded)))
    drift = np.linalg.norm(poses[2:, :, :3, 3] - poses[1, :, :3, 3], axis=-1)
    assert drift.max() < 0.0025, drift     # only the soft constraints act


def test_nan_and_infinite_depth(fist, tmp_path):
    def spoil(i, fields):
        depth = np.array(fields["depth"], dtype=np.float32)
        rows = slice(0, depth.shape[0], 7)
        depth[rows] = np.nan
        fields["depth"] = depth
    path = rewrite(fist, tmp_path / "nan.mcap", spoil)
    result = run(track_recording(path, FAST, stop=3))
    assert np.all(np.isfinite(result.segment_array()))
    assert frame_errors_of(result, fist).max() < 0.005
    # a 32FC1 source may also carry infinities: straight into the tracker
    from core.handtracking import HandTracker, frame_skin, initial_state
    with open_recording(fist) as rec:
        frame = rec.frame(1)
        anatomy, start = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
        tracker = HandTracker(anatomy, start, rec.calibration.K, rec.calibration.shape, FAST)
    depth = np.array(frame.depth, dtype=np.float64)
    depth[::5, ::3] = np.inf
    depth[1::9] = -np.inf
    poses, occluded = tracker.step(depth, frame_skin(frame))
    assert np.all(np.isfinite(poses)) and np.all(np.isfinite(occluded))


def test_the_output_is_the_tracked_poses_smoothed_over_time(fist, tmp_path):
    """``smooth_frames``: the job tracks on its own estimates and smooths only what it returns
    and writes; 0 returns the estimates themselves. The same seed gives the same estimates."""
    from core.handtracking import smooth_track
    from core.transforms import smooth_poses

    fast = dict(samples=16, levels=3, passes=1)
    raw = run(track_recording(fist, HandTrackSettings(smooth_frames=0, **fast), stop=6))
    out = tmp_path / "smoothed.mcap"
    smoothed = run(track_recording(fist, HandTrackSettings(smooth_frames=1.5, **fast), stop=6, out_path=out))
    assert np.allclose(smoothed.segment_array(), smooth_poses(raw.segment_array(), 1.5), atol=1e-12)
    assert not np.allclose(smoothed.segment_array(), raw.segment_array(), atol=1e-4)
    with open_recording(out) as rec:
        written = np.array([frame.hand_segments for frame in rec.iter_frames()])
    assert np.allclose(written, smoothed.segment_array(), atol=1e-6)
    # a stopped job's frames (Blender's Esc) are smoothed by the caller, over what was done
    again = smooth_track(run(track_recording(fist, HandTrackSettings(smooth_frames=0, **fast), stop=6)), 1.5)
    assert np.allclose(again.segment_array(), smoothed.segment_array(), atol=1e-12)
    assert len(smooth_track(HandTrackResult(), 1.0)) == 0


def test_hoi_track_smooth(fist, tmp_path):
    """``hoi track --smooth 0`` writes the estimates as they are; a bad value is refused by name."""
    tracks = {}
    for smooth in ("0", "2"):
        tracks[smooth] = tmp_path / f"smooth{smooth}.mcap"
        done = hoi("track", fist, "-o", tracks[smooth], "--frames", "0:4", "--samples", "16", "--levels", "2",
                   "--smooth", smooth, "-q")
        assert done.returncode == 0, done.stderr
    poses = {}
    for smooth, path in tracks.items():
        with open_recording(path) as rec:
            poses[smooth] = np.array([frame.hand_segments for frame in rec.iter_frames()])
    from core.transforms import smooth_poses
    assert np.allclose(poses["2"], smooth_poses(poses["0"], 2.0), atol=1e-6)
    done = hoi("track", fist, "-o", tmp_path / "never.mcap", "--smooth", "-1")
    assert done.returncode == 2 and "smooth_frames" in done.stderr and not (tmp_path / "never.mcap").exists()


def test_the_sink_keeps_frames_of_a_stopped_job(fist):
    sink = HandTrackResult()
    job = track_recording(fist, HandTrackSettings(samples=8, levels=1, passes=1), sink=sink)
    assert next(job) == (0, 8, "initialising from frame 0")     # progress before the first frame
    next(job), next(job)
    job.close()
    assert len(sink) == 2 and sink.anatomy is not None and sink.frames == [0, 1]


@pytest.mark.parametrize("options, message", [
    ({"samples": 0}, "samples"), ({"keep": 9, "samples": 8}, "keep"), ({"sigma_obs": -1.0}, "sigma_obs"),
    ({"velocity": 2.0}, "velocity"), ({"skin_theta": 1.5}, "skin_theta"), ({"prediction": "joint"}, "prediction"),
    ({"palm_range_scale": 0.0}, "palm_range_scale"), ({"coverage_weight": -1.0}, "coverage_weight"),
    ({"coverage_radius": 0.0}, "coverage_radius"), ({"hold": "yes"}, "hold"),
    ({"knuckle_release": 1}, "knuckle_release"),
    ({"contact_terms": 1}, "contact_terms"), ({"backward_levels": 0}, "backward_levels"),
    ({"blas_threads": 0}, "blas_threads"), ({"blas_threads": True}, "blas_threads"),
    ({"smooth_frames": -1.0}, "smooth_frames"), ({"smooth_frames": float("nan")}, "smooth_frames"),
    ({"smooth_frames": True}, "smooth_frames"),
])
def test_settings_are_checked(options, message):
    with pytest.raises(InvalidInputError, match=message):
        HandTrackSettings(**options)


def test_frame_range_errors(fist):
    with pytest.raises(InvalidInputError, match="frame 99"):
        run(track_recording(fist, FAST, start=99))
    done = hoi("track", fist, "-o", "/tmp/never.mcap", "--frames", "5:2")
    assert done.returncode == 2 and "--frames" in done.stderr


def test_the_chain_prediction_carries_joint_motion_on():
    """The prediction (HandTrackSettings.prediction = "chain") moves every segment on by its last
    step relative to its parent: a finger curling at a constant joint speed keeps curling about its
    joints, the palm stays (its motion is the ICP's), and velocity 0 predicts the last estimate."""
    from core.anatomy import default_anatomy
    from core.handtracking import HandTracker
    from core.kinematics import HandPose, forward_kinematics

    anatomy = default_anatomy("right")
    palm = np.eye(4)
    palm[2, 3] = 0.7
    step = np.zeros((15, 3))
    step[:, 0] = np.radians(6.0)                    # every joint flexes 6 degrees a frame
    poses = [forward_kinematics(anatomy, HandPose(palm, k * step)) for k in range(3)]
    K = np.array([[525.0, 0, 160], [0, 525.0, 120], [0, 0, 1]])
    for velocity, expected in ((1.0, poses[2]), (0.0, poses[1])):
        tracker = HandTracker(anatomy, poses[1], K, (240, 320),
                              HandTrackSettings(velocity=velocity, icp=False))
        tracker.previous, tracker.first = poses[0], False
        np.testing.assert_allclose(tracker._predict_chain(), expected, atol=1e-9)


def test_the_second_pass_predicts_the_middle_of_the_neighbours():
    """``passes=2``: going back, a frame is predicted from the estimate of the frame after it and
    the first pass's of the frame before: halfway along the hand tree, so that a hand that moves
    and curls at constant speeds is predicted exactly (the velocity plays no part)."""
    from core.anatomy import default_anatomy
    from core.handtracking import HandTracker
    from core.kinematics import HandPose, forward_kinematics
    from core.transforms import make_transform, rot_z

    anatomy = default_anatomy("right")
    step = np.zeros((15, 3))
    step[:, 0] = np.radians(12.0)                   # every joint flexes 12 degrees a frame
    palms = [make_transform(rot_z(np.radians(4.0 * k)), [0.01 * k, 0.0, 0.7]) for k in range(3)]
    poses = [forward_kinematics(anatomy, HandPose(palms[k], k * step)) for k in range(3)]
    K = np.array([[525.0, 0, 160], [0, 525.0, 120], [0, 0, 1]])
    back = HandTracker(anatomy, poses[2], K, (240, 320), HandTrackSettings(icp=False, passes=2))
    # the frame after was reached from one further on: the velocity would predict poses[3]
    back.previous = forward_kinematics(anatomy, HandPose(palms[1], 3 * step))
    back.first = False
    empty = back.observe(np.zeros((240, 320)), np.zeros((240, 320), dtype=bool))
    np.testing.assert_allclose(back.predict(empty, beyond=poses[0]), poses[1], atol=1e-9)
    with pytest.raises(InvalidInputError, match="frame beyond"):
        back.predict(empty, beyond=poses[0][:15])


def test_a_second_pass_goes_back_over_the_frames(fist):
    """``passes=2`` tracks every frame again from the last to the first: the result holds the
    same frames near the truth, the last frame is the first pass's, progress counts both passes,
    and a job stopped during the second pass keeps the whole first pass."""
    one = run(track_recording(fist, FAST, stop=6))
    two_passes = HandTrackSettings(samples=FAST.samples, levels=FAST.levels, passes=2, smooth_frames=0)
    steps = []
    job = track_recording(fist, two_passes, stop=6)
    try:
        while True:
            steps.append(next(job))
    except StopIteration as done:
        two = done.value
    assert [s[:2] for s in steps] == [(k, 11) for k in range(12)]
    assert steps[-1][2] == "frame 0 (second pass, backward)"
    assert two.frames == one.frames == list(range(6))
    np.testing.assert_array_equal(two.segments[-1], one.segments[-1])
    assert not np.allclose(two.segment_array()[:-1], one.segment_array()[:-1])
    assert frame_errors_of(two, fist).max() < 0.004
    sink = HandTrackResult()
    job = track_recording(fist, two_passes, stop=6, sink=sink)
    for _ in range(9):                              # the first pass and three frames of the second
        next(job)
    job.close()
    np.testing.assert_array_equal(sink.segment_array(), one.segment_array())
    with pytest.raises(InvalidInputError, match="passes must be 1 or 2"):
        HandTrackSettings(passes=3)


def test_the_second_pass_runs_the_fine_end_of_the_levels(fist, monkeypatch):
    """The second pass samples only the last ``backward_levels`` levels of each frame's schedule
    (its first kernels at shrink ** (levels - backward_levels)); the first pass all of them.
    More levels than there are run all (the clamp)."""
    import core.handtracking as handtracking

    first_levels = []
    real = handtracking.HandTracker.step

    def step(self, *args, **kwargs):
        first_levels.append(self.first_level)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(handtracking.HandTracker, "step", step)
    settings = HandTrackSettings(samples=8, levels=5, backward_levels=2, passes=2)
    run(track_recording(fist, settings, stop=4))
    assert first_levels == [0, 0, 0, 0, 3, 3, 3]          # four frames forward, three back
    first_levels.clear()
    run(track_recording(fist, HandTrackSettings(samples=8, levels=3, backward_levels=7, passes=2), stop=3))
    assert first_levels == [0, 0, 0, 0, 0]
    assert HandTrackSettings().backward_levels < HandTrackSettings().levels


def test_tracking_runs_with_its_blas_threads_and_gives_them_back(fist, monkeypatch):
    """Every step of ``track_recording`` runs with ``blas_threads`` (core.threads), the caller's
    count restored after; None leaves the threads alone; the result does not depend on it."""
    import core.threads as threads

    calls = []
    monkeypatch.setattr(threads, "set_blas_threads", lambda n: calls.append(n) or {})
    monkeypatch.setattr(threads, "get_blas_threads", lambda: {"lib": 2})
    one = run(track_recording(fist, HandTrackSettings(samples=8, levels=2, passes=1, blas_threads=1), stop=3))
    assert calls and set(calls) == {1}
    calls.clear()
    untouched = run(track_recording(fist, HandTrackSettings(samples=8, levels=2, passes=1, blas_threads=None),
                                    stop=3))
    assert calls == []
    np.testing.assert_array_equal(one.segment_array(), untouched.segment_array())


# ---------------------------------------------------------------------------
# tracking with a hand pose prior (thesis 5.5, 5.6.1)

def _prior_at(segments, shift):
    """A prior whose every sample is the hand ``segments`` (16, 4, 4) moved by ``shift`` (metres,
    camera frame = object frame here), five poses with a 0.5 mm spread: core.prior's heuristic gives
    them kernels of 10-15.5 mm, most under the tracker's 15 mm ``prior_min_sigma``."""
    rng = np.random.default_rng(0)
    frames = np.repeat(np.asarray(segments, float)[None], 5, axis=0)
    frames[:, :, :3, 3] += np.asarray(shift) + rng.normal(0.0, 0.0005, (5, 1, 3))
    return frames


def _blue_with_object_pose(fist, tmp_path, object_pose=True):
    def blue(i, fields):
        if object_pose:
            fields["object_pose"] = np.eye(4)
        if i >= 2:
            fields["color"] = np.broadcast_to(np.array([40, 60, 200], np.uint8), fields["color"].shape).copy()
    return rewrite(fist, tmp_path / "blue_object.mcap", blue)


def test_a_prior_pulls_segments_without_evidence(fist, tmp_path):
    """No skin from frame 2: without a prior the hand stays put; with a prior 20 mm to the side (in
    the object's frame, here the camera's) it moves toward the prior, and only while the gate lets it
    (a fingertip within 2 cm of the prior's object)."""
    from core.handtracking import FINGERTIP_KEYPOINTS, initial_state
    from core.kinematics import keypoints_from_segments
    from core.objects import box
    from core.prior import TrainingSequence, build_prior

    path = _blue_with_object_pose(fist, tmp_path)
    with open_recording(path) as rec:
        anatomy, segments = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
    empty = tuple(np.zeros((0, 3)) for _ in range(16))

    tip = keypoints_from_segments(anatomy, segments)[FINGERTIP_KEYPOINTS[1]]

    def prior(shift):
        poses = _prior_at(segments, shift)
        # the "object": a 1 cm box 12 mm beside the index fingertip, or with the far prior half a metre off
        where = tip + np.array([0.012, 0.0, 0.0]) + (shift if np.linalg.norm(shift) > 0.1 else 0.0)
        return build_prior([TrainingSequence("held", anatomy, poses, np.arange(5), empty)],
                           mesh=box((0.01, 0.01, 0.01), where))

    settings = HandTrackSettings(samples=32, prior_samples=32, levels=6, velocity=0.0)
    plain = run(track_recording(path, settings, stop=5)).segment_array()
    near = run(track_recording(path, settings, stop=5, prior=prior((0.02, 0.0, 0.0))))
    far = run(track_recording(path, settings, stop=5, prior=prior((0.5, 0.0, 0.0))))
    moved = near.segment_array()[4, :, 0, 3] - plain[4, :, 0, 3]
    assert np.all(near.prior_used) and not np.any(far.prior_used)
    assert np.median(moved) > 0.003, moved                      # toward the prior (+x)
    assert np.allclose(far.segment_array(), plain)               # gated off: exactly the plain run
    # the prior's own kernels are 10-15.5 mm (``_prior_at``); the tracker widens them to
    # prior_min_sigma (15 mm), and a narrower kernel pulls harder against the dynamic prior
    # (10 mm): with the prior's own kernels (a 5 mm floor widens none) the hand goes further
    narrow = run(track_recording(path, replace(settings, prior_min_sigma=0.005), stop=5,
                                 prior=prior((0.02, 0.0, 0.0))))
    narrow_moved = narrow.segment_array()[4, :, 0, 3] - plain[4, :, 0, 3]
    assert np.median(narrow_moved) > 1.5 * np.median(moved), (narrow_moved, moved)    # measured 6.3 and 3.5 mm


def test_the_tracker_widens_the_priors_kernels_and_not_the_callers(fist, tmp_path):
    from core.handtracking import HandTracker

    path, anatomy, segments, sequence, build_prior, _ = _still_hand_prior(fist, tmp_path)
    prior = build_prior([sequence])
    before = prior.sigma.copy()
    floor = HandTrackSettings().prior_min_sigma
    assert before.min() < floor < before.max()                        # five fist frames: 10-15.5 mm
    with open_recording(path) as rec:
        tracker = HandTracker(anatomy, segments, rec.calibration.K, rec.calibration.shape, HandTrackSettings(),
                              prior=prior)
    assert tracker.prior.sigma == pytest.approx(np.maximum(before, floor))   # the wider ones kept
    assert prior.sigma == pytest.approx(before)                       # the caller's prior unchanged
    with pytest.raises(InvalidInputError, match="prior_min_sigma"):
        HandTrackSettings(prior_min_sigma=0.0)


def test_the_tracker_draws_prior_samples_where_the_prior_acts(fist, tmp_path, monkeypatch):
    """``prior_samples`` per segment and level on the frames the prior's gate lets it act on, and
    ``samples`` on the others: a prior whose object lies 12 mm beside the index fingertip acts on
    every frame; with its object half a metre off (far from every fingertip), on none."""
    import core.handsampling as handsampling
    from core.handtracking import FINGERTIP_KEYPOINTS
    from core.kinematics import keypoints_from_segments
    from core.objects import box

    path, anatomy, segments, sequence, build_prior, _ = _still_hand_prior(fist, tmp_path)
    tip = keypoints_from_segments(anatomy, segments)[FINGERTIP_KEYPOINTS[1]]
    drawn = []
    sample_segments = handsampling.sample_segments

    def counting(kernels, ranges, n, rng, scale):
        drawn.append(n)
        return sample_segments(kernels, ranges, n, rng, scale)
    monkeypatch.setattr(handsampling, "sample_segments", counting)
    settings = HandTrackSettings(samples=12, prior_samples=20, levels=2, passes=1)
    assert HandTrackSettings().prior_samples == 2 * HandTrackSettings().samples      # 128 and 64
    for where, expected in ((tip + 0.012, 20), (tip + 0.5, 12)):
        drawn.clear()
        result = run(track_recording(path, settings, stop=3, prior=build_prior([sequence], mesh=box((0.01,) * 3, where))))
        assert all(result.prior_used) == (expected == 20) and any(result.prior_used) == (expected == 20)
        # three frames (the first one too, from its initial pose) of two levels each
        assert drawn == [expected] * 6, (where, drawn)
    for bad in (0, 3):
        with pytest.raises(InvalidInputError, match="prior_samples"):
            HandTrackSettings(prior_samples=bad, keep=5)


def _still_hand_prior(fist, tmp_path, contacts=None, mesh=None):
    """The fist's first frames with no skin from frame 2 and the object at the camera's origin, and
    a prior at the initial hand (``_prior_at``, no shift) with the given contacts and mesh."""
    from core.handtracking import initial_state
    from core.prior import TrainingSequence, build_prior

    path = _blue_with_object_pose(fist, tmp_path)
    with open_recording(path) as rec:
        anatomy, segments = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
    if contacts is None:
        contacts = tuple(np.zeros((0, 3)) for _ in range(16))
    sequence = TrainingSequence("held", anatomy, _prior_at(segments, (0.0, 0.0, 0.0)), np.arange(5), contacts)
    return path, anatomy, segments, sequence, build_prior, mesh


def test_a_prior_keeps_hidden_phalanges_out_of_its_object(fist, tmp_path):
    """Eq. 5.5's intersection term V4 with a prior: a closed 8 mm cube about the index fingertip,
    which the prior's own hand (the initial one) passes through. With no skin from frame 2, the
    prior alone (V2, ``contact_terms=False``) keeps the index's distal phalanx in the cube; with
    V4 the phalanx leaves it (its penetration, ``core.grasp.penetration_depth``, falls below a
    third)."""
    from core.graspmetrics import ObjectSurface
    from core.grasp import penetration_depth
    from core.handtracking import FINGERTIP_KEYPOINTS
    from core.kinematics import keypoints_from_segments
    from core.objects import box

    path, anatomy, segments, sequence, build_prior, _ = _still_hand_prior(fist, tmp_path)
    tip = keypoints_from_segments(anatomy, segments)[FINGERTIP_KEYPOINTS[1]]
    cube = box((0.008, 0.008, 0.008), tip, divisions=2)
    prior = build_prior([sequence], mesh=cube)
    surface = ObjectSurface(*cube)
    depth = {}
    for terms in (False, True):
        result = run(track_recording(path, HandTrackSettings(contact_terms=terms, passes=1), stop=6, prior=prior))
        assert all(result.prior_used) and not result.warnings
        depth[terms] = penetration_depth(surface, anatomy, 6, result.segment_array()[2:, 6])
    assert depth[False].min() > 0.003, depth                      # the prior's hand, in the cube
    assert depth[True].max() < depth[False].min() / 3, depth


def test_a_prior_attracts_distal_phalanges_to_its_contacts(fist, tmp_path):
    """Eq. 5.5's contact attraction V3 (eq. 5.7): the prior's hand is the initial one, its index
    fingertip's contacts lie 8 mm beside that tip. With no skin from frame 2 the tip moves toward
    them with ``contact_terms`` and does not approach them without. The prior's mesh, a single triangle, is open:
    V4 is left out and the result says so."""
    from core.handtracking import FINGERTIP_KEYPOINTS
    from core.kinematics import keypoints_from_segments
    from core.transforms import invert_transform

    path, anatomy, segments, _, build_prior, _ = _still_hand_prior(fist, tmp_path)
    tip = keypoints_from_segments(anatomy, segments)[FINGERTIP_KEYPOINTS[1]]
    side = invert_transform(segments[6])[:3, :3] @ np.array([0.0, 0.0, 1.0])   # camera z in the dp's frame
    target = tip + 0.008 * (segments[6][:3, :3] @ side)
    rng = np.random.default_rng(1)
    contacts = [np.zeros((0, 3))] * 16
    contacts[6] = target + rng.normal(0.0, 0.0005, (20, 3))
    _, _, _, sequence, _, _ = _still_hand_prior(fist, tmp_path, contacts=tuple(contacts))
    sequence.contact_anchor[6] = (invert_transform(segments[6]) @ np.append(tip, 1.0))[:3]
    triangle = (tip + np.array([[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]]), np.array([[0, 1, 2]]))
    prior = build_prior([sequence], mesh=triangle)
    moved = {}
    for terms in (False, True):
        result = run(track_recording(path, HandTrackSettings(contact_terms=terms, passes=1), stop=6, prior=prior))
        assert all(result.prior_used)
        tips = np.array([keypoints_from_segments(anatomy, p)[FINGERTIP_KEYPOINTS[1]] for p in result.segment_array()])
        moved[terms] = (tips[-1] - tip) @ (target - tip) / 0.008        # metres toward the contacts
        if terms:
            assert any("without the intersection term V4" in w and "not watertight" in w for w in result.warnings)
    # without V3 the tip does not approach the contacts; with it, it moves at least 3 mm closer
    assert moved[False] < 0.0015 and moved[True] > moved[False] + 0.003, moved


def test_a_prior_needs_the_object_pose(fist, tmp_path):
    from core.handtracking import initial_state
    from core.prior import TrainingSequence, build_prior

    path = _blue_with_object_pose(fist, tmp_path, object_pose=False)
    with open_recording(path) as rec:
        anatomy, segments = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
    empty = tuple(np.zeros((0, 3)) for _ in range(16))
    prior = build_prior([TrainingSequence("held", anatomy, _prior_at(segments, (0, 0, 0)), np.arange(5), empty)],
                        mesh=(np.zeros((3, 3)), np.array([[0, 1, 2]])))
    with pytest.raises(InvalidInputError, match=r"frame 0 has no /object/pose.*hoi track-object"):
        run(track_recording(path, FAST, stop=3, prior=prior))


def test_hoi_track_with_a_prior(fist, tmp_path):
    from core.handtracking import initial_state
    from core.prior import TrainingSequence, build_prior

    path = _blue_with_object_pose(fist, tmp_path)
    with open_recording(path) as rec:
        anatomy, segments = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
    empty = tuple(np.zeros((0, 3)) for _ in range(16))
    build_prior([TrainingSequence("held", anatomy, _prior_at(segments, (0, 0, 0)), np.arange(5), empty)],
                mesh=(np.zeros((3, 3)), np.array([[0, 1, 2]]))).save(tmp_path / "prior.npz")
    out = tmp_path / "track.mcap"
    done = hoi("track", path, "--prior", tmp_path / "prior.npz", "-o", out, "--frames", "0:3",
               "--samples", 16, "--levels", 3, "-q")
    assert done.returncode == 0, done.stderr
    # the user's --samples holds where the prior acts too (the default there: prior_samples, 128)
    assert "the prior acted on 3 of 3 frames" in done.stdout and "with 16 samples a segment" in done.stdout
    assert out.is_file()
    assert "widened to 15 mm while tracking" in done.stdout                # its kernels: 10-15.5 mm
    exact = hoi("track", path, "--prior", tmp_path / "prior.npz", "-o", out, "--frames", "0:2",
                "--samples", 16, "--levels", 2, "-q", "--prior-min-sigma", 1)
    assert exact.returncode == 0 and "widened" not in exact.stdout, exact.stderr
    refused = hoi("track", path, "--prior", tmp_path / "prior.npz", "-o", out, "--prior-min-sigma", 0)
    assert refused.returncode == 2 and "prior_min_sigma must be a positive number" in refused.stderr
    refused = hoi("track", path, "-o", out, "--prior-min-sigma", 10)
    assert refused.returncode == 2 and "give --prior PRIOR.npz too" in refused.stderr
    refused = hoi("track", path, "--object", path, "-o", out)
    assert refused.returncode == 2 and "give --prior PRIOR.npz too" in refused.stderr
    refused = hoi("track", path, "--prior", tmp_path / "prior.npz", "--correspondences", tmp_path / "none.json",
                  "-o", out)
    assert refused.returncode == 2 and "none.json: correspondence file not found" in refused.stderr


def test_hoi_track_prior_bad_arguments(fist, tmp_path):
    missing = hoi("track", fist, "--prior", tmp_path / "none.npz", "-o", tmp_path / "t.mcap")
    assert missing.returncode == 2 and "none.npz: prior not found" in missing.stderr
    path = _blue_with_object_pose(fist, tmp_path)
    from core.handtracking import initial_state
    from core.prior import TrainingSequence, build_prior

    with open_recording(path) as rec:
        anatomy, segments = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
    empty = tuple(np.zeros((0, 3)) for _ in range(16))
    build_prior([TrainingSequence("held", anatomy, _prior_at(segments, (0, 0, 0)), np.arange(5), empty)],
                mesh=(np.zeros((3, 3)), np.array([[0, 1, 2]]))).save(tmp_path / "prior.npz")
    no_pairs = hoi("track", path, "--prior", tmp_path / "prior.npz", "--mesh", tmp_path / "m.ply", "-o", tmp_path / "t.mcap")
    assert no_pairs.returncode == 2 and "give --correspondences PAIRS.json too" in no_pairs.stderr
    pairs = tmp_path / "pairs.json"
    pairs.write_text("{}")
    no_mesh = hoi("track", path, "--prior", tmp_path / "prior.npz", "--correspondences", pairs, "-o", tmp_path / "t.mcap")
    assert no_mesh.returncode == 2 and "carries no object mesh (attachment object.ply)" in no_mesh.stderr
    assert not (tmp_path / "t.mcap").exists()


def test_a_still_palm_stays_put_while_the_fingers_spread(tmp_path):
    """Occlusion level 0: the palm does not move while the fingers spread (frames 0-30). The
    proximal phalanges' proposals turn them about their knuckles and move their origins little
    (``core.handsampling.PROXIMAL_RANGES``); with a finger's full translations they slid to fit
    their data and pulled the palm along through the proximity constraints. Measured, the palm's
    largest error over these frames at the sampling seeds 0 / 1 / 2: 1.63 / 1.51 / 1.49 mm, with
    the full translations 3.13 / 3.63 / 2.58 mm."""
    path = tmp_path / "occlusion0.mcap"
    run(synth_capture("occlusion", path, frames=45, stop=31, resolution=(320, 240), occlusion_level=0))
    result = run(track_recording(path, HandTrackSettings()))
    est = segment_endpoints(result.segment_array(), result.anatomy.segment_lengths)
    palm = segment_errors(est, keypoint_endpoints(truth(path, len(result))))[:, 0]
    with open_recording(path) as rec:
        still = [rec.frame(i).hand_segments[0, :3, 3] for i in (0, len(result) - 1)]
    assert np.linalg.norm(still[1] - still[0]) < 1e-6           # the premise: the palm stays put
    assert palm.max() < 0.002, palm


def _observation(tracker, frame, segments):
    """The tracker's observation of ``frame`` within the region around the hand at ``segments``."""
    depth = np.asarray(frame.depth, dtype=float)
    return tracker.observe(depth, tracker._region(depth, frame_skin(frame, 0.15, color_first=True), segments))


def test_the_data_to_data_step_holds_a_still_palm_at_640x480(tmp_path):
    """Occlusion level 0 at 640x480 (the palm stays put while the fingers spread): the data-to-data
    ICP between two frames' skin points, applied to the true palm of the first, lands on the true
    palm of the second. Above ``MAX_HAND_POINTS`` the points are thinned on a pixel grid; every
    n-th point of the row-major list (before) thinned them along the rows only, with a different
    start in each frame. Measured over frames 1-7: 0.05-0.30 mm (mean 0.19), before 0.30-1.47 mm
    (mean 0.97)."""
    from core.handtracking import MAX_HAND_POINTS, HandTracker, initial_state

    path = tmp_path / "occlusion0_640.mcap"
    run(synth_capture("occlusion", path, frames=45, stop=8, resolution=(640, 480), occlusion_level=0))
    errors = []
    with open_recording(path) as rec:
        first = rec.frame(0)
        anatomy, initial = initial_state(first.hand_keypoints, rec.hand_side)
        tracker = HandTracker(anatomy, initial, rec.calibration.K, rec.calibration.shape, HandTrackSettings())
        points = []
        for i in range(8):
            frame = rec.frame(i)
            segments = np.asarray(frame.hand_segments)
            observation = _observation(tracker, frame, segments)
            points.append(tracker._hand_data(observation, segments[0]))
            assert len(points[-1]) <= MAX_HAND_POINTS
            assert observation.skin.sum() > 2 * MAX_HAND_POINTS     # the premise: the grid thins them
        for i in range(1, 8):
            before, after = (np.asarray(rec.frame(j).hand_segments) for j in (i - 1, i))
            tracker.current = before
            palm = tracker._data_motion(points[i - 1], points[i]) @ before[0]
            errors.append(1e3 * np.linalg.norm(palm[:3, 3] - after[0, :3, 3]))
    assert np.mean(errors) < 0.4 and np.max(errors) < 0.6, errors


def test_the_palm_proposal_is_narrowed():
    """palm_range_scale shrinks only the palm's kernel (the palm has no observation, thesis 4.3.1)."""
    from core.anatomy import default_anatomy
    from core.handsampling import default_ranges
    from core.handtracking import HandTracker
    from core.kinematics import HandPose, forward_kinematics

    anatomy = default_anatomy("right")
    palm = np.eye(4)
    palm[2, 3] = 0.7
    poses = forward_kinematics(anatomy, HandPose(palm, np.zeros((15, 3))))
    K = np.array([[525.0, 0, 160], [0, 525.0, 120], [0, 0, 1]])
    base = default_ranges(anatomy)
    tracker = HandTracker(anatomy, poses, K, (240, 320), HandTrackSettings(palm_range_scale=0.25))
    assert tracker.ranges[0].translation == pytest.approx(np.array(base[0].translation) * 0.25)
    assert tracker.ranges[0].rotation == pytest.approx(np.array(base[0].rotation) * 0.25)
    for s in range(1, 16):
        assert tracker.ranges[s] == base[s]


def test_skin_with_holes_in_the_depth_stays_skin():
    """frame_skin(color_first=True), the tracker's: a skin-coloured patch whose depth is 60 %
    missing (structured light on a fast finger) keeps every pixel that has depth as skin; the
    detector's filter over colour and depth together drops most of them."""
    from types import SimpleNamespace

    from core.handtracking import frame_skin

    color = np.zeros((40, 40, 3), np.uint8)
    color[:] = (40, 90, 200)                        # blue: not skin
    color[10:30, 10:30] = (220, 160, 130)           # skin colour
    depth = np.full((40, 40), 0.7)
    holes = np.random.default_rng(0).random((40, 40)) < 0.6
    depth[holes] = np.nan
    frame = SimpleNamespace(depth=depth, color=color)
    inside = np.zeros((40, 40), bool)
    inside[12:28, 12:28] = True
    ours = frame_skin(frame, 0.15, color_first=True)
    joint = frame_skin(frame, 0.15)
    assert ours[inside & ~holes].all()
    assert joint[inside & ~holes].mean() < 0.5
    outside = np.ones((40, 40), bool)
    outside[10:30, 10:30] = False
    assert not ours[outside].any() and not ours[holes].any()


def _palm_motion(tracker, frame, segments):
    """(mm, degrees) the global ICP moves the palm from ``segments`` on ``frame``."""
    from core.handsampling import apply_global_motion

    observation = _observation(tracker, frame, segments)
    moved = apply_global_motion(tracker._global_motion(segments, observation), segments)
    rotation = segments[0, :3, :3].T @ moved[0, :3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)))
    return 1e3 * np.linalg.norm(moved[0, :3, 3] - segments[0, :3, 3]), angle


def test_the_palm_template_keeps_the_icp_at_the_true_pose(fist):
    """The global ICP's palm learnt from the first frame's skin (``palm_template``) moves a hand
    at its true pose (the capture's ground truth, frames 3-7) less than the flat plate does."""
    from core.handtracking import HandTracker, initial_state

    with open_recording(fist) as rec:
        first = rec.frame(0)
        anatomy, initial = initial_state(first.hand_keypoints, rec.hand_side)
        trackers = {}
        for use in (False, True):
            tracker = HandTracker(anatomy, initial, rec.calibration.K, rec.calibration.shape,
                                  HandTrackSettings(palm_template=use))
            plate = tracker.palm_plate
            depth = np.asarray(first.depth, dtype=float)
            tracker.step(depth, frame_skin(first, 0.15, color_first=True))
            assert (tracker.palm_plate is plate) != use      # replaced only with the template
            trackers[use] = tracker
        moves = {use: np.array([_palm_motion(t, rec.frame(i), np.asarray(rec.frame(i).hand_segments))
                                for i in range(3, 8)]) for use, t in trackers.items()}
    plate_mm, template_mm = moves[False][:, 0].mean(), moves[True][:, 0].mean()
    plate_deg, template_deg = moves[False][:, 1].mean(), moves[True][:, 1].mean()
    # measured: the plate 2.0 mm and 1.25 degrees
    assert template_mm < 0.5 * plate_mm and template_deg < 0.5 * plate_deg, moves
    assert template_mm < 1.0 and template_deg < 0.6, moves      # measured 0.49 mm, 0.25 deg


def test_a_palm_template_off_in_depth_is_refused():
    """Skin lying well off the plate's face (a start off in depth) gives no template."""
    from core.anatomy import default_anatomy
    from core.handtracking import palm_plate, palm_template

    anatomy = default_anatomy("right")
    plate = palm_plate(anatomy)
    palm = np.eye(4)
    palm[:3, :3] = np.diag([1.0, -1.0, -1.0])       # +Z (palmar) toward the camera at the origin
    palm[2, 3] = 0.6
    half = 0.5 * anatomy.thickness[0]
    face = plate[0][plate[0][:, 2] > 0]
    for offset, accepted in ((0.001, True), (-0.0015, True), (0.005, False), (-0.005, False)):
        seen = face + [0.0, 0.0, offset]
        camera_points = seen @ palm[:3, :3].T + palm[:3, 3]
        template = palm_template(plate, camera_points, palm, float(anatomy.thickness[0]))
        assert (template is not None) == accepted, offset
        if accepted:
            points, normals = template
            # the seen side is the data, the far side the plate's
            assert np.isclose(np.median(points[normals[:, 2] > 0, 2]), half + offset)
            np.testing.assert_allclose(points[normals[:, 2] < 0, 2], -half)
    assert palm_template(plate, (face[:50] @ palm[:3, :3].T) + palm[:3, 3], palm, 0.03) is None


def test_the_palm_template_keeps_the_plate_where_no_skin_was_seen():
    from core.anatomy import default_anatomy
    from core.handtracking import palm_plate, palm_template

    anatomy = default_anatomy("right")
    plate = palm_plate(anatomy)
    palm = np.eye(4)
    palm[:3, :3] = np.diag([1.0, -1.0, -1.0])
    palm[2, 3] = 0.6
    face = plate[0][plate[0][:, 2] > 0]
    # only the palm's half on the thumb's side (+x) seen, 1 mm fuller than the plate
    seen = face[face[:, 0] > np.median(face[:, 0])] + [0.0, 0.0, 0.001]
    points, normals = palm_template(plate, seen @ palm[:3, :3].T + palm[:3, 3], palm, 0.03)
    near = points[normals[:, 2] > 0]
    half = 0.5 * anatomy.thickness[0]
    unseen = near[near[:, 0] < np.median(face[:, 0]) - 0.004]
    assert len(unseen) > 20 and np.allclose(unseen[:, 2], half)       # the plate, where unseen
    assert np.allclose(near[near[:, 0] > np.median(face[:, 0]) + 0.001, 2], half + 0.001)


def test_the_palm_template_leaves_out_fingers_over_the_palm():
    """Skin a phalanx covers in the image (a thumb curled over the palm) is not the palm's."""
    from core.anatomy import default_anatomy
    from core.handtracking import HandTracker
    from core.kinematics import HandPose, forward_kinematics

    anatomy = default_anatomy("right")
    palm = np.eye(4)
    palm[:3, :3] = np.diag([1.0, -1.0, -1.0])
    palm[2, 3] = 0.6
    poses = forward_kinematics(anatomy, HandPose(palm, np.zeros((15, 3))))
    K = np.array([[525.0, 0, 160], [0, 525.0, 120], [0, 0, 1]])
    tracker = HandTracker(anatomy, poses, K, (240, 320))
    on_fingers = poses[[3, 6, 9], :3, 3] + 0.005 * poses[[3, 6, 9], :3, 1]   # inside distal phalanges
    on_palm = palm[:3, 3] + palm[:3, :3] @ np.array([0.0, 0.03, 0.016])     # the palm's middle
    kept = tracker._off_the_fingers(np.vstack([on_fingers, on_palm]), poses)
    np.testing.assert_allclose(kept, on_palm[None])


def test_the_coverage_term_charges_a_finger_that_leaves_its_data(fist):
    """The thesis's likelihood ignores unexplained data (4.3.1): the middle finger moved onto the
    index finger's data scores about as well as at its true pose. The data-to-model term
    (``coverage_weight``) charges it for the middle finger's data it leaves (frame 4, truth)."""
    from core.handtracking import PHALANGES, HandTracker, initial_state
    from core.observation import segment_log_likelihood

    with open_recording(fist) as rec:
        first, frame = rec.frame(0), rec.frame(4)
        anatomy, initial = initial_state(first.hand_keypoints, rec.hand_side)
        tracker = HandTracker(anatomy, initial, rec.calibration.K, rec.calibration.shape, HandTrackSettings())
        segments = np.asarray(frame.hand_segments)
    observation = _observation(tracker, frame, segments)
    points = tracker._hand_data(observation, segments[0])
    owner = tracker._owners(points, segments, observation)
    middle = [7, 8, 9]
    assert all((owner == s).sum() >= 20 for s in middle)          # every phalanx has its own data
    moved = segments.copy()
    moved[middle, :3, 3] += segments[4, :3, 3] - segments[7, :3, 3]  # onto the index finger
    samples = np.stack([segments, moved], axis=1)                    # (16, 2, 4, 4): truth, moved
    scores = tracker._scores(observation, np.repeat(PHALANGES, 2), samples[1:].reshape(-1, 4, 4))
    thesis = np.array([segment_log_likelihood(scores.dhat[2 * (s - 1): 2 * s], scores.counted[2 * (s - 1): 2 * s],
                                              1.0, tracker.settings.sigma_obs) for s in middle])
    coverage = tracker._coverage(points, owner, samples)[middle]
    # measured: the thesis's term -0.65 (truth) against -1.35 (moved); the coverage -0.2 against -17.8
    assert thesis[:, 0].sum() - thesis[:, 1].sum() < 2.0, thesis
    assert coverage[:, 0].sum() > -1.0, coverage
    assert coverage[:, 0].sum() - coverage[:, 1].sum() > 10.0, coverage


def test_a_hidden_phalanx_owns_no_data(fist):
    """The data-to-model term's points go to the hand's visible surface (``_owners``): a phalanx
    just behind a wall of skin (3 mm) owns the wall's points in front of it; 15 mm behind, the
    wall hides it (self-occlusion, 4.3.2) and it owns none, although they lie within
    ``coverage_radius`` of it (nearest in 3D it would own them and be pulled onto them)."""
    from core.handtracking import HandTracker, initial_state
    from core.transforms import make_transform, rot_x

    with open_recording(fist) as rec:
        anatomy, initial = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
        K, shape = rec.calibration.K, rec.calibration.shape
    tracker = HandTracker(anatomy, initial, K, shape, HandTrackSettings())
    wall = 0.5
    observation = tracker.observe(np.full(shape, wall), np.ones(shape, dtype=bool))
    points = observation.points.reshape(-1, 3).astype(float)
    radius = tracker.coverage_shapes.radius_z[5]
    owned = {}
    for behind in (0.003, 0.015):
        segments = np.repeat(make_transform(np.eye(3), [0.0, 0.0, 9.0])[None], 16, axis=0)   # far away
        # index_ip along the image's y axis, its front surface ``behind`` the wall
        segments[5] = make_transform(rot_x(0.0), [0.0, -0.01, wall + behind + radius])
        # the wall's points in front of the phalanx: ``behind`` from its surface
        near = (np.abs(points[:, 0]) < 0.004) & (points[:, 1] > -0.008) & (points[:, 1] < 0.01)
        owned[behind] = int((tracker._owners(points[near], segments, observation) == 5).sum())
    assert owned[0.003] > 20, owned
    assert owned[0.015] == 0, owned


@pytest.fixture(scope="module")
def hidden_fingers(tmp_path_factory):
    """The first 16 frames of the occlusion sequence at level 4 (two thirds of every finger behind
    an occluder while the hand spreads), 320x240."""
    path = tmp_path_factory.mktemp("hold") / "occlusion4.mcap"
    run(synth_capture("occlusion", path, frames=45, stop=16, resolution=(320, 240), occlusion_level=4))
    return path


def test_hidden_fingers_keep_their_joints(hidden_fingers):
    """Behind the occluder the thesis's constraints leave the fingers' middle and distal
    phalanges free within their soft ranges; the hold keeps them at their predicted joint
    rotations. Over frames 4-15 of the spreading hand (ground truth: straight fingers) their
    error stays under half of what it is without it (measured with 15 levels: 4.1 against
    10.7 mm; over the whole sequence the level's mean frame error is 3.06 against 8.49 mm. With
    10 levels: 4.0 against 7.6 and 3.75 against 6.73; over frames 4-7 alone the two are closer,
    3.6 against 4.3 mm with 15 levels, as the fingers have not curled yet)."""
    errors = {}
    for hold in (False, True):
        result = run(track_recording(hidden_fingers, HandTrackSettings(hold=hold, passes=1)))
        est = segment_endpoints(result.segment_array(), result.anatomy.segment_lengths)
        e = segment_errors(est, keypoint_endpoints(truth(hidden_fingers, len(result))))
        errors[hold] = float(e[4:, [5, 6, 8, 9, 11, 12]].mean())          # index, middle, ring ip and dp
    assert errors[True] < 0.5 * errors[False], errors


def test_a_held_phalanx_keeps_the_predicted_joint_exactly(hidden_fingers, monkeypatch):
    """The fully hidden middle and distal phalanges of the index, middle and ring fingers are
    carried by the predicted joint transform from their parent's sample: in every frame their
    pose relative to their parent is the prediction's (to rounding); without the hold it is not."""
    from core.handtracking import HandTracker
    from core.transforms import invert_transform

    hidden = [5, 6, 8, 9, 11, 12]
    parent = np.array([SEGMENT_PARENT[s] for s in hidden])

    def relative(poses):
        return invert_transform(poses[parent]) @ poses[hidden]

    for hold in (True, False):
        predictions = []
        original = HandTracker.predict

        def predict(self, observation, beyond=None):
            predictions.append(original(self, observation, beyond))
            return predictions[-1]
        monkeypatch.setattr(HandTracker, "predict", predict)
        result = run(track_recording(hidden_fingers, HandTrackSettings(hold=hold, passes=1, smooth_frames=0), stop=4))
        monkeypatch.undo()
        gap = np.array([np.abs(relative(est) - relative(pred)).max()
                        for est, pred in zip(result.segment_array(), predictions)])
        if hold:
            assert gap.max() < 1e-9, gap
        else:
            assert gap[1:].min() > 1e-3, gap


def test_a_prior_acting_replaces_the_hold(hidden_fingers, tmp_path):
    """While a prior acts it is the hidden phalanges' evidence (thesis 5.6.1), so the hold stands
    aside: with the prior the tracks with and without ``hold`` are the same, without it they
    differ (the fixture hides two thirds of every finger)."""
    from core.handtracking import FINGERTIP_KEYPOINTS, initial_state
    from core.kinematics import keypoints_from_segments
    from core.objects import box
    from core.prior import TrainingSequence, build_prior

    def with_pose(i, fields):
        fields["object_pose"] = np.eye(4)
    path = rewrite(hidden_fingers, tmp_path / "hidden_object.mcap", with_pose)
    with open_recording(path) as rec:
        anatomy, segments = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
    tip = keypoints_from_segments(anatomy, segments)[FINGERTIP_KEYPOINTS[1]]
    empty = tuple(np.zeros((0, 3)) for _ in range(16))
    prior = build_prior([TrainingSequence("held", anatomy, _prior_at(segments, (0.0, 0.0, 0.0)), np.arange(5), empty)],
                        mesh=box((0.01, 0.01, 0.01), tip + np.array([0.012, 0.0, 0.0])))
    tracks = {}
    for hold in (False, True):
        # the default N and levels: with fewer, the exact prediction of the still start wins anyway
        settings = HandTrackSettings(hold=hold)
        tracks[hold, "prior"] = run(track_recording(path, settings, stop=3, prior=prior))
        tracks[hold, "none"] = run(track_recording(path, settings, stop=3)).segment_array()
    assert all(tracks[hold, "prior"].prior_used for hold in (False, True))
    np.testing.assert_array_equal(tracks[False, "prior"].segment_array(), tracks[True, "prior"].segment_array())
    assert not np.allclose(tracks[False, "none"], tracks[True, "none"])


def _tracker_after_first_frame(path, settings=None):
    """A HandTracker on ``path`` that has tracked its first frame (initial keypoints, template)."""
    from core.handtracking import HandTracker, initial_state

    with open_recording(path) as rec:
        first = rec.frame(0)
        anatomy, initial = initial_state(first.hand_keypoints, rec.hand_side)
        tracker = HandTracker(anatomy, initial, rec.calibration.K, rec.calibration.shape, settings or HandTrackSettings())
        tracker.step(np.asarray(first.depth, dtype=float), frame_skin(first, 0.15, color_first=True))
    return tracker


def test_the_knuckles_band_lies_between_the_knuckles_and_the_proximal_primitives(fist):
    """``_in_knuckle_band``: in the palm's frame, from 10 mm before each finger's knuckle to where
    its proximal phalanx's primitive starts; not the palm's middle, the wrist or the finger beyond."""
    from core.handpatches import PROXIMAL_START
    from core.handtracking import KNUCKLE_BAND_BELOW

    tracker = _tracker_after_first_frame(fist)
    anatomy, palm = tracker.anatomy, tracker.current[0]
    knuckle = anatomy.rest_keypoints[9, :2]                 # the middle finger's MCP
    start = PROXIMAL_START[7] * anatomy.segment_lengths[7]
    along = {"knuckle": 0.0, "just below": -0.8 * KNUCKLE_BAND_BELOW, "primitive's start": 0.9 * start,
             "palm's middle": -0.5 * knuckle[1], "beyond": 1.2 * start}
    local = np.array([[knuckle[0], knuckle[1] + dy, 0.0] for dy in along.values()])
    inside = tracker._in_knuckle_band(palm, local @ palm[:3, :3].T + palm[:3, 3])
    assert dict(zip(along, inside)) == {"knuckle": True, "just below": True, "primitive's start": True,
                                        "palm's middle": False, "beyond": False}


def test_the_knuckles_are_released_only_with_hidden_fingers_and_a_seen_palm(fist):
    """The gate of ``knuckle_release``: shut while the fingers are seen (the last frame's share
    an object hides under ``KNUCKLE_RELEASE_HIDDEN``), while the palm's template has no skin
    points over it, and when the setting is off; open with hidden fingers over a seen palm."""
    from core.handtracking import KNUCKLE_RELEASE_HIDDEN

    tracker = _tracker_after_first_frame(fist)
    palm = tracker.current[0]
    template = tracker._palm_points(palm)
    seen = template + 0.001 * palm[:3, 2]                  # skin 1 mm over every template point
    in_band = tracker._in_knuckle_band(palm, template)
    tracker.fingers_behind_object = KNUCKLE_RELEASE_HIDDEN - 0.01
    assert tracker._released_knuckles(palm, template, seen) is None
    tracker.fingers_behind_object = 1.0
    released = tracker._released_knuckles(palm, template, seen)
    assert released is not None and np.array_equal(released, in_band) and 0 < released.sum() < len(template)
    assert tracker._released_knuckles(palm, template, seen[in_band]) is None     # only the band seen
    off = _tracker_after_first_frame(fist, HandTrackSettings(knuckle_release=False))
    off.fingers_behind_object = 1.0
    assert off._released_knuckles(palm, template, seen) is None


def test_released_knuckles_hold_the_palm_behind_hidden_fingers(hidden_fingers):
    """Occlusion level 4 (two thirds of every finger hidden, the hand spreading): the data-to-model
    ICP started at the true pose moves the palm less with the knuckles' band left out, whose skin
    moves with the fingers. Measured over frames 2-14, mean 0.17 against 0.33 mm (the whole
    sequence's 45 frames: 0.20 against 0.41; tracked, its palm stays within 1.0 mm against up to
    3.0, and the level's mean frame error falls from 3.06 to 2.00 mm)."""
    from core.handtracking import KNUCKLE_RELEASE_HIDDEN

    moves = {}
    for release in (False, True):
        tracker = _tracker_after_first_frame(hidden_fingers, HandTrackSettings(knuckle_release=release))
        with open_recording(hidden_fingers) as rec:
            second = rec.frame(1)
            tracker.step(np.asarray(second.depth, dtype=float), frame_skin(second, 0.15, color_first=True))
            # the gate's premise, as the tracker measures it (0.77 over the sequence)
            assert tracker.fingers_behind_object >= KNUCKLE_RELEASE_HIDDEN, tracker.fingers_behind_object
            moves[release] = np.array([_palm_motion(tracker, rec.frame(i), np.asarray(rec.frame(i).hand_segments))[0]
                                       for i in range(2, 16, 2)])
    assert moves[True].mean() < 0.7 * moves[False].mean(), moves


def test_resuming_from_the_true_past_tracks_the_next_frame_near_the_truth(fist):
    """``HandTracker.resume`` hands the tracker the poses of the last two frames (here the
    capture's ground truth, which the tracker never read) and the last frame's data: it goes on
    from exactly those, and the next frame lands near the truth."""
    tracker = _tracker_after_first_frame(fist, FAST)
    anatomy = tracker.anatomy
    with open_recording(fist) as rec:
        before, last, frame = rec.frame(4), rec.frame(5), rec.frame(6)
        given = last.hand_segments.copy()
        tracker.resume(before.hand_segments, given, np.asarray(last.depth, dtype=float),
                       frame_skin(last, 0.15, color_first=True))
        given[:, :3, 3] += 1.0                                  # the tracker keeps its own copy
        assert np.allclose(tracker.current, last.hand_segments) and np.allclose(tracker.previous, before.hand_segments)
        assert len(tracker.last_data) > 300                     # the last frame's hand points, for the ICP
        estimate, _ = tracker.step(np.asarray(frame.depth, dtype=float), frame_skin(frame, 0.15, color_first=True))
    error = segment_errors(segment_endpoints(estimate, anatomy.segment_lengths),
                           segment_endpoints(frame.hand_segments, anatomy.segment_lengths)).mean()
    assert error < 0.0015, error        # measured 0.63 mm (the benchmark's frames: about 1.1 mm)


def test_resume_checks_its_poses(fist):
    from core.handtracking import HandTracker, initial_state

    with open_recording(fist) as rec:
        first = rec.frame(0)
        anatomy, initial = initial_state(first.hand_keypoints, rec.hand_side)
        tracker = HandTracker(anatomy, initial, rec.calibration.K, rec.calibration.shape, FAST)
        with pytest.raises(InvalidInputError, match="previous segment poses .* \\(16, 4, 4\\), not \\(15, 4, 4\\)"):
            tracker.resume(initial[:15], initial)
        bad = initial.copy()
        bad[3, 0, 3] = np.nan
        with pytest.raises(InvalidInputError, match="current segment poses .*NaN"):
            tracker.resume(initial, bad)
        with pytest.raises(InvalidInputError, match="depth and skin to resume from must be"):
            tracker.resume(2 * initial, initial, np.zeros((10, 10)), np.zeros((10, 10), dtype=bool))
        # a refused resume leaves the tracker as it was
        assert tracker.previous is None and np.array_equal(tracker.current, initial)


def test_a_fresh_tracker_resumed_with_the_last_frame_makes_its_palm_template_there(fist):
    """Resumed before its first step, the tracker makes the palm's ICP surface from the frame the
    given poses belong to (not from the next frame at the last frame's pose)."""
    from core.handtracking import HandTracker, initial_state

    with open_recording(fist) as rec:
        anatomy, _ = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
        last = rec.frame(3)
        tracker = HandTracker(anatomy, last.hand_segments, rec.calibration.K, rec.calibration.shape, FAST)
        plate = tracker.palm_plate[0].copy()
        tracker.resume(rec.frame(2).hand_segments, last.hand_segments)      # no data: nothing made yet
        assert tracker.first and tracker.previous is None and np.array_equal(tracker.palm_plate[0], plate)
        before = rec.frame(2).hand_segments
        tracker.resume(before, last.hand_segments, np.asarray(last.depth, dtype=float),
                       frame_skin(last, 0.15, color_first=True))
    assert not tracker.first and np.allclose(tracker.previous, before)
    assert tracker.palm_plate[0].shape != plate.shape or not np.allclose(tracker.palm_plate[0], plate)


def test_track_recording_resumes_from_given_poses_instead_of_keypoints(fist, tmp_path):
    """``resume``: the hand and the true poses of frames 3 and 4 (read from the capture's ground
    truth, which the tracker never sees) start the tracking at frame 5, which needs no keypoints;
    the frames land near the truth and the result holds frames 5-6 only."""
    from core.anatomy import default_anatomy
    from core.handtracking import TrackResume, initial_state

    bare = tmp_path / "no_keypoints.mcap"
    rewrite(fist, bare, lambda i, fields: fields.update(hand_keypoints=None))
    with open_recording(fist) as rec:
        anatomy, _ = initial_state(rec.frame(0).hand_keypoints, rec.hand_side)
        before, last = rec.frame(3).hand_segments, rec.frame(4).hand_segments
        true = [rec.frame(i).hand_keypoints for i in (5, 6)]
    result = run(track_recording(bare, FAST, start=5, stop=7, resume=TrackResume(anatomy, before, last)))
    assert result.frames == [5, 6] and result.anatomy is anatomy
    errors = segment_errors(segment_endpoints(result.segment_array(), anatomy.segment_lengths),
                            keypoint_endpoints(np.array(true))).mean(axis=1)
    assert errors.max() < 0.0015, errors        # measured 0.31 and 0.63 mm
    # with a second pass, frame 5 is predicted from the given frame 4 and the first pass's frame 6
    two_passes = HandTrackSettings(samples=FAST.samples, levels=FAST.levels, passes=2, smooth_frames=0)
    two = run(track_recording(bare, two_passes, start=5, stop=7, resume=TrackResume(anatomy, before, last)))
    assert two.frames == [5, 6]
    np.testing.assert_array_equal(two.segments[1], result.segments[1])
    errors = segment_errors(segment_endpoints(two.segment_array(), anatomy.segment_lengths),
                            keypoint_endpoints(np.array(true))).mean(axis=1)
    assert errors.max() < 0.0015, errors
    with pytest.raises(InvalidInputError, match="frame 0 has none"):
        run(track_recording(bare, FAST, start=0, resume=TrackResume(anatomy, None, last)))
    with pytest.raises(InvalidInputError, match="keypoints to start from or the poses to resume from"):
        run(track_recording(fist, FAST, init_keypoints=true[0], start=5, resume=TrackResume(anatomy, None, last)))
    with pytest.raises(InvalidInputError, match=r"current segment poses .*frame 4.*\(15, 4, 4\)"):
        run(track_recording(bare, FAST, start=5, resume=TrackResume(anatomy, None, last[:15])))
    with pytest.raises(InvalidInputError, match="must be an Anatomy"):
        run(track_recording(bare, FAST, start=5, resume=TrackResume(default_anatomy("right").to_json(), None, last)))


def test_hoi_track_resume_goes_on_from_an_earlier_track(fist, tmp_path):
    """``hoi track --resume TRACK.mcap --frames A:B``: the earlier track's hand and its poses on
    frames A-2 and A-1 (paired by timestamp) start the new one; refusals name what is missing."""
    from core.handtracking import read_resume

    first = tmp_path / "first.mcap"
    done = hoi("track", fist, "-o", first, "--frames", "0:4", "--samples", "16", "--levels", "2", "-q")
    assert done.returncode == 0, done.stderr
    resume = read_resume(first, fist, 4)
    with open_recording(first) as track:
        poses = [track.frame(i).hand_segments for i in (2, 3)]
        anatomy = track.attachment("hand_anatomy.json").decode()
    assert np.allclose(resume.previous, poses[0]) and np.allclose(resume.current, poses[1])
    assert resume.anatomy.to_json() == anatomy
    assert read_resume(first, fist, 1).previous is None        # frame 0 has no frame before it
    second = tmp_path / "second.mcap"
    done = hoi("track", fist, "--resume", first, "--frames", "4:6", "-o", second, "--samples", "16",
               "--levels", "2", "-q")
    assert done.returncode == 0, done.stderr
    with open_recording(second) as track, open_recording(fist) as rec:
        assert track.frame_count == 2
        assert [int(t) for t in track.timestamps_ns] == [int(rec.timestamps_ns[i]) for i in (4, 5)]
    # refusals: the frame before is not in the track; no frame before; the track overwritten
    refused = hoi("track", fist, "--resume", first, "--frames", "6:8", "-o", tmp_path / "x.mcap")
    assert refused.returncode != 0 and "has no hand pose on frame 5" in refused.stderr
    refused = hoi("track", fist, "--resume", first, "--frames", "0:2", "-o", tmp_path / "x.mcap")
    assert refused.returncode != 0 and "A >= 1" in refused.stderr
    refused = hoi("track", fist, "--resume", first, "--frames", "4:6", "-o", first)
    assert refused.returncode != 0 and "would overwrite the track it resumes from" in refused.stderr
    refused = hoi("track", fist, "--resume", fist, "--frames", "4:6", "-o", tmp_path / "x.mcap")
    assert refused.returncode != 0 and "has no hand_anatomy.json" in refused.stderr
    assert not (tmp_path / "x.mcap").exists()


def _spread_hand_facing_camera(anatomy, distance=0.5):
    """(16, 4, 4) the spread hand of ``core.scenarios`` with its palm toward the camera."""
    from core.kinematics import HandPose, forward_kinematics
    from core.scenarios import SPREAD, _palm_facing_camera

    return forward_kinematics(anatomy, HandPose(_palm_facing_camera(distance, anatomy), SPREAD))


def test_the_broadness_fitted_to_a_frame_is_that_of_the_primitives_seen():
    """``fit_broadness`` on a depth image of the tracker's own primitives at 0.92 times the
    anatomy's thickness (the default ratio is 1.1) finds 0.92, and keeps the default where no
    skin is seen."""
    from core.anatomy import default_anatomy
    from core.handpatches import render_full, tracker_shapes
    from core.handtracking import HandTracker

    anatomy = default_anatomy("right")
    poses = _spread_hand_facing_camera(anatomy)
    K = np.array([[525.0, 0, 160], [0, 525.0, 120], [0, 0, 1]])
    depth = render_full(tracker_shapes(anatomy, 1.0, 0.92), poses, K, (240, 320)).astype(float)
    depth[~np.isfinite(depth)] = 0.0
    tracker = HandTracker(anatomy, poses, K, (240, 320), HandTrackSettings(fit_broadness=True))
    assert tracker.broadness is None
    observation = tracker.observe(depth, depth > 0)
    assert tracker.fit_broadness(observation, poses) == pytest.approx(0.92, abs=0.02)
    assert tracker.broadness == pytest.approx(0.92, abs=0.02)
    other = HandTracker(anatomy, poses, K, (240, 320), HandTrackSettings(fit_broadness=True))
    assert other.fit_broadness(other.observe(depth, np.zeros(depth.shape, dtype=bool)), poses) is None
    assert other.broadness is None


def test_tracking_fits_the_broadness_on_the_first_frame_when_asked(tmp_path):
    """With ``fit_broadness`` the result carries the broadness fitted on the first frame; the
    synthetic hand's fingers, cut apart where they touch, are narrower than the default 1.1
    (measured on the benchmark's captures: 0.98-1.06). A given broadness is kept; by default the
    tracker keeps the default ratio (None)."""
    path = tmp_path / "occlusion0.mcap"
    run(synth_capture("occlusion", path, frames=45, stop=2, resolution=(320, 240), occlusion_level=0))
    fitted = run(track_recording(path, HandTrackSettings(levels=2, fit_broadness=True)))
    assert 0.9 < fitted.broadness < 1.08
    given = run(track_recording(path, HandTrackSettings(levels=2, fit_broadness=True, broadness_scale=1.1)))
    assert given.broadness == 1.1
    default = run(track_recording(path, HandTrackSettings(levels=2)))
    assert default.broadness is None


def test_the_data_to_model_icp_pulls_back_a_model_that_spills_over_the_silhouette(tmp_path):
    """Occlusion level 0 at 640x480, frames 1-5: the true hand moved 3 mm along itself toward the
    fingertips and corrected by the data-to-model ICP. Matched only data to model, the points of
    the flat hand all find model points straight below them and the shift stays (2.8 mm measured);
    the overhang pairs pull the fingertips back over their silhouette (1.84-1.93 mm left)."""
    from core.handtracking import HandTracker, initial_state

    path = tmp_path / "occlusion0_640.mcap"
    run(synth_capture("occlusion", path, frames=45, stop=6, resolution=(640, 480), occlusion_level=0))
    left = {}
    with open_recording(path) as rec:
        first = rec.frame(0)
        anatomy, initial = initial_state(first.hand_keypoints, rec.hand_side)
        for overhang in (False, True):
            tracker = HandTracker(anatomy, initial, rec.calibration.K, rec.calibration.shape,
                                  HandTrackSettings(icp_overhang=overhang))
            tracker.step(np.asarray(first.depth, dtype=float), frame_skin(first, 0.15, color_first=True))
            left[overhang] = []
            for i in range(1, 6):
                frame = rec.frame(i)
                segments = np.asarray(frame.hand_segments)
                shifted = segments.copy()
                shifted[:, :3, 3] += 0.003 * segments[0, :3, 1]     # along the palm, toward the fingers
                correction = tracker._global_motion(shifted, _observation(tracker, frame, segments))
                palm = (correction @ shifted[0])[:3, 3]
                left[overhang].append(1e3 * np.linalg.norm(palm - segments[0, :3, 3]))
    assert min(left[False]) > 2.5, left
    assert max(left[True]) < 2.2, left


def test_overhang_pairs_are_the_model_points_off_the_skin_that_nothing_hides():
    """``_overhang_pairs``: a model point over skin pairs with nothing, one over the background
    with its nearest data point within OVERHANG_DISTANCE, one behind an object (non-skin depth in
    front of it, 4.3.2) with nothing."""
    from core.anatomy import default_anatomy
    from core.handtracking import OVERHANG_DISTANCE, HandTracker

    anatomy = default_anatomy("right")
    poses = _spread_hand_facing_camera(anatomy)
    K = np.array([[500.0, 0, 50], [0, 500.0, 50], [0, 0, 1]])
    depth = np.zeros((100, 100))
    depth[40:60, 40:60] = 0.5           # skin
    depth[40:60, 70:80] = 0.3           # an object in front
    tracker = HandTracker(anatomy, poses, K, (100, 100), HandTrackSettings())
    skin = np.zeros(depth.shape, dtype=bool)
    skin[40:60, 40:60] = True
    observation = tracker.observe(depth, skin)

    def at(u, v, z=0.5):                # the camera-frame point seen at pixel (u, v), depth z
        return np.array([(u - 50) * z / 500.0, (v - 50) * z / 500.0, z])

    data = np.array([at(59, 50)])       # the skin's right edge
    over_skin, over_background, behind_object = at(50, 50), at(61, 50), at(75, 50)
    model = np.array([over_skin, over_background, behind_object])
    pairs = tracker._overhang_pairs(data, model, np.eye(4), observation)
    assert pairs is not None
    assert np.allclose(pairs[1], [over_background]) and np.allclose(pairs[0], data)
    assert np.linalg.norm(over_background - data[0]) < OVERHANG_DISTANCE
    far = np.array([at(68, 50)])        # 9 pixels (9 mm) beyond the edge: out of reach
    assert tracker._overhang_pairs(data, far, np.eye(4), observation) is None
