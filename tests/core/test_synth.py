"""core.synth and ``hoi synth-capture``: recordings with the scenario's ground truth, determinism, errors."""

import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.errors import ExportError, InvalidInputError
from core.jobs import run
from core.synth import kinect_calibration, parse_resolution, synth_capture

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / ".venv" / "bin" / "hoi"
SAMPLES = ROOT / "sample_scenes" / "recordings"
TINY = (64, 48)


def capture(path, scenario="fist", frames=10, resolution=TINY, **kw):
    return run(synth_capture(scenario, path, frames=frames, resolution=resolution, **kw))


def decoded(path, start=0, stop=None):
    from core.recording import open_recording

    with open_recording(path) as rec:
        return [(f.timestamp_ns, f.depth.copy(), f.color.copy()) for f in rec.iter_frames(start, stop)]


def assert_same_frames(a, b):
    assert len(a) == len(b)
    for (ta, da, ca), (tb, db, cb) in zip(a, b):
        assert ta == tb
        np.testing.assert_array_equal(da, db)
        np.testing.assert_array_equal(ca, cb)


def hoi(*args):
    command = [str(LAUNCHER)] if LAUNCHER.exists() else [sys.executable, "-m", "core.cli"]
    return subprocess.run(command + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True)


def test_kinect_like_calibration():
    c = kinect_calibration((640, 480))
    np.testing.assert_allclose(c.K, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    c = kinect_calibration("320x240")
    np.testing.assert_allclose(c.K, [[262.5, 0, 159.5], [0, 262.5, 119.5], [0, 0, 1]])
    assert (c.width, c.height) == (320, 240)


def test_a_capture_reads_back_with_the_scenarios_ground_truth(tmp_path):
    from core.handmodel import angles_to_dict
    from core.kinematics import forward_kinematics, keypoints_from_segments
    from core.recording import open_recording
    from core.scenarios import make_scenario

    out = tmp_path / "fist.mcap"
    steps = list(synth_capture("fist", out, frames=10, resolution=TINY, seed=3))
    assert steps[0][2].startswith("building") and [s[0] for s in steps[1:]] == list(range(1, 11))
    scenario = make_scenario("fist", frames=10, seed=3)
    segments = forward_kinematics(scenario.anatomy, scenario.hand)
    keypoints = keypoints_from_segments(scenario.anatomy, segments)
    with open_recording(out) as rec:
        assert rec.frame_count == 10 and rec.ground_truth and rec.hand_side == "right"
        np.testing.assert_allclose(rec.calibration.K, kinect_calibration(TINY).K)
        assert "synth-capture fist" in rec.source
        for i, frame in enumerate(rec.iter_frames()):
            assert frame.timestamp_ns == round(i * 1e9 / 30)
            np.testing.assert_allclose(frame.hand_keypoints, keypoints[i], atol=1e-9)
            np.testing.assert_allclose(frame.hand_segments, segments[i], atol=1e-9)
            expected = angles_to_dict(scenario.hand.angles[i])
            assert frame.hand_joints.keys() == expected.keys()
            np.testing.assert_allclose(list(frame.hand_joints.values()), list(expected.values()), atol=1e-12)
            assert frame.object_pose is None and frame.color.shape == (48, 64, 3)
            assert np.isfinite(frame.depth).sum() > 20           # the hand is seen
        assert rec.object_mesh() is None


def test_an_object_scenario_carries_pose_articulation_and_the_rest_mesh(tmp_path, monkeypatch):
    """An object's ground truth, with a scenario scripted here (independent of the scripted ones)."""
    from core import scenarios
    from core.anatomy import default_anatomy
    from core.kinematics import HandPose
    from core.objects import make_object
    from core.recording import open_recording
    from core.transforms import make_transform, rot_x

    frames = 6
    phone = make_object("phone")
    (name, articulation), = phone.articulations.items()
    lo, hi = articulation.limits
    palm = np.broadcast_to(make_transform(rot_x(np.pi), [0.1, 0.0, 0.6]), (frames, 4, 4)).copy()
    pose = np.broadcast_to(make_transform(rot_x(-1.2), [-0.05, 0.02, 0.55]), (frames, 4, 4)).copy()
    pose[:, 0, 3] += np.linspace(0, 0.02, frames)
    values = np.linspace(lo, hi, frames)

    def fake(name_, frames=None, anatomy=None, seed=0, occlusion_level=0, **options):
        anatomy = anatomy or default_anatomy()
        return scenarios.Scenario("test", 30.0, anatomy, "right", HandPose(palm, np.zeros((frames, 15, 3))),
                                  object=phone, object_pose=pose, articulation={name: values})

    monkeypatch.setattr(scenarios, "make_scenario", fake)
    out = tmp_path / "phone.mcap"
    summary = capture(out, "phone", frames=frames, resolution=(96, 72), noise="none")
    assert summary.object == "phone" and summary.frames == frames
    with open_recording(out) as rec:
        for i, frame in enumerate(rec.iter_frames()):
            np.testing.assert_allclose(frame.object_pose, pose[i], atol=1e-9)
            assert frame.articulation == pytest.approx({name: values[i]})
        v, f = rec.object_mesh()
        rest_v, rest_f, _ = phone.mesh(None)
        np.testing.assert_allclose(v, rest_v, atol=1e-6)
        np.testing.assert_array_equal(f, rest_f)


def test_without_noise_the_depth_is_the_rendered_depth_in_millimetres(tmp_path):
    from core.anatomy import default_anatomy
    from core.handmesh import hand_mesh, skin_vertices
    from core.kinematics import forward_kinematics
    from core.render import Renderer
    from core.scenarios import make_scenario

    out = tmp_path / "clean.mcap"
    capture(out, frames=10, noise="none")
    scenario = make_scenario("fist", frames=10)
    anatomy = default_anatomy()
    mesh = hand_mesh(anatomy)
    renderer = Renderer(kinect_calibration(TINY))
    segments = forward_kinematics(anatomy, scenario.hand)
    for i, (_, depth, _) in enumerate(decoded(out)):
        expected = renderer.render(skin_vertices(mesh, anatomy, segments[i]), mesh.faces, (1, 1, 1)).depth
        np.testing.assert_array_equal(np.isnan(depth), np.isnan(expected))
        hit = np.isfinite(expected)
        np.testing.assert_allclose(depth[hit], np.rint(expected[hit] * 1000) / 1000, atol=1e-6)


def test_the_same_seed_gives_the_same_frames_and_another_seed_others(tmp_path):
    a, b, c = (tmp_path / f"{n}.mcap" for n in "abc")
    capture(a, seed=5)
    capture(b, seed=5)
    capture(c, seed=6)
    assert_same_frames(decoded(a), decoded(b))
    depth_a = np.nan_to_num(np.stack([d for _, d, _ in decoded(a)]))
    depth_c = np.nan_to_num(np.stack([d for _, d, _ in decoded(c)]))
    assert not np.array_equal(depth_a, depth_c)


def test_a_frame_range_renders_exactly_those_frames_of_the_full_capture(tmp_path):
    full, part = tmp_path / "full.mcap", tmp_path / "part.mcap"
    capture(full, seed=2)
    summary = capture(part, seed=2, start=4, stop=7)
    assert summary.frames == 3 and summary.scenario_frames == 10
    assert_same_frames(decoded(part), decoded(full, 4, 7))


def test_the_sensor_model_is_used_motion_artefacts_included(tmp_path):
    clean, noisy = tmp_path / "clean.mcap", tmp_path / "noisy.mcap"
    capture(clean, frames=12, resolution=(160, 120), noise="none")
    summary = capture(noisy, frames=12, resolution=(160, 120), noise="default,motion_band=1,motion_drop=1")
    assert 0 < summary.missing_fraction < 0.5
    missing_clean = sum(np.isnan(d).sum() for _, d, _ in decoded(clean))
    missing_noisy = sum(np.isnan(d).sum() for _, d, _ in decoded(noisy))
    assert missing_noisy > missing_clean
    assert set(summary.timings) == {"skinning", "scene build + ray casting", "motion", "sensor", "writing"}


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(scenario_name="fsit"), InvalidInputError, "unknown scenario 'fsit'"),
    (dict(resolution="320x"), InvalidInputError, "expected WIDTHxHEIGHT"),
    (dict(resolution=(0, 240)), InvalidInputError, "must lie in 8..4096"),
    (dict(occlusion_level=7), InvalidInputError, "0 (none) .. 6 (full)"),
    (dict(occlusion_level=-1), InvalidInputError, "0 (none) .. 6 (full)"),
    (dict(noise="loud"), InvalidInputError, "unknown sensor preset"),
    (dict(frames=0), InvalidInputError, "positive integer"),
    (dict(seed=-1), InvalidInputError, "seed -1"),
    (dict(person=-2), InvalidInputError, "person -2"),
])
def test_bad_arguments_are_refused_before_any_file_is_made(tmp_path, kwargs, error, message):
    args = dict(scenario_name="fist", out_path=tmp_path / "x.mcap", frames=10, resolution=TINY)
    args.update(kwargs)
    with pytest.raises(error, match=message.replace("(", r"\(").replace(")", r"\)")):
        run(synth_capture(**args))
    assert list(tmp_path.iterdir()) == []


