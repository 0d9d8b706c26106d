"""Topology, names and soft ranges of the hand model against shared/spec/hand-model.md."""

import numpy as np
import pytest

from core import handmodel as hm
from core.errors import InvalidInputError


def test_segment_tree_is_rooted_at_the_palm_and_parents_precede_children():
    assert hm.SEGMENT_PARENT[0] == -1
    assert all(0 <= hm.SEGMENT_PARENT[s] < s for s in range(1, hm.N_SEGMENTS))
    leaves = set(range(hm.N_SEGMENTS)) - set(hm.SEGMENT_PARENT[1:].tolist())
    assert leaves == set(hm.FINGER_SEGMENTS[:, 2].tolist())  # the distal phalanges


def test_segments_join_their_parents_at_shared_keypoints():
    for s in range(1, hm.N_SEGMENTS):
        parent = hm.SEGMENT_PARENT[s]
        proximal = hm.SEGMENT_KEYPOINTS[s, 0]
        if parent == 0:
            assert proximal in hm.ATTACHMENT_KEYPOINTS
        else:
            assert hm.SEGMENT_KEYPOINTS[parent, 1] == proximal


def test_names_follow_the_spec_order():
    assert hm.KEYPOINT_NAMES[1] == "thumb_cmc" and hm.KEYPOINT_NAMES[20] == "little_tip"
    assert hm.SEGMENT_NAMES[4:7] == ("index_pp", "index_ip", "index_dp")
    assert len(hm.dof_names()) == 35
    assert "index_mcp_abd" in hm.dof_names() and "index_pip_abd" not in hm.dof_names()


def test_left_limits_are_the_mirrored_right_limits():
    right, left = hm.joint_limits_deg("right"), hm.joint_limits_deg("left")
    np.testing.assert_array_equal(left[:, 0], right[:, 0])
    thumb_tm = hm.JOINT_NAMES.index("thumb_tm")
    assert tuple(right[thumb_tm, 1]) == (-60.0, 10.0)
    assert tuple(left[thumb_tm, 1]) == (-10.0, 60.0)


def test_angle_dict_round_trip_and_bad_names():
    rng = np.random.default_rng(3)
    angles = rng.normal(size=(15, 3)) * hm.JOINT_HAS_DOF
    np.testing.assert_array_equal(hm.angles_from_dict(hm.angles_to_dict(angles)), angles)
    with pytest.raises(InvalidInputError, match="index_knuckle_flex"):
        hm.angles_from_dict({"index_knuckle_flex": 0.1})


def test_bad_side_is_named():
    with pytest.raises(InvalidInputError, match="'middle'"):
        hm.check_side("middle")
