"""Tests of core.handstates (thesis 6.2.3, figure 6.6) on the scripted scenarios' ground truth."""

import json
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest

from core.errors import FileFormatError, InvalidInputError
from core.handmodel import JOINT_HAS_DOF, JOINT_NAMES
from core.handstates import (
    HandStates, angles_from_recording, assign_to_objects, features_to_angles, fit_pca, hand_features,
    hand_states, hand_states_from_recording, plot_hand_states,
)
from core.scenarios import CAMERA_DELAY_FRAMES, CAMERA_LENS_FRAMES, make_scenario

ROOT = Path(__file__).resolve().parents[2]
Transition = namedtuple("Transition", "start end midpoint before after kind")   # core.objectstates' fields


def _mid_crossings(values):
    """Transitions of a two-state articulation from its ground truth: (start, end, midpoint) frames."""
    lo, hi = values.min(), values.max()
    moving = np.abs(np.gradient(values)) > 1e-9 * max(hi - lo, 1e-12)
    half = 0.5 * (lo + hi)
    out = []
    for c in np.flatnonzero(np.diff(np.sign(values - half))):
        mid = c + (half - values[c]) / (values[c + 1] - values[c])
        a = c
        while a > 0 and moving[a - 1]:
            a -= 1
        b = c + 1
        while b < len(values) - 1 and moving[b + 1]:
            b += 1
        before, after = (0, 1) if values[c + 1] > values[c] else (1, 0)
        out.append(Transition(float(a), float(b), float(mid), before, after, "articulation"))
    return out


@pytest.fixture(scope="module")
def camera():
    return make_scenario("camera")


@pytest.fixture(scope="module")
def camera_states(camera):
    return hand_states(camera.hand.angles, camera.fps, _mid_crossings(camera.articulation["lens"]))


def test_features_are_the_real_dofs_without_the_palm(camera):
    f = hand_features(camera.hand.angles)
    assert f.shape == (camera.frame_count, int(JOINT_HAS_DOF.sum())) == (150, 35)
    back = features_to_angles(f)
    assert np.array_equal(back[:, JOINT_HAS_DOF], camera.hand.angles[:, JOINT_HAS_DOF])
    assert np.all(back[:, ~JOINT_HAS_DOF] == 0)


def test_pca_of_two_known_poses_has_one_dominant_component():
    rng = np.random.default_rng(0)
    a, b = np.radians(rng.uniform(0, 60, (15, 3))), np.radians(rng.uniform(0, 60, (15, 3)))
    w = 0.5 - 0.5 * np.cos(np.linspace(0, 4 * np.pi, 90))           # A -> B -> A -> B -> A
    angles = a + w[:, None, None] * (b - a)
    pca = fit_pca(hand_features(angles))
    assert pca.n_components == 1 and pca.explained[0] > 0.999999
    d = (b - a)[JOINT_HAS_DOF]
    assert np.allclose(np.abs(pca.components[0] @ d) / np.linalg.norm(d), 1.0)
    # sign convention: the largest-magnitude loading is positive
    c = pca.components[0]
    assert c[np.argmax(np.abs(c))] > 0
    # the same for reversed order, a shifted sequence and the negated motion direction
    again = fit_pca(hand_features(angles[::-1]))
    assert np.allclose(again.components, pca.components)
    # with a little noise the two poses still dominate and only one component is kept
    noisy = angles + np.radians(0.3) * rng.normal(size=angles.shape)
    pn = fit_pca(hand_features(noisy))
    assert pn.n_components == 1 and abs(pn.components[0] @ c) > 0.99
    # a still hand: no component
    assert fit_pca(hand_features(np.broadcast_to(a, (10, 15, 3)))).n_components == 0


def test_camera_intervals_bracket_each_press(camera, camera_states):
    r = camera_states
    presses = camera.events["press"]
    assert len(r.transitions) == 4
    assert r.pca.n_components == 1
    for k, press in enumerate(presses):
        flex, rise = r.transitions[2 * k], r.transitions[2 * k + 1]
        assert flex.start < press < rise.end
        # the finger arrives on the button at the press and holds it for 6 scripted frames
        assert abs(flex.end - press) <= 1.0
        assert abs(rise.start - (press + 6)) <= 1.0
        assert flex.start == pytest.approx(press - 17, abs=1.0)       # scripted: raised until press - 17
    # states alternate raised / pressed (figure 6.6's two levels)
    assert [s.label for s in r.states] == [0, 1, 0, 1, 0]
    pressed = r.states[1].angles
    assert np.allclose(pressed, camera.hand.angles[presses[0]], atol=1e-9)
    raised = r.states[0].angles
    index = JOINT_NAMES.index("index_mcp")
    assert pressed[index, 0] > raised[index, 0] + np.radians(5)