def test_unwritable_outputs_are_reported(tmp_path):
    with pytest.raises(ExportError, match="does not exist"):
        run(synth_capture("fist", tmp_path / "missing" / "x.mcap", frames=10, resolution=TINY))
    with pytest.raises(ExportError, match="must be a file name"):
        run(synth_capture("fist", tmp_path, frames=10, resolution=TINY))
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ExportError, match="does not exist"):
        run(synth_capture("fist", blocker / "x.mcap", frames=10, resolution=TINY))


def test_cancelling_a_capture_leaves_no_file(tmp_path):
    out = tmp_path / "x.mcap"
    job = synth_capture("fist", out, frames=10, resolution=TINY)
    for _ in range(4):
        next(job)
    job.close()
    assert list(tmp_path.iterdir()) == []


def test_parse_resolution():
    assert parse_resolution("640x480") == (640, 480) and parse_resolution(" 320 X 240 ") == (320, 240)
    assert parse_resolution((160, 120)) == (160, 120)


# -- the command line --------------------------------------------------------------------
def test_cli_writes_a_capture_and_prints_a_summary(tmp_path):
    out = tmp_path / "fist.mcap"
    result = hoi("synth-capture", "fist", "-o", out, "--frames", 10, "--resolution", "64x48", "--seed", 1)
    assert result.returncode == 0, result.stderr
    assert "fist: 10 frames at 64x48" in result.stdout and str(out) in result.stdout
    assert "[10/10] 100%" in result.stderr            # progress
    assert len(decoded(out)) == 10


