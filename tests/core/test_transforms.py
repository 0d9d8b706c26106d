"""core.transforms.smooth_poses: the tracker's output smoothed over time (HandTrackSettings.smooth_frames)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import InvalidInputError
from core.transforms import make_transform, smooth_poses


def _path(frames, axis=(0.2, 0.9, 0.4), degrees_per_frame=3.0, velocity=(0.004, -0.002, 0.001)):
    """(F, 4, 4) poses turning at a constant rate about one axis and moving at constant velocity."""
    axis = np.asarray(axis) / np.linalg.norm(axis)
    t = np.arange(frames)
    rotations = Rotation.from_rotvec(np.radians(degrees_per_frame) * t[:, None] * axis).as_matrix()
    return make_transform(rotations, np.array([0.1, 0.0, 0.7]) + t[:, None] * np.asarray(velocity))


def _angle_between(a, b):
    """(...) degrees between two sets of rotation matrices."""
    return np.degrees(Rotation.from_matrix(np.swapaxes(a, -1, -2) @ b).magnitude())


def test_still_poses_stay_and_zero_sigma_is_a_copy():
    poses = np.broadcast_to(_path(1)[0], (9, 16, 4, 4)).copy()
    assert np.allclose(smooth_poses(poses, 1.0), poses, atol=1e-12)
    moving = _path(7)
    copy = smooth_poses(moving, 0.0)
    assert np.array_equal(copy, moving) and copy is not moving


def test_steady_motion_is_kept_inside_the_window():
    """A symmetric window keeps a constant turn and a constant velocity where it is whole; at the
    ends it is cut (not padded with the end pose), so it leans inward by less than a frame's step."""
    poses = _path(20)
    out = smooth_poses(poses, 1.0)
    inner = slice(3, 17)
    assert np.allclose(out[inner, :3, 3], poses[inner, :3, 3], atol=1e-12)
    assert _angle_between(out[inner, :3, :3], poses[inner, :3, :3]).max() < 1e-6
    step = np.linalg.norm(poses[1, :3, 3] - poses[0, :3, 3])
    assert 0 < np.linalg.norm(out[0, :3, 3] - poses[0, :3, 3]) < step
    rot = out[..., :3, :3]
    assert np.allclose(rot @ np.swapaxes(rot, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(rot), 1.0)


def test_jitter_is_taken_out():
    """A steady path with independent jitter of 1 mm and 2 degrees a frame comes out nearer the path."""
    rng = np.random.default_rng(3)
    truth = np.stack([_path(60, degrees_per_frame=2.0), _path(60, axis=(1, 0, 0), degrees_per_frame=-1.0)], axis=1)
    noise = Rotation.from_rotvec(np.radians(2.0) * rng.normal(size=(60, 2, 3)) / np.sqrt(3)).as_matrix()
    noisy = truth.copy()
    noisy[..., :3, :3] = truth[..., :3, :3] @ noise
    noisy[..., :3, 3] += 0.001 * rng.normal(size=(60, 2, 3)) / np.sqrt(3)
    out = smooth_poses(noisy, 1.0)
    before = np.linalg.norm(noisy[..., :3, 3] - truth[..., :3, 3], axis=-1).mean()
    after = np.linalg.norm(out[..., :3, 3] - truth[..., :3, 3], axis=-1).mean()
    assert after < 0.65 * before, (before, after)
    assert _angle_between(out[..., :3, :3], truth[..., :3, :3]).mean() < \
        0.65 * _angle_between(noisy[..., :3, :3], truth[..., :3, :3]).mean()


def test_rotations_through_half_a_turn_average_across_the_quaternion_sign():
    """Turning through 180 degrees flips the sign scipy gives the quaternion; the mean must not
    cancel there (the signs are turned to the frame's own before summing)."""
    angles = np.radians(np.arange(170, 191, 2.0))
    poses = make_transform(Rotation.from_rotvec(angles[:, None] * np.array([0, 0, 1.0])).as_matrix(), np.zeros(3))
    out = smooth_poses(poses, 1.0)
    inner = slice(3, len(angles) - 3)
    assert _angle_between(out[inner, :3, :3], poses[inner, :3, :3]).max() < 1e-6


@pytest.mark.parametrize("poses, sigma, message", [
    (np.zeros((5, 3, 3)), 1.0, "poses"), (np.zeros((5, 4, 4)), -1.0, "sigma_frames"),
    (np.zeros((5, 4, 4)), float("inf"), "sigma_frames"),
])
def test_smooth_poses_refuses_bad_arguments(poses, sigma, message):
    with pytest.raises(InvalidInputError, match=message):
        smooth_poses(poses, sigma)
