"""Retargeting to another hand (thesis 5.4.1): fingertips and joint angles kept."""

import numpy as np
import pytest

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.handmodel import JOINT_NAMES, TIP_KEYPOINTS
from core.kinematics import forward_kinematics, pose_keypoints
from core.retarget import retarget_pose

# joints between two phalanges: retargeting must keep them exactly
_INNER = [j for j, name in enumerate(JOINT_NAMES) if not name.endswith(("_mcp", "_tm")) or name == "thumb_mcp"]


@pytest.mark.parametrize("target_preset, target_scale", [("large", 1.0), ("small", 0.9), ("average", 1.3)])
@pytest.mark.parametrize("side", ["right", "left"])
def test_retargeting_keeps_fingertips_and_inner_joint_angles(rng, random_pose, target_preset, target_scale, side):
    source = default_anatomy(side)
    target = default_anatomy(side, preset=target_preset, scale=target_scale)
    pose = random_pose(rng, 40, side)
    result = retarget_pose(pose, source, target)
    tips_before = pose_keypoints(source, pose)[:, TIP_KEYPOINTS]
    tips_after = pose_keypoints(target, result)[:, TIP_KEYPOINTS]
    assert np.abs(tips_after - tips_before).max() < 1e-4
    np.testing.assert_allclose(result.angles[:, _INNER], pose.angles[:, _INNER], atol=1e-9)
    # the segments really have the target's lengths
    segments = forward_kinematics(target, result)
    kp = pose_keypoints(target, result)
    np.testing.assert_allclose(np.linalg.norm(kp[:, 8] - segments[:, 6, :3, 3], axis=-1),
                               target.segment_lengths[6], atol=1e-12)


def test_retargeting_to_the_same_hand_changes_nothing(rng, random_pose):
    anatomy = default_anatomy()
    pose = random_pose(rng, 10)
    result = retarget_pose(pose, anatomy, anatomy)
    np.testing.assert_allclose(result.angles, pose.angles, atol=1e-9)
    np.testing.assert_allclose(result.palm, pose.palm, atol=1e-9)
    np.testing.assert_allclose(result.root_offsets, 0.0, atol=1e-9)


def test_the_palm_closes_the_gaps_as_well_as_a_rigid_motion_can(rng, random_pose):
    source, target = default_anatomy(), default_anatomy(preset="large")
    pose = random_pose(rng, 10)
    result = retarget_pose(pose, source, target)
    gaps = np.linalg.norm(result.root_offsets, axis=-1)
    # a bigger hand with the same fingertips: the gaps stay well below the length change
    assert gaps.mean() < 0.5 * np.abs(target.segment_lengths - source.segment_lengths)[1:].sum()
    # moving the palm a little either way does not shrink the summed squared gap
    from core.kinematics import HandPose
    from core.transforms import make_transform
    base = np.sum(gaps ** 2)
    for delta in ([0.001, 0, 0], [0, 0.001, 0], [0, 0, -0.001]):
        shift = make_transform(np.eye(3), delta)
        moved_offsets = result.root_offsets - np.einsum("fji,j->fi", result.palm[:, :3, :3], delta)[:, None]
        assert np.sum(np.linalg.norm(moved_offsets, axis=-1) ** 2) >= base - 1e-12
        assert shift.shape == (4, 4)
    assert isinstance(result, HandPose)


def test_single_pose_and_side_mismatch(rng, random_pose):
    source, target = default_anatomy(), default_anatomy(preset="small")
    single = random_pose(rng, 1)[0]
    assert retarget_pose(single, source, target).angles.shape == (15, 3)
    with pytest.raises(InvalidInputError, match="mirror"):
        retarget_pose(single, source, target.mirrored())