@pytest.mark.parametrize("args, message", [
    (["fsit"], "unknown scenario 'fsit'; choose one of fist, occlusion"),
    (["fist", "--resolution", "320x"], "resolution '320x': expected WIDTHxHEIGHT"),
    (["fist", "--resolution", "0x240"], "resolution 0x240: width and height must lie in 8..4096"),
    (["occlusion", "--occlusion-level", "7"], "--occlusion-level 7: must be 0..6"),
    (["occlusion", "--occlusion-level", "x"], "--occlusion-level 'x': expected an integer"),
    (["fist", "--frames", "abc"], "--frames 'abc': expected an integer"),
    (["fist", "--noise", "default,volume=2"], "unknown sensor option 'volume'"),
    (["fist", "--person", "1", "--anatomy", "a.json"], "give --anatomy or --person, not both"),
    (["fist", "--cup", "cup_tiny"], "--cup applies to the cup scenario, not 'fist'"),
    (["fist", "--color", "blue"], "--color applies to the cup, phone and camera scenarios, not 'fist'"),
    (["fist", "--anatomy", "missing.json"], "missing.json: cannot be read"),
])
def test_cli_bad_arguments_give_one_clear_line(tmp_path, args, message):
    out = tmp_path / "x.mcap"
    result = hoi("synth-capture", *args, "-o", out)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert not out.exists()