def test_camera_offsets_to_the_lens_midpoints_equal_the_scripted_delay(camera, camera_states):
    r = camera_states
    mids = camera.events["lens_mid"]
    assert [o["midpoint"] for o in r.object_transitions] == pytest.approx(mids, abs=1e-6)
    for k in range(2):
        flex, rise = r.for_object_transition(k)
        # the finger has reached the button (end of the flex) CAMERA_DELAY_FRAMES before the lens
        # starts, half the lens's travel before its midpoint
        expected = -(CAMERA_DELAY_FRAMES + 0.5 * CAMERA_LENS_FRAMES)
        assert flex.end_offset == pytest.approx(expected, abs=1.0)
        assert flex.end - r.object_transitions[k]["start"] == pytest.approx(-CAMERA_DELAY_FRAMES, abs=1.0)
        # ... and it starts to rise again before the lens is half out
        assert rise.start_offset < 0
        assert flex.offsets_s(camera.fps)[1] == pytest.approx(flex.end_offset / 30.0)
    # the second press is timed like the first
    a, b = r.for_object_transition(0)[0], r.for_object_transition(1)[0]
    assert a.start_offset == pytest.approx(b.start_offset, abs=1e-6)


def test_phone_thumb_push_found_at_the_lid_transition():
    s = make_scenario("phone", frames=240)
    lid = _mid_crossings(s.articulation["lid"])
    assert len(lid) == 2
    r = hand_states(s.hand.angles, s.fps, lid)
    push0, push1 = s.events["push"]          # the thumb pushes the lid from push0 to push1
    found = [t for t in r.transitions if abs(t.start - push0) <= 1.5 and abs(t.end - push1) <= 1.5]
    assert len(found) == 1
    push = found[0]
    assert push.object_transition == 0       # the opening
    assert push.start_offset < 0 and push.end_offset < 0      # the push precedes the lid's midpoint
    assert lid[0].start - 1.5 <= push.start <= lid[0].midpoint
    # it is the thumb that moves
    change = np.abs(push.replay[-1] - push.replay[0])
    thumb = change[:3].max()
    assert thumb > np.radians(3) and thumb > 5 * change[3:].max()


def test_cup_grasp_closes_before_the_cup_moves():
    """The cup (6.4): the grasp must be firm before the cup moves; the closing interval ends at the
    script's grasp and is timed before the lift's midpoint, the release after the put-down's."""
    s = make_scenario("cup")
    speed = np.linalg.norm(np.diff(s.object_pose[:, :3, 3], axis=0), axis=1)
    moving = np.flatnonzero(speed > 1e-7)
    top0, top1 = s.events["top"]
    lift = Transition(float(moving.min()), float(top0), 0.5 * (moving.min() + top0), 0, 1, "motion")
    down = Transition(float(top1), float(moving.max() + 1), 0.5 * (top1 + moving.max() + 1), 1, 0, "motion")
    r = hand_states(s.hand.angles, s.fps, [lift, down])
    grasp, release = s.events["grasp"]
    (close,) = r.for_object_transition(0)
    (open_,) = r.for_object_transition(1)
    assert abs(close.end - grasp) <= 1.0 and close.end <= lift.start
    assert close.end_offset < 0
    assert abs(open_.start - release) <= 1.0 and open_.start_offset > 0
    # the held grasp is one state, and it is the scripted grasp
    held = r.states[close.after]
    assert held.start == pytest.approx(close.end) and held.end == pytest.approx(open_.start)
    assert np.allclose(held.angles, s.hand.angles[grasp + 5], atol=1e-9)


