"""Object states (thesis 6.2.2, eq. 6.1, figure 6.4; the cup's moving flag of 6.4), checked
against the scripted truth: the committed sample recordings' ground-truth /object/articulation,
core.scenarios' events ("lens_mid" of the camera, "lifted" of the cup) and point clouds sampled
from core.objects' camera mesh with the camera script's lens travel.

Measured with the defaults (reference ICP, mean measure, 200 query points), 2-core machine:
phone.mcap 240 frames: scan midpoints 51.3 / 212.6 against the lid's mid crossings 50.3 / 213.9
(1.0 and 1.3 frames), frame agreement with the articulation 1.0 (217 frames stable in both),
9 s (5.6 s of it the distance matrix); camera.mcap: articulation midpoints 40.0 / 112.0 = the
script's lens_mid; its 150-frame distance matrix 0.7 s.
camera.mcap's scans cannot show the lens: from the script's viewpoint no pixel of the
lens is in view (every non-skin point near the camera lies on its base and its -X end), so
its scan-based states are checked on sampled clouds instead.
"""

import json

import numpy as np
import pytest

from core.errors import FileFormatError, InvalidInputError
from core.objectstates import (ObjectStates, StateSettings, Transition, column_std, distance_matrix,
                               iter_object_states, k_medoids, motion, object_states, plot_column_std, plot_distance_matrix,
                               segment)
from core.recording import open_recording

REC = "sample_scenes/recordings"


def _mid_crossings(values):
    """Frames (float) where values cross half their range (linear between frames)."""
    v = np.asarray(values, float)
    s = (v - v.min()) / (v.max() - v.min())
    i = np.flatnonzero(np.diff(np.sign(s - 0.5)) != 0)
    return i + (0.5 - s[i]) / (s[i + 1] - s[i])


@pytest.fixture(scope="module")
def phone():
    return object_states(f"{REC}/phone.mcap")


@pytest.fixture(scope="module")
def phone_truth():
    with open_recording(f"{REC}/phone.mcap") as rec:
        return np.array([f.articulation["lid"] for f in rec.iter_frames()])


@pytest.fixture(scope="module")
def camera_script():
    from core.scenarios import make_scenario

    return make_scenario("camera", frames=150)


def test_phone_transitions_from_scans_and_articulation(phone, phone_truth):
    truth = _mid_crossings(phone_truth)
    assert len(truth) == 2
    # from the articulation values within 2 frames; from the scans (eq. 6.1) within 4: the closing lid
    # (22 frames) is found 3.5 frames early since the thumb leaves the keypad before it (measured)
    for found, tolerance in ((phone.articulation_transitions, 2.0), (phone.scan_transitions, 4.0)):
        assert [(t.before, t.after) for t in found] == [(0, 1), (1, 0)]      # closed -> open -> closed
        mids = np.array([t.midpoint for t in found])
        assert np.all(np.abs(mids - truth) <= tolerance), (mids, truth)
        for t in found:
            assert t.start <= t.midpoint <= t.end and t.kind == "articulation"
    assert phone.source == "articulation" and phone.transitions == phone.articulation_transitions
    assert "lid=0" in phone.state_names[0] and phone.extremes["lid"][1] == pytest.approx(phone_truth.max())
    a = phone.agreement
    assert a["matched"] == 2 and a["frame_agreement"] > 0.95 and a["max_midpoint_difference"] <= 4.0
    # the states: closed before the first midpoint, open between, closed after (transitions -1)
    s = phone.state
    assert np.all(s[:40] == 0) and np.all(s[60:200] == 1) and np.all(s[225:] == 0)
    assert np.all(phone.scan_state[60:200] == 1)
    assert not phone.moving.any()          # held in the hand, swaying a few millimetres


