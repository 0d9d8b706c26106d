"""The thesis's tracking error measure (4.4.1) and the gap statistic (4.4.2)."""

import numpy as np
import pytest

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.handmetrics import (
    ErrorSummary, adjacency_gaps, frame_errors, keypoint_endpoints, plot_frame_errors,
    segment_endpoints, segment_errors,
)
from core.kinematics import HandPose, forward_kinematics, keypoints_from_segments
from core.transforms import make_transform


def test_endpoints_of_a_closed_chain_equal_its_keypoints(rng, random_pose):
    """For a forward-kinematics pose both ways of taking the end points agree."""
    anatomy = default_anatomy()
    pose = random_pose(rng, 5)
    segments = forward_kinematics(anatomy, pose)
    from_segments = segment_endpoints(segments, anatomy.segment_lengths)
    from_keypoints = keypoint_endpoints(keypoints_from_segments(anatomy, segments))
    assert np.allclose(from_segments, from_keypoints, atol=1e-9)


def test_frame_error_is_the_mean_endpoint_distance():
    anatomy = default_anatomy()
    segments = forward_kinematics(anatomy, HandPose.rest(1))
    truth = segment_endpoints(segments, anatomy.segment_lengths)
    shifted = segments.copy()
    shifted[:, 4, :3, 3] += [0.003, 0.0, 0.004]          # index_pp moved 5 mm
    errors = segment_errors(segment_endpoints(shifted, anatomy.segment_lengths), truth)
    assert errors[0, 4] == pytest.approx(0.005)
    assert np.count_nonzero(errors) == 1
    assert frame_errors(segment_endpoints(shifted, anatomy.segment_lengths), truth)[0] \
        == pytest.approx(0.005 / 16)
    # a rotation about the proximal end moves only the distal end
    turned = segments.copy()
    turned[0, 6] = turned[0, 6] @ make_transform(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]), np.zeros(3))
    length = anatomy.segment_lengths[6]
    error = segment_errors(segment_endpoints(turned, anatomy.segment_lengths), truth)[0, 6]
    assert error == pytest.approx(np.sqrt(2) * length / 2)


def test_gaps_are_zero_for_a_chain_and_measure_a_moved_segment(rng, random_pose):
    anatomy = default_anatomy("left")
    segments = forward_kinematics(anatomy, random_pose(rng, 3, side="left"))
    assert np.max(adjacency_gaps(anatomy, segments)) < 1e-9
    segments[:, 8, :3, 3] += [0.0, 0.002, 0.0]             # middle_ip: its own gap and its child's
    gaps = adjacency_gaps(anatomy, segments)
    assert gaps[:, 7] == pytest.approx(0.002)
    assert gaps[:, 8] == pytest.approx(0.002)
    assert np.count_nonzero(gaps > 1e-9) == 2 * 3


def test_summary_and_bad_input(tmp_path):
    summary = ErrorSummary.of(np.array([0.001, 0.002, np.nan, 0.004]))
    assert (summary.frames, summary.min, summary.max) == (3, 0.001, 0.004)
    assert summary.millimetres()["median"] == pytest.approx(2.0)
    with pytest.raises(InvalidInputError):
        ErrorSummary.of(np.array([np.nan]))
    with pytest.raises(InvalidInputError):
        segment_endpoints(np.zeros((15, 4, 4)), np.ones(16))
    plot = tmp_path / "curve.png"
    plot_frame_errors(np.array([0.001, 0.0015, 0.0009]), plot, reference_mm={"mean": 1.04, "median": 0.92})
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*"))


def test_segment_distances_match_a_dense_sampling(rng):
    """The closed-form distance between two line segments against the minimum over 2001 x 2001
    points along them (random pairs, parallel ones, and a point-like segment)."""
    from scipy.spatial import cKDTree

    from core.handmetrics import segment_distances

    a0, a1, b0, b1 = (rng.normal(size=(40, 3)) for _ in range(4))
    b1[:5] = b0[:5] + (a1[:5] - a0[:5]) * 0.7            # parallel to a
    a1[5:8] = a0[5:8]                                     # a point
    t = np.linspace(0.0, 1.0, 2001)
    for i in range(40):
        p = a0[i] + t[:, None] * (a1[i] - a0[i])
        q = b0[i] + t[:, None] * (b1[i] - b0[i])
        dense = cKDTree(q).query(p)[0].min()
        assert segment_distances(a0[i], a1[i], b0[i], b1[i]) == pytest.approx(dense, abs=2e-3 * np.linalg.norm(b1[i] - b0[i]) + 1e-9)
        assert segment_distances(a0[i], a1[i], b0[i], b1[i]) <= dense + 1e-12


def test_a_finger_tracked_into_its_neighbour_is_found_and_named():
    """A little finger put where the ring finger is (as the cup sample's, lost behind the ring
    finger, settled in its data) overlaps the ring finger, and only that pair; the frames are named."""
    from core.handmetrics import finger_overlaps, overlap_warnings
    from core.scenarios import FIST, SPREAD

    anatomy = default_anatomy()
    angles = np.stack([FIST, SPREAD, FIST, FIST])
    segments = forward_kinematics(anatomy, HandPose(np.broadcast_to(np.eye(4), (4, 4, 4)).copy(), angles))
    assert not finger_overlaps(anatomy, segments).any()
    lost = segments.copy()
    lost[2:, 13:16] = lost[2:, 10:13]                     # little_pp..dp on ring_pp..dp
    lost[2:, 13:16, :3, 3] += 0.002 * lost[2:, 13:16, :3, 0]
    overlaps = finger_overlaps(anatomy, lost)
    assert overlaps.tolist() == [[False, False, False]] * 2 + [[False, False, True]] * 2
    assert overlap_warnings(anatomy, lost, [10, 11, 12, 13], min_frames=3) == []
    (warning,) = overlap_warnings(anatomy, lost, [10, 11, 12, 13], min_frames=2)
    assert "ring and little fingers" in warning and "frames 12-13" in warning
    with pytest.raises(InvalidInputError):
        finger_overlaps(anatomy, lost[:, :15])


@pytest.mark.parametrize("name", ["fist", "occlusion", "cup", "camera", "pestle"])
def test_no_scripted_hand_has_fingers_inside_each_other(name):
    """The synthetic captures' ground truth never trips the overlap check: fingers pressed
    together keep their axes at least 0.66 of their radii summed apart (the medium cup held,
    core.grasping_tools's clearance term). The phone is left out: its stored grip, kept from
    before that term, presses the index and middle fingers into each other (0.36 of the sum;
    core.scenarios' known limits)."""
    from core.handmetrics import finger_overlaps
    from core.scenarios import make_scenario

    scenario = make_scenario(name)
    segments = forward_kinematics(scenario.anatomy, scenario.hand)
    assert not finger_overlaps(scenario.anatomy, segments).any()
