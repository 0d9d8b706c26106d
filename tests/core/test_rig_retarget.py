"""Retargeting onto another rig's bones (core.rig_retarget): Blender's bone chain solved, fingertips kept."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.handmodel import FINGER_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_PARENT, TIP_KEYPOINTS
from core.kinematics import HandPose, forward_kinematics, pose_keypoints
from core.rig_retarget import (
    fingertips_of, fit_rig_hand, pose_in_world, retarget_segments, similarity_parts, solve_bases,
    solve_order, wished_bone_poses,
)
from core.transforms import make_transform


def random_rigid(rng, n, spread=0.1):
    return make_transform(Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix(),
                          rng.normal(scale=spread, size=(n, 3)))


def blender_chain(rest, parents, basis, fixed):
    """Blender's pose matrices P = P_parent (B_parent^-1 B) basis; roots hang on ``fixed`` anchors."""
    poses = np.empty_like(basis)
    for s in range(rest.shape[0]):
        p = parents[s]
        anchor = poses[:, p] @ np.linalg.inv(rest[p]) @ rest[s] if p >= 0 else fixed[s]
        poses[:, s] = anchor @ basis[:, s]
    return poses


def test_solve_bases_recovers_the_bases_of_a_chain_with_arbitrary_rest_matrices(rng):
    rest = random_rigid(rng, 16)  # any rolls and axes
    parents = SEGMENT_PARENT.copy()
    fixed = np.broadcast_to(random_rigid(rng, 1)[0], (16, 4, 4))
    basis = random_rigid(rng, 3 * 16, 0.01).reshape(3, 16, 4, 4)
    poses = blender_chain(rest, parents, basis, fixed)
    links = np.array([np.linalg.inv(rest[p]) @ rest[s] if p >= 0 else fixed[s] for s, p in enumerate(parents)])
    solution = solve_bases(poses, parents, links, np.ones(16, bool))
    np.testing.assert_allclose(solution.basis, basis, atol=1e-9)
    np.testing.assert_allclose(solution.poses, poses, atol=1e-9)
    assert solution.dropped.max() == 0.0


def test_without_the_palms_location_the_hand_is_carried_rigidly(rng):
    """Rotation-only palm: every other bone keeps its pose relative to the palm, the palm its rotation."""
    rest = random_rigid(rng, 16)
    parents = SEGMENT_PARENT.copy()
    fixed = np.broadcast_to(rest[0], (16, 4, 4))
    links = np.array([np.linalg.inv(rest[p]) @ rest[s] if p >= 0 else fixed[s] for s, p in enumerate(parents)])
    wished = blender_chain(rest, parents, random_rigid(rng, 2 * 16, 0.02).reshape(2, 16, 4, 4), fixed)
    keep = np.ones(16, bool)
    keep[0] = False
    solution = solve_bases(wished, parents, links, keep)
    assert np.abs(solution.basis[:, 0, :3, 3]).max() == 0.0
    np.testing.assert_allclose(solution.poses[:, 0, :3, :3], wished[:, 0, :3, :3], atol=1e-12)
    relative = np.linalg.inv(solution.poses[:, :1]) @ solution.poses
    np.testing.assert_allclose(relative, np.linalg.inv(wished[:, :1]) @ wished, atol=1e-9)
    assert solution.dropped[:, 0].min() > 0.0


def test_solve_order_puts_parents_first_and_refuses_loops():
    order = solve_order(np.array([2, -1, 1]))
    assert order.index(1) < order.index(2) < order.index(0)
    with pytest.raises(InvalidInputError, match="loop"):
        solve_order(np.array([1, 0]))


def test_similarity_parts_and_uneven_scale():
    rotation = Rotation.from_euler("xyz", (0.3, -1.0, 2.0)).as_matrix()
    matrix = make_transform(0.01 * rotation, np.array([1.0, 2.0, 3.0]))
    r, s, t = similarity_parts(matrix)
    np.testing.assert_allclose(r, rotation, atol=1e-12)
    assert s == pytest.approx(0.01) and t.tolist() == [1.0, 2.0, 3.0]
    uneven = matrix @ np.diag([1.0, 2.0, 1.0, 1.0])
    with pytest.raises(InvalidInputError, match="armature 'Char'.*scales unevenly.*Apply > Scale"):
        similarity_parts(uneven, "armature 'Char'")
    with pytest.raises(InvalidInputError, match="mirrors"):
        similarity_parts(np.diag([-1.0, 1.0, 1.0, 1.0]))


def test_pose_in_world_shows_the_scaled_hand(rng, random_pose):
    anatomy = default_anatomy()
    pose = random_pose(rng, 4)
    world = make_transform(2.0 * Rotation.from_euler("z", 0.7).as_matrix(), np.array([0.1, 0.2, 0.3]))
    scaled, in_world = pose_in_world(world, anatomy, pose)
    expected = pose_keypoints(anatomy, pose) @ world[:3, :3].T + world[:3, 3]
    np.testing.assert_allclose(pose_keypoints(scaled, in_world), expected, atol=1e-12)


def test_bones_moving_with_their_segments_put_the_rigs_fingertips_on_the_retargeted_ones(rng, random_pose):
    """A rig with its own rolls, proportions and rest curl, under a scaled, rotated object."""
    target = default_anatomy(scale=1.1)
    rest_pose = HandPose(random_rigid(rng, 1)[0], rng.uniform(0.0, 0.3, (15, 3)) * [1, 0.3, 0])
    rest_frames = forward_kinematics(target, rest_pose)
    rest_kp = pose_keypoints(target, rest_pose)
    world = make_transform(0.01 * Rotation.random(random_state=3).as_matrix(), np.array([0.5, -1.0, 2.0]))
    arm = np.linalg.inv(world)
    # bone rest matrices (armature space, centimetres): heads at the keypoints, axes rolled at random
    rolls = Rotation.random(16, random_state=4).as_matrix()
    world_rotation = world[:3, :3] / 0.01
    bone_rest = make_transform(world_rotation.T @ rest_frames[:, :3, :3] @ rolls,
                               rest_kp[SEGMENT_KEYPOINTS[:, 0]] @ arm[:3, :3].T + arm[:3, 3])
    rig = fit_rig_hand(rest_kp, "right")
    assert rig.residual.max() < 1e-9

    source = default_anatomy(scale=0.9)
    pose = random_pose(rng, 6)
    segments, tips = retarget_segments(source, pose, rig)
    np.testing.assert_allclose(tips, pose_keypoints(source, pose)[:, TIP_KEYPOINTS], atol=1e-6)
    wished = wished_bone_poses(segments, rig.rest_segments, world, bone_rest)
    rest_tips_arm = rest_kp[TIP_KEYPOINTS] @ arm[:3, :3].T + arm[:3, 3]
    np.testing.assert_allclose(fingertips_of(wished, world, bone_rest, rest_tips_arm), tips, atol=1e-9)
    # the wished poses are rigid in armature space, and every bone keeps its roll relative to its segment
    rotations = wished[..., :3, :3]
    np.testing.assert_allclose(rotations @ np.swapaxes(rotations, -1, -2), np.broadcast_to(np.eye(3), rotations.shape),
                               atol=1e-9)
    distal = FINGER_SEGMENTS[:, 2]
    before = np.linalg.inv(rig.rest_segments[distal]) @ world @ bone_rest[distal]
    after = np.linalg.inv(segments[:, distal]) @ world @ wished[:, distal]
    np.testing.assert_allclose(after, np.broadcast_to(before, after.shape), atol=1e-9)
