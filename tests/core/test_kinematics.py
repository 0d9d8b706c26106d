"""Forward and inverse kinematics, soft limits and mirroring (hand-model.md, thesis 4.2-4.3.3)."""

import numpy as np
import pytest

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.handmodel import FINGER_SEGMENTS, JOINT_NAMES, SEGMENT_KEYPOINTS, SEGMENT_PARENT
from core.kinematics import (
    HandPose, forward_kinematics, inverse_kinematics, keypoints_from_segments, limit_excess,
    limit_penalty, limit_probability, mirror_pose, pose_keypoints,
)
from core.transforms import decompose_joint_rotation, joint_rotation, rot_x, rot_y, rot_z


def test_joint_rotation_order_is_rx_rz_ry():
    rng = np.random.default_rng(1)
    angles = rng.uniform(-1, 1, size=(20, 3))
    expected = rot_x(angles[:, 0]) @ rot_z(angles[:, 1]) @ rot_y(angles[:, 2])
    np.testing.assert_allclose(joint_rotation(angles), expected, atol=1e-15)
    np.testing.assert_allclose(decompose_joint_rotation(expected), angles, atol=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_angles_poses_angles_round_trip(rng, random_pose, side):
    anatomy = default_anatomy(side, preset="large")
    pose = random_pose(rng, 500, side)  # |abd| <= 80 degrees: away from gimbal lock
    back = inverse_kinematics(anatomy, forward_kinematics(anatomy, pose))
    assert np.max(np.abs(back.angles - pose.angles)) < 1e-6
    np.testing.assert_allclose(back.palm, pose.palm, atol=1e-12)
    np.testing.assert_allclose(back.root_offsets, 0.0, atol=1e-12)


def test_rest_pose_reproduces_the_rest_keypoints_and_frames():
    anatomy = default_anatomy()
    segments = forward_kinematics(anatomy, HandPose.rest())
    np.testing.assert_allclose(segments, anatomy.rest_frames, atol=1e-12)
    np.testing.assert_allclose(keypoints_from_segments(anatomy, segments), anatomy.rest_keypoints, atol=1e-12)


def test_chain_stays_connected_and_lengths_are_kept(rng, random_pose):
    anatomy = default_anatomy()
    pose = random_pose(rng, 50)
    kp = pose_keypoints(anatomy, pose)
    lengths = np.linalg.norm(kp[:, SEGMENT_KEYPOINTS[:, 1]] - kp[:, SEGMENT_KEYPOINTS[:, 0]], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(anatomy.segment_lengths, lengths.shape), atol=1e-12)
    segments = forward_kinematics(anatomy, pose)
    for s in range(1, 16):
        if SEGMENT_PARENT[s] == 0:
            continue
        parent = segments[:, SEGMENT_PARENT[s]]
        distal_end = parent[:, :3, 3] + parent[:, :3, 1] * anatomy.segment_lengths[SEGMENT_PARENT[s]]
        np.testing.assert_allclose(segments[:, s, :3, 3], distal_end, atol=1e-12)


def _single_joint(joint, dof, degrees):
    angles = np.zeros((15, 3))
    angles[JOINT_NAMES.index(joint), dof] = np.radians(degrees)
    return HandPose(np.eye(4), angles)


def test_positive_flexion_bends_toward_the_palm():
    anatomy = default_anatomy()
    rest_tip = anatomy.rest_keypoints[8]
    tip = pose_keypoints(anatomy, _single_joint("index_mcp", 0, 40))[8]
    assert tip[2] > rest_tip[2] + 0.03  # palmar is +Z in the palm frame


@pytest.mark.parametrize("side", ["right", "left"])
def test_positive_abduction_turns_toward_the_little_finger_of_a_right_hand(side):
    anatomy = default_anatomy(side)
    rest_tip = anatomy.rest_keypoints[8]
    tip = pose_keypoints(anatomy, _single_joint("index_mcp", 1, 15))[8]
    # Rz(+a) turns +Y toward -X: the little finger's side of a right hand and, the
    # left hand being its mirror image with X = Y x Z kept right-handed, the thumb's
    # side of a left hand (mirroring negates abduction)
    assert tip[0] - rest_tip[0] < -0.01
    little_mcp_x = anatomy.rest_keypoints[17, 0]
    assert np.sign(little_mcp_x) == (-1 if side == "right" else 1)


def test_thumb_spreading_away_from_the_index_is_negative_abduction():
    anatomy = default_anatomy()
    index_mcp = anatomy.rest_keypoints[5]
    rest_gap = np.linalg.norm(anatomy.rest_keypoints[4] - index_mcp)
    spread = pose_keypoints(anatomy, _single_joint("thumb_tm", 1, -40))[4]
    assert np.linalg.norm(spread - index_mcp) > rest_gap + 0.01


def test_root_offsets_move_whole_fingers(rng, random_pose):
    anatomy = default_anatomy()
    pose = random_pose(rng, 5)
    offsets = rng.normal(scale=0.003, size=(5, 5, 3))
    moved = HandPose(pose.palm, pose.angles, offsets)
    kp0, kp1 = pose_keypoints(anatomy, pose), pose_keypoints(anatomy, moved)
    world_offsets = np.einsum("fij,fkj->fki", pose.palm[:, :3, :3], offsets)
    for f in range(5):
        chain = np.append(SEGMENT_KEYPOINTS[FINGER_SEGMENTS[f], 0], SEGMENT_KEYPOINTS[FINGER_SEGMENTS[f, 2], 1])
        np.testing.assert_allclose(kp1[:, chain] - kp0[:, chain],
                                   np.repeat(world_offsets[:, f, None], 4, axis=1), atol=1e-12)
    back = inverse_kinematics(anatomy, forward_kinematics(anatomy, moved))
    np.testing.assert_allclose(back.root_offsets, offsets, atol=1e-12)


def test_inverse_kinematics_of_independent_segments_keeps_relative_orientations(rng, random_pose):
    # the tracker's segments are independent rigid bodies; IK must keep every relative rotation
    anatomy = default_anatomy()
    segments = forward_kinematics(anatomy, random_pose(rng, 10))
    segments[:, 1:, :3, 3] += rng.normal(scale=0.002, size=(10, 15, 3))
    pose = inverse_kinematics(anatomy, segments)
    rebuilt = forward_kinematics(anatomy, pose)
    np.testing.assert_allclose(rebuilt[..., :3, :3], segments[..., :3, :3], atol=1e-9)


def test_soft_limits_gaussian_fall_off():
    angles = np.zeros((15, 3))
    assert np.all(limit_probability(angles) == 1.0)
    assert limit_penalty(angles) == 0.0
    j = JOINT_NAMES.index("index_pip")
    angles[j, 0] = np.radians(110 + 10)  # one sigma past the upper PIP limit
    assert limit_probability(angles)[j, 0] == pytest.approx(np.exp(-0.5))
    assert limit_penalty(angles) == pytest.approx(0.5)
    angles[j, 0] = np.radians(-20)  # 20 degrees under the lower limit
    assert np.degrees(limit_excess(angles)[j, 0]) == pytest.approx(20)
    assert limit_probability(angles, sigma_deg=20.0)[j, 0] == pytest.approx(np.exp(-0.5))


def test_mirroring_a_pose_mirrors_its_keypoints(rng, random_pose):
    right = default_anatomy()
    pose = random_pose(rng, 20)
    pose = HandPose(pose.palm, pose.angles, rng.normal(scale=0.002, size=(20, 5, 3)))
    mirrored = mirror_pose(pose)
    np.testing.assert_allclose(pose_keypoints(right.mirrored(), mirrored),
                               pose_keypoints(right, pose) * [-1, 1, 1], atol=1e-12)
    back = mirror_pose(mirrored)
    np.testing.assert_allclose(back.angles, pose.angles)
    np.testing.assert_allclose(back.palm, pose.palm)
    # the mirrored pose is as anatomical for the left hand as the original for the right
    np.testing.assert_allclose(limit_penalty(mirrored.angles, "left"), limit_penalty(pose.angles, "right"))


def test_bad_shapes_are_refused():
    with pytest.raises(InvalidInputError, match=r"\(\.\.\., 15, 3\)"):
        HandPose(np.eye(4), np.zeros((14, 3)))
    with pytest.raises(InvalidInputError, match="different frames"):
        HandPose(np.eye(4)[None].repeat(3, 0), np.zeros((4, 15, 3)))
    segments = forward_kinematics(default_anatomy(), HandPose.rest())
    segments[3, 0, 3] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        inverse_kinematics(default_anatomy(), segments)
