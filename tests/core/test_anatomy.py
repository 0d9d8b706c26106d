"""The default anatomy, its rest frames and its file form (thesis 3.5.2, 4.2)."""

import json

import numpy as np
import pytest

from core.anatomy import (
    ANATOMY_PRESETS, HAMILTON_DUNSMUIR_RATIO, THUMB_PRONATION_DEG, Anatomy, default_anatomy,
    rectify_phalanges,
)
from core.errors import AnatomyError, FileFormatError
from core.handmodel import FINGER_SEGMENTS, FINGERS, SEGMENT_NAMES


def finger_lengths(anatomy):
    return anatomy.segment_lengths[FINGER_SEGMENTS]


@pytest.mark.parametrize("preset", sorted(ANATOMY_PRESETS))
def test_presets_have_their_hand_length(preset):
    assert default_anatomy(preset=preset).hand_length == pytest.approx(ANATOMY_PRESETS[preset], abs=1e-9)


def test_default_fingers_obey_hamilton_dunsmuir():
    lengths = finger_lengths(default_anatomy())
    for f, finger in enumerate(FINGERS[1:], start=1):
        pp, ip, dp = lengths[f]
        assert pp == pytest.approx(ip + dp, rel=1e-12)
        assert ip / dp == pytest.approx(HAMILTON_DUNSMUIR_RATIO[finger], rel=1e-12)


def test_default_lengths_follow_buchholz_within_rectification():
    # finger totals stay close to Buchholz et al. 1992's ratios times 187 mm
    buchholz_totals = {"index": 0.505, "middle": 0.555, "ring": 0.531, "little": 0.416}
    lengths = finger_lengths(default_anatomy())
    for f, finger in enumerate(FINGERS[1:], start=1):
        assert lengths[f].sum() == pytest.approx(buchholz_totals[finger] * 0.187, rel=0.03)
    np.testing.assert_allclose(lengths[0], np.array([0.251, 0.196, 0.158]) * 0.187, rtol=1e-9)


def test_rectification_is_the_closest_proportional_triple():
    measured = np.array([0.050, 0.030, 0.020])
    rectified = rectify_phalanges(measured, 1.3)
    assert rectified[0] == pytest.approx(rectified[1] + rectified[2])
    assert rectified[1] / rectified[2] == pytest.approx(1.3)
    # any other proportional triple is farther from the measurement
    for u in rectified[2] * np.array([0.97, 0.99, 1.01, 1.03]):
        other = u * np.array([2.3, 1.3, 1.0])
        assert np.linalg.norm(other - measured) > np.linalg.norm(rectified - measured)


@pytest.mark.parametrize("side", ["right", "left"])
def test_rest_frames_are_right_handed_with_z_palmar(side):
    anatomy = default_anatomy(side)
    frames = anatomy.rest_frames
    rotations = frames[:, :3, :3]
    np.testing.assert_allclose(rotations @ np.swapaxes(rotations, 1, 2), np.broadcast_to(np.eye(3), (16, 3, 3)),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-12)
    np.testing.assert_allclose(frames[0], np.eye(4), atol=1e-12)  # anatomy lives in its palm frame
    fingers = [s for s in range(16) if s not in (1, 2, 3)]
    assert np.all(rotations[fingers, 2, 2] > 0.95)  # +Z palmar: the palm normal, flat hand
    # the thumb is pronated: its pad faces between the palm normal and the fingers
    thumb_z = rotations[1:4, :, 2]
    np.testing.assert_allclose(thumb_z @ [0, 0, 1], np.cos(np.radians(THUMB_PRONATION_DEG)), atol=0.02)
    toward_fingers = np.sign(anatomy.rest_keypoints[9, 0] - anatomy.rest_keypoints[1, 0])
    assert np.all(np.sign(thumb_z[:, 0]) == toward_fingers)
    thumb_side = np.sign(anatomy.rest_keypoints[1, 0])
    assert thumb_side == (1 if side == "right" else -1)
    # +X points to the thumb on a right hand and away from it on a left one
    assert np.sign(rotations[0, 0, 0]) == 1


def test_segment_y_axes_run_along_the_segments():
    anatomy = default_anatomy()
    frames, kp = anatomy.rest_frames, anatomy.rest_keypoints
    from core.handmodel import SEGMENT_KEYPOINTS
    for s in range(16):
        a, b = kp[SEGMENT_KEYPOINTS[s]]
        np.testing.assert_allclose(frames[s, :3, 3], a, atol=1e-12)
        np.testing.assert_allclose(frames[s, :3, 1], (b - a) / np.linalg.norm(b - a), atol=1e-12)


def test_mirrored_anatomy_is_x_negated():
    right = default_anatomy()
    left = right.mirrored()
    assert left.side == "left"
    np.testing.assert_allclose(left.rest_keypoints, right.rest_keypoints * [-1, 1, 1])
    np.testing.assert_allclose(left.segment_lengths, right.segment_lengths)
    np.testing.assert_allclose(default_anatomy("left").rest_keypoints, left.rest_keypoints, atol=1e-15)


def test_json_round_trip_and_layout():
    anatomy = default_anatomy("left", preset="large", scale=0.9)
    data = json.loads(anatomy.to_json())
    assert len(data["rest_keypoints"]) == 21 and set(data["thickness"]) == set(SEGMENT_NAMES)
    back = Anatomy.from_json(anatomy.to_json())
    assert back.side == "left"
    np.testing.assert_allclose(back.rest_keypoints, anatomy.rest_keypoints, atol=1e-9)
    np.testing.assert_allclose(back.thickness, anatomy.thickness, atol=1e-9)


@pytest.mark.parametrize("text, message", [
    ("{not json", "not valid JSON"),
    ('{"rest_keypoints": [[0, 0, 0]], "thickness": {}}', r"shape \(21, 3\)"),
    ('{"format": "hoi.anatomy", "format_version": 7, "rest_keypoints": [], "thickness": {}}', "version 7"),
    ('{"rest_keypoints": 5}', "missing or malformed"),
])
def test_bad_anatomy_files_name_the_file(text, message):
    with pytest.raises((FileFormatError, AnatomyError), match=message) as info:
        Anatomy.from_json(text, source="hand.json")
    assert "hand.json" in str(info.value)


def test_unknown_thickness_name_is_reported():
    data = default_anatomy().to_dict()
    data["thickness"]["pinky_dp"] = 0.01
    with pytest.raises(FileFormatError, match="pinky_dp"):
        Anatomy.from_dict(data, "hand.json")


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan")])
def test_non_positive_scale_is_refused(scale):
    with pytest.raises(AnatomyError, match="positive"):
        default_anatomy(scale=scale)


def test_unknown_preset_lists_the_presets():
    with pytest.raises(AnatomyError, match="average"):
        default_anatomy(preset="giant")


def test_degenerate_anatomies_are_refused():
    anatomy = default_anatomy()
    kp = anatomy.rest_keypoints.copy()
    kp[8] = kp[7]
    with pytest.raises(AnatomyError, match="index_dp"):
        Anatomy(kp, anatomy.thickness)
    with pytest.raises(AnatomyError, match="palm"):
        Anatomy(anatomy.rest_keypoints, np.where(np.arange(16) == 0, -0.01, anatomy.thickness))
    with pytest.raises(AnatomyError, match="shape"):
        Anatomy(kp[:20], anatomy.thickness)