def test_cli_unwritable_output(tmp_path):
    result = hoi("synth-capture", "fist", "-o", tmp_path / "missing" / "x.mcap", "--frames", 10)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "the folder" in result.stderr and "does not exist" in result.stderr


def test_a_left_hand_from_an_anatomy_file_and_a_person(tmp_path):
    import json

    from core.anatomy import default_anatomy
    from core.recording import open_recording

    anatomy_file = tmp_path / "left.json"
    anatomy_file.write_text(json.dumps(default_anatomy("left", "small").to_dict()))
    out = tmp_path / "left.mcap"
    result = hoi("synth-capture", "fist", "-o", out, "--frames", 10, "--resolution", "64x48",
                 "--anatomy", anatomy_file, "-q")
    assert result.returncode == 0, result.stderr
    with open_recording(out) as rec:
        assert rec.hand_side == "left"
        wrist = rec.frame(0).hand_keypoints[0]
    person = tmp_path / "person.mcap"
    summary = capture(person, person=3)
    with open_recording(person) as rec:
        assert rec.hand_side == "right" and summary.frames == 10
        assert not np.allclose(rec.frame(0).hand_keypoints[0], wrist)


def test_the_recorded_keypoints_project_onto_the_recorded_hand(tmp_path):
    """Ground truth and images agree through the recorded calibration (no noise, first frame)."""
    from core.recording import open_recording

    out = tmp_path / "fist.mcap"
    capture(out, frames=10, resolution=(160, 120), noise="none")
    with open_recording(out) as rec:
        frame = rec.frame(0)
        pixels = rec.calibration.project(frame.hand_keypoints)
    for k in (0, 5, 9, 13, 17, 6, 10, 14):        # wrist, knuckles, middle joints of the open hand
        c, r = np.rint(pixels[k]).astype(int)
        z = frame.depth[r, c]
        assert np.isfinite(z), k
        assert 0 < frame.hand_keypoints[k, 2] - z < 0.03, k


# -- the committed sample recordings ----------------------------------------------------
def sample_commands():
    return sorted(SAMPLES.glob("*.cmd")) if SAMPLES.is_dir() else []


def test_the_samples_fit_in_ten_megabytes_and_each_has_its_command_line():
    commands = sample_commands()
    names = {p.stem for p in commands}
    assert {"fist", "cup", "phone", "camera"} <= names
    total = 0
    for cmd in commands:
        recording = cmd.with_suffix(".mcap")
        assert recording.exists(), recording
        total += recording.stat().st_size
        line = cmd.read_text().strip().splitlines()[-1]
        assert line.startswith("hoi synth-capture ") and "--resolution 320x240" in line
    assert total <= 10_000_000


def test_a_sample_is_reproduced_by_its_command_line(tmp_path):
    """Regenerate the first frames of the first sample from its recorded command; compare decoded frames."""
    from core.cli import build_parser
    from core.cli_synth import synth_job

    commands = sample_commands()
    assert commands
    cmd = commands[0]
    words = shlex.split(cmd.read_text().strip().splitlines()[-1])
    args = build_parser().parse_args(words[1:])
    args.output = str(tmp_path / "again.mcap")
    stop = 4
    run(synth_job(args, stop=stop))
    assert_same_frames(decoded(args.output), decoded(cmd.with_suffix(".mcap"), 0, stop))