def test_phone_distance_matrix(phone, phone_truth):
    D = phone.distances
    F = len(phone_truth)
    assert D.shape == (F, F) and np.all(np.isfinite(D))
    assert np.allclose(D, D.T) and np.all(np.diag(D) == 0.0)
    s = (phone_truth - phone_truth.min()) / np.ptp(phone_truth)
    closed, opened = s < 0.1, s > 0.9
    same = (closed[:, None] & closed[None]) | (opened[:, None] & opened[None])
    np.fill_diagonal(same, False)
    other = (closed[:, None] & opened[None]) | (opened[:, None] & closed[None])
    # neighbouring frames are near-identical after ICP; different states are far apart
    assert np.median(np.diag(D, 1)) < 0.006
    assert D[other].mean() > 2.5 * D[same].mean()
    assert np.percentile(D[other], 1) > np.median(D[same])
    # figure 6.4b: the columns of frames in a state deviate more than those of transitions
    std = column_std(D)
    assert np.allclose(std, phone.column_std)
    assert std[closed | opened].mean() > std[~closed & ~opened].mean()
    assert phone.point_counts.min() >= 400


def test_camera_transitions_from_articulation(camera_script):
    st = object_states(f"{REC}/camera.mcap", scans=False)
    assert st.distances is None and st.scan_state is None and st.source == "articulation"
    mids = [t.midpoint for t in st.transitions]
    assert np.allclose(mids, camera_script.events["lens_mid"], atol=2.0)
    assert [(t.before, t.after) for t in st.transitions] == [(0, 1), (1, 0)]
    # the lens starts moving delay_frames after each press and is out in between
    for press, t in zip(camera_script.events["press"], st.transitions):
        assert t.start >= press + camera_script.events["delay_frames"] - 2
    assert np.all(st.state[50:105] == 1) and np.all(st.state[:30] == 0)
    assert not st.moving.any()
    # the same poses through a separate object recording paired by timestamp
    again = object_states(f"{REC}/camera.mcap", object_path=f"{REC}/camera.mcap", scans=False)
    assert [t.to_dict() for t in again.transitions] == [t.to_dict() for t in st.transitions]