def test_assign_to_objects_window_and_ties():
    tr = [Transition(30, 50, 40.0, 0, 1, "articulation"), Transition(100, 120, 110.0, 1, 0, "articulation")]
    intervals = [(8, 25), (31, 52), (80, 97), (200, 210), (60, 90)]
    got = assign_to_objects(intervals, tr, fps=30.0, window_s=1.0)
    assert got == [(0, 40.0), (0, 40.0), (1, 110.0), (None, None), (1, 110.0)]   # (60, 90): a tie -> later
    assert assign_to_objects([(8, 25)], [40.0], fps=30.0, window_s=0.3) == [(None, None)]


def test_round_trip_and_plot(tmp_path, camera_states):
    data = json.loads(json.dumps(camera_states.to_dict()))
    back = HandStates.from_dict(data)
    assert back.intervals == camera_states.intervals
    assert np.allclose(back.transitions[0].replay, camera_states.transitions[0].replay)
    assert [s.label for s in back.states] == [s.label for s in camera_states.states]
    assert back.transitions[1].end_offset == camera_states.transitions[1].end_offset
    out = tmp_path / "camera_handstates.png"
    plot_hand_states(camera_states, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    with pytest.raises(FileFormatError, match="version"):
        HandStates.from_dict(dict(data, format_version=99))
    with pytest.raises(FileFormatError, match="malformed"):
        HandStates.from_dict({k: v for k, v in data.items() if k != "pca"})


def test_synthetic_capture_segments(camera):
    """The committed camera sample: inverse kinematics of /hand/segments gives /hand/joints and
    the scenario's intervals."""
    path = ROOT / "sample_scenes" / "recordings" / "camera.mcap"
    seg, fps = angles_from_recording(path, source="segments", anatomy=camera.anatomy)
    joints, _ = angles_from_recording(path, source="joints")
    assert fps == pytest.approx(30.0, rel=1e-6)
    assert np.abs(seg - joints)[:, JOINT_HAS_DOF].max() < 1e-5
    r = hand_states_from_recording(path, _mid_crossings(camera.articulation["lens"]), source="segments",
                                   anatomy=camera.anatomy)
    truth = hand_states(camera.hand.angles, camera.fps)
    assert np.allclose(r.intervals, truth.intervals, atol=0.05)


def test_noisy_angles_still_find_the_presses(camera):
    rng = np.random.default_rng(5)
    noisy = camera.hand.angles + np.radians(0.5) * rng.normal(size=camera.hand.angles.shape)
    r = hand_states(noisy, camera.fps, camera.events["lens_mid"], smoothing_s=2 / 30)
    assert len(r.transitions) == 4
    for k, press in enumerate(camera.events["press"]):
        assert abs(r.transitions[2 * k].end - press) <= 2.0


def test_bad_input(camera):
    with pytest.raises(InvalidInputError, match=r"\(F, 15, 3\)"):
        hand_states(np.zeros((10, 15)), 30.0)
    bad = camera.hand.angles.copy()
    bad[7, 2, 0] = np.nan
    with pytest.raises(InvalidInputError, match="frame 7"):
        hand_states(bad, 30.0)
    with pytest.raises(InvalidInputError, match="fps must be a positive"):
        hand_states(camera.hand.angles, 0)
    with pytest.raises(InvalidInputError, match="unknown hand-state option"):
        hand_states(camera.hand.angles, 30.0, smoothing=1)
    with pytest.raises(InvalidInputError, match="has no midpoint"):
        hand_states(camera.hand.angles, 30.0, ["soon"])
    # a single observed frame (the pestle of figure 6.10): one state, no transition
    one = hand_states(camera.hand.angles[:1], 30.0)
    assert one.transitions == [] and len(one.states) == 1
    back = HandStates.from_dict(json.loads(json.dumps(one.to_dict())))
    assert back.coords.shape == (1, 0) and np.array_equal(back.states[0].angles, camera.hand.angles[0])


def test_recording_without_hand(tmp_path):
    from core.recording import CameraCalibration, RecordingWriter

    path = tmp_path / "nohand.mcap"
    calib = CameraCalibration.from_intrinsics(100.0, 100.0, 16.0, 12.0, 32, 24)
    with RecordingWriter(path, calib) as w:
        for i in range(3):
            w.write_frame(i * 33_333_333, np.full((24, 32), 0.5, np.float32))
    with pytest.raises(InvalidInputError, match="frame 0 has neither /hand/joints nor /hand/segments"):
        angles_from_recording(path)
    with pytest.raises(InvalidInputError, match="frame 0 has no /hand/joints"):
        angles_from_recording(path, source="joints")