def _camera_clouds(lens, seed=3, points=3000):
    """Scans of core.objects' camera with the script's lens travel, seen from the front (the
    lens side), 1 mm noise, a 25 mm "hand" hiding a random spot on the body, 1 mm / 0.5 degree
    pose errors: (F,) arrays (N, 3), object frame."""
    from scipy.spatial.transform import Rotation

    from core.objects import make_object

    camera = make_object("camera")
    rng = np.random.default_rng(seed)
    view = np.array([0.3, -1.0, 0.6]) / np.linalg.norm([0.3, -1.0, 0.6])
    clouds = []
    for x in lens:
        v, faces, _ = camera.mesh({"lens": float(x)})
        tri = v[faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(n, axis=1)
        w = area * ((n @ view) > 0.2 * 2 * area)
        k = rng.choice(len(faces), points, p=w / w.sum())
        a, b = rng.random((2, points))
        flip = a + b > 1
        a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
        p = tri[k, 0] + a[:, None] * (tri[k, 1] - tri[k, 0]) + b[:, None] * (tri[k, 2] - tri[k, 0])
        spot = np.array([-0.04, 0.0, 0.04]) + rng.normal(0, 0.01, 3)
        p = p[np.linalg.norm(p - spot, axis=1) > 0.025] + rng.normal(0, 0.001, (1, 3))
        p = p + rng.normal(0, 0.001, p.shape)
        clouds.append(p @ Rotation.from_rotvec(rng.normal(0, np.radians(0.5), 3)).as_matrix().T)
    return clouds


@pytest.mark.parametrize("align, step", [("reference", 1), ("pairwise", 4)])
def test_camera_lens_states_from_sampled_scans(camera_script, align, step):
    lens = camera_script.articulation["lens"]
    frames = np.arange(0, len(lens), step)
    clouds = _camera_clouds(lens[frames])
    settings = StateSettings(align=align, max_points=200 if align == "pairwise" else 400)
    D = distance_matrix(clouds, settings)
    assert np.allclose(D, D.T) and np.all(np.diag(D) == 0)
    med = k_medoids(D, 2)
    state, found = segment(D[:, med], D[np.ix_(med, med)], settings.state_band, 3, frames)
    assert len(found) == 2 and found[0].before == found[1].after != found[0].after
    assert np.allclose([t.midpoint for t in found], camera_script.events["lens_mid"], atol=2.0)
    out = lens[frames] > 0.5 * lens.max()
    assert np.all(state[out & (state >= 0)] == found[0].after)


def test_sum_measure_and_visibility(camera_script):
    clouds = _camera_clouds(camera_script.articulation["lens"][::10], points=800)
    mean = distance_matrix(clouds, StateSettings())
    total = distance_matrix(clouds, StateSettings(measure="sum"))
    assert np.allclose(total, 200 * mean)        # every scan has more than the 200 query points
    st = object_states(f"{REC}/camera.mcap", stop=30, scans=True, settings=StateSettings(visibility=True))
    assert np.allclose(st.distances, st.distances.T, equal_nan=True) and np.all(np.diag(st.distances) == 0)
    assert np.all(st.distances[np.triu_indices(30, 1)] > 0)


def test_cup_moving_flag():
    from core.scenarios import make_scenario

    lifted = make_scenario("cup", frames=180).events["lifted"]
    job = iter_object_states(f"{REC}/cup.mcap")
    steps = []
    while True:
        try:
            steps.append(next(job))
        except StopIteration as stop:
            st = stop.value
            break
    assert all(0 < a <= b for a, b, _ in steps) and steps[-1][0] == steps[-1][1]
    assert [a for a, _, _ in steps] == sorted(a for a, _, _ in steps)
    assert st.source == "motion" and st.distances is None and st.articulation is None
    run = np.flatnonzero(st.moving)
    assert len(run) and np.all(np.diff(run) == 1)          # one motion: lifted, carried, put back
    assert abs(run[0] - lifted[0]) <= 3 and abs(run[-1] - lifted[1]) <= 3
    starts = [t for t in st.transitions if (t.before, t.after) == (0, 1)]
    stops = [t for t in st.transitions if (t.before, t.after) == (1, 0)]
    assert len(starts) == len(stops) == 1 and all(t.kind == "motion" for t in st.transitions)
    assert starts[0].start <= starts[0].midpoint <= starts[0].end < stops[0].start
    assert abs(starts[0].midpoint - lifted[0]) <= 3 and abs(stops[0].midpoint - lifted[1]) <= 3
    assert st.state_names == ["still", "moving"]
    assert np.all(st.state[:70] == 0) and np.all(st.state[90:120] == 1) and np.all(st.state[140:] == 0)
    assert st.speed.max() > 0.1 and st.speed[:60].max() < 0.005


def test_motion_with_tracking_noise():
    from scipy.spatial.transform import Rotation

    from core.scenarios import make_scenario

    script = make_scenario("cup", frames=180)
    lifted = script.events["lifted"]
    rng = np.random.default_rng(7)
    poses = script.object_pose.copy()
    poses[:, :3, 3] += rng.normal(0, 0.002, (180, 3))               # 2 mm, 2 degrees per frame
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(2.0), (180, 3))).as_matrix() @ poses[:, :3, :3]
    moving, _, _, trans = motion(poses, np.arange(180) / script.fps, StateSettings())
    run = np.flatnonzero(moving)
    assert np.all(np.diff(run) == 1) and len(trans) == 2
    assert abs(run[0] - lifted[0]) <= 4 and abs(run[-1] - lifted[1]) <= 4


def test_motion_thresholds_on_a_known_trajectory():
    # a 20 cm slide at a constant 0.2 m/s between frames 30 and 60 of 120 at 30 fps
    t = np.arange(120) / 30.0
    x = np.clip((np.arange(120) - 30) / 30.0, 0, 1) * 0.2
    poses = np.tile(np.eye(4), (120, 1, 1))
    poses[:, 0, 3] = x
    moving, speed, angular, trans = motion(poses, t, StateSettings())
    assert np.allclose(speed[40:50], 0.2, atol=0.004) and np.all(angular < 1e-9)
    run = np.flatnonzero(moving)
    # an abrupt start and stop: the 0.15 s smoothing and the onset hysteresis widen the run
    # by up to 1.7 sigma (8 frames) either side (the cup's eased motions: 3 frames)
    assert 22 <= run[0] <= 30 and 60 <= run[-1] <= 68
    assert [(tr.before, tr.after) for tr in trans] == [(0, 1), (1, 0)]
    # a turn at 2 rad/s is motion too, a 0.3 rad/s turn is not
    for rate, expect in ((2.0, True), (0.3, False)):
        from scipy.spatial.transform import Rotation

        turn = np.tile(np.eye(4), (120, 1, 1))
        angle = np.clip(np.arange(120) - 30, 0, 30) / 30.0 * rate
        turn[:, :3, :3] = Rotation.from_rotvec(angle[:, None] * [0, 0, 1]).as_matrix()
        assert motion(turn, t, StateSettings())[0].any() == expect


def test_round_trip_and_plots(phone, tmp_path):
    text = json.dumps(phone.to_dict())
    back = ObjectStates.from_dict(json.loads(text))
    assert np.array_equal(back.state, phone.state) and np.allclose(back.distances, phone.distances)
    assert [t.to_dict() for t in back.transitions] == [t.to_dict() for t in phone.transitions]
    assert back.extremes == phone.extremes and back.agreement["matched"] == 2
    assert isinstance(back.transitions[0], Transition)
    from PIL import Image

    for plot, name in ((plot_distance_matrix, "d.png"), (plot_column_std, "std.png")):
        plot(phone, tmp_path / name)
        with Image.open(tmp_path / name) as image:
            assert image.size[0] >= 400 and image.size[1] >= 300
    with pytest.raises(FileFormatError, match="not object states"):
        ObjectStates.from_dict({"format": "other"})
    with pytest.raises(FileFormatError, match="version 99"):
        ObjectStates.from_dict({**phone.to_dict(), "version": 99})
    broken = phone.to_dict()
    del broken["state"]
    with pytest.raises(FileFormatError, match="damaged"):
        ObjectStates.from_dict(broken)


def test_bad_input(tmp_path):
    with pytest.raises(InvalidInputError, match="has no /object/pose.*hoi track-object"):
        object_states(f"{REC}/fist.mcap")
    with pytest.raises(InvalidInputError, match="has no /object/pose.*hoi track-object"):
        object_states(f"{REC}/camera.mcap", object_path=f"{REC}/fist.mcap")
    with pytest.raises(FileFormatError, match="object recording not found"):
        object_states(f"{REC}/camera.mcap", object_path=tmp_path / "none.mcap")
    with pytest.raises(FileFormatError, match="recording not found"):
        object_states(tmp_path / "none.mcap")
    with pytest.raises(InvalidInputError, match="only 2 frames.*at least 3"):
        object_states(f"{REC}/camera.mcap", stop=2, scans=False)
    far = (np.array([[1.0, 1.0, 1.0], [1.1, 1.1, 1.1], [1.0, 1.1, 1.0]]), np.array([[0, 1, 2]]))
    with pytest.raises(InvalidInputError, match="only 0 of 10 frames have at least 20 object points"):
        object_states(f"{REC}/camera.mcap", mesh=far, stop=10, scans=True)
    with pytest.raises(InvalidInputError, match="align='icp'"):
        object_states(f"{REC}/camera.mcap", settings=StateSettings(align="icp"))
    with pytest.raises(InvalidInputError, match="step=0"):
        object_states(f"{REC}/camera.mcap", step=0)
    with pytest.raises(InvalidInputError, match="at least 2"):
        k_medoids(np.full((3, 3), np.nan))
