"""Local proposals of the segment trackers (core.handsampling)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.handmodel import FLEX, ABD, N_SEGMENTS
from core.handsampling import (
    DEFAULT_KEEP, DEFAULT_LEVELS, DEFAULT_RANGES, DEFAULT_SHRINK, FINGER_RANGES, PROXIMAL_RANGES,
    PROXIMAL_TRANSLATION, SamplingRanges,
    apply_global_motion, best_samples, default_ranges, halfway_poses, level_scale, predict_constant_velocity,
    sample_around, sample_segments,
    segment_ranges,
)
from core.kinematics import forward_kinematics
from core.transforms import decompose_joint_rotation, invert_transform, make_transform


def random_rigid(rng, n, spread=0.5):
    rotation = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
    return make_transform(rotation, rng.uniform(-spread, spread, (n, 3)))


def test_ranges_validate_and_scale():
    r = SamplingRanges((0.01, 0.02, 0.03), (0.1, 0.2, 0.3))
    half = r.scaled(0.5)
    assert half.translation == pytest.approx((0.005, 0.01, 0.015))
    assert half.rotation == pytest.approx((0.05, 0.1, 0.15))
    with pytest.raises(InvalidInputError):
        SamplingRanges((0.01, 0.02), (0.1, 0.2, 0.3))
    with pytest.raises(InvalidInputError):
        SamplingRanges((0.01, -0.02, 0.0), (0.1, 0.2, 0.3))
    with pytest.raises(InvalidInputError):
        r.scaled(-1.0)


def test_default_ranges_bend_faster_than_they_spread():
    assert len(DEFAULT_RANGES) == N_SEGMENTS
    for s in range(4, N_SEGMENTS):  # the four fingers: the proximal phalanges turn about their knuckles
        assert DEFAULT_RANGES[s] is (PROXIMAL_RANGES if s in (4, 7, 10, 13) else FINGER_RANGES)
    assert PROXIMAL_RANGES.rotation == FINGER_RANGES.rotation
    np.testing.assert_allclose(PROXIMAL_RANGES.translation, np.array(FINGER_RANGES.translation) * PROXIMAL_TRANSLATION)
    assert PROXIMAL_TRANSLATION < 1
    assert FINGER_RANGES.rotation[FLEX] > 2 * FINGER_RANGES.rotation[ABD]
    scaled = segment_ranges(0.5)
    assert scaled[0].translation == pytest.approx(np.array(DEFAULT_RANGES[0].translation) * 0.5)


@pytest.mark.parametrize("k, n", [(1, 50), (5, 64), (5, 5), (3, 100)])
def test_sample_around_keeps_centres_and_stays_in_range(rng, k, n):
    centres = random_rigid(rng, k)
    ranges = SamplingRanges((0.004, 0.008, 0.012), np.radians((25.0, 8.0, 5.0)))
    samples = sample_around(centres, ranges, n, rng)
    assert samples.shape == (n, 4, 4)
    counts = np.full(k, n // k)
    counts[: n % k] += 1
    owner = np.repeat(np.arange(k), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    np.testing.assert_array_equal(samples[first], centres)
    # every sample is rigid and within the half-ranges of its own centre's frame
    r = samples[:, :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(samples[:, 3], np.broadcast_to([0, 0, 0, 1.0], (n, 4)))
    local = invert_transform(centres[owner]) @ samples
    angles = np.abs(decompose_joint_rotation(local[:, :3, :3]))
    shifts = np.abs(local[:, :3, 3])
    assert np.all(angles <= np.array(ranges.rotation) + 1e-9)
    assert np.all(shifts <= np.array(ranges.translation) + 1e-12)
    if n // k >= 20:  # and fills them (uniform: the largest of 20 draws is near the bound)
        assert np.all(angles.max(axis=0) > 0.7 * np.array(ranges.rotation))
        assert np.all(shifts.max(axis=0) > 0.7 * np.array(ranges.translation))


def test_sample_around_without_centres_and_errors(rng):
    centres = random_rigid(rng, 2)
    ranges = SamplingRanges((0.01,) * 3, (0.2,) * 3)
    samples = sample_around(centres, ranges, 10, rng, keep_centres=False)
    assert not np.any(np.all(np.isclose(samples[:, None], centres[None]), axis=(2, 3)))
    zero = sample_around(centres, ranges.scaled(0.0), 4, rng)
    np.testing.assert_allclose(zero, centres[[0, 0, 1, 1]])
    with pytest.raises(InvalidInputError, match="at least one sample"):
        sample_around(centres, ranges, 1, rng)
    with pytest.raises(InvalidInputError, match="centres"):
        sample_around(centres[:, :3], ranges, 4, rng)


def test_sample_segments_draws_what_one_call_per_segment_draws():
    # the tracker samples all 16 segments of a level in one call: the same samples as 16 calls of
    # sample_around in segment order with the ranges scaled, from the same generator state
    rng = np.random.default_rng(7)
    centres = np.stack([random_rigid(rng, 5) for _ in range(N_SEGMENTS)])            # (16, 5, 4, 4)
    scale = 0.75 ** 3
    together = sample_segments(centres, DEFAULT_RANGES, 64, np.random.default_rng(11), scale)
    one_by_one = np.random.default_rng(11)
    apart = np.stack([sample_around(centres[s], DEFAULT_RANGES[s].scaled(scale), 64, one_by_one)
                      for s in range(N_SEGMENTS)])
    assert together.shape == (N_SEGMENTS, 64, 4, 4)
    np.testing.assert_allclose(together, apart, rtol=0, atol=1e-15)
    with pytest.raises(InvalidInputError, match="one sampling range per segment"):
        sample_segments(centres, DEFAULT_RANGES[:15], 64, rng)
    with pytest.raises(InvalidInputError, match=r"\(S, K, 4, 4\)"):
        sample_segments(centres[0], DEFAULT_RANGES[:5], 64, rng)
    with pytest.raises(InvalidInputError, match="scale"):
        sample_segments(centres, DEFAULT_RANGES, 64, rng, -1.0)


def test_best_samples_are_the_highest_weighted_first(rng):
    poses = random_rigid(rng, 20)
    weights = rng.normal(size=20)
    weights[7] = -np.inf
    best, index = best_samples(weights, poses, return_indices=True)
    assert best.shape == (DEFAULT_KEEP, 4, 4) and DEFAULT_KEEP == 5
    np.testing.assert_array_equal(index, np.argsort(-weights)[:5])
    np.testing.assert_array_equal(best, poses[index])
    assert len(best_samples(weights[:3], poses[:3], k=5)) == 3
    with pytest.raises(InvalidInputError, match="NaN"):
        best_samples(np.full(20, np.nan), poses)
    with pytest.raises(InvalidInputError, match="one weight per sample"):
        best_samples(weights[:5], poses)


def test_level_scale_shrinks_geometrically():
    scales = [level_scale(level) for level in range(DEFAULT_LEVELS)]
    assert DEFAULT_LEVELS == 10 and DEFAULT_SHRINK == 0.75
    assert scales[0] == 1.0 and scales[-1] == pytest.approx(0.75 ** 9)
    np.testing.assert_allclose(np.array(scales[1:]) / np.array(scales[:-1]), 0.75)
    assert level_scale(0, 1) == 1.0
    assert level_scale(2, 3, 0.5) == pytest.approx(0.25)
    for bad in [dict(level=10), dict(level=-1), dict(level=0, shrink=0.0), dict(level=0, shrink=1.5),
                dict(level=0, levels=0)]:
        with pytest.raises(InvalidInputError):
            level_scale(**bad)


def test_default_ranges_scale_with_the_hand():
    small, large = default_anatomy(preset="small"), default_anatomy("left", preset="large")
    assert len(default_ranges()) == N_SEGMENTS
    for s, (base, a, b) in enumerate(zip(default_ranges(), default_ranges(small), default_ranges(large))):
        assert base == DEFAULT_RANGES[s]
        np.testing.assert_allclose(np.array(a.translation) / base.translation, small.hand_length / 0.187)
        np.testing.assert_allclose(np.array(b.translation) / base.translation, large.hand_length / 0.187)
        assert a.rotation == base.rotation == b.rotation


def test_constant_velocity_is_exact_for_constant_velocity(rng, random_pose):
    # constant body-frame velocity: P_t = P_0 D^t
    start = random_rigid(rng, N_SEGMENTS)
    step = random_rigid(rng, N_SEGMENTS, spread=0.02)
    frames = [start, start @ step, start @ step @ step]
    np.testing.assert_allclose(predict_constant_velocity(frames[0], frames[1]), frames[2], atol=1e-12)
    # constant camera-frame velocity of a whole hand: P_t = M^t P_0
    anatomy = default_anatomy("left")
    hand = forward_kinematics(anatomy, random_pose(rng, 1, "left"))[0]
    motion = random_rigid(rng, 1, spread=0.03)[0]
    predicted = predict_constant_velocity(hand, motion @ hand)
    np.testing.assert_allclose(predicted, motion @ motion @ hand, atol=1e-12)
    # at rest it stays
    np.testing.assert_allclose(predict_constant_velocity(hand, hand), hand, atol=1e-12)


def test_halfway_poses_are_the_middle_of_two_equal_steps(rng):
    """Halfway between two poses: the rotation of the middle frame of two equal turns (any
    size below a half turn, either way round) at the middle of the two origins; from a pose to
    itself it stays."""
    start = random_rigid(rng, N_SEGMENTS)
    for spread, angle in ((0.02, 0.1), (0.05, 1.4)):
        axis = Rotation.random(N_SEGMENTS, random_state=int(rng.integers(1 << 30))).as_rotvec()
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        step = make_transform(Rotation.from_rotvec(angle * axis).as_matrix(), rng.uniform(-spread, spread, (N_SEGMENTS, 3)))
        end = start @ step @ step
        for middle in (halfway_poses(start, end), halfway_poses(end, start)):
            np.testing.assert_allclose(middle[:, :3, :3], (start @ step)[:, :3, :3], atol=1e-12)
            np.testing.assert_allclose(middle[:, :3, 3], (start[:, :3, 3] + end[:, :3, 3]) / 2, atol=1e-12)
    np.testing.assert_allclose(halfway_poses(start, start), start, atol=1e-12)
    with pytest.raises(InvalidInputError, match="second segment poses"):
        halfway_poses(start, start[:3])


def test_constant_velocity_stays_rigid_when_fed_its_own_predictions():
    # a tracker whose estimate barely changes feeds each prediction back as the next frame:
    # the step is then taken again on its own result, frame after frame, and rounding must not
    # grow (before, at damping 1, rotations were 1e-6 off orthonormal after 25 frames and then
    # overflowed)
    step = make_transform(Rotation.from_rotvec([[0.05, 0.02, 0.0]]).as_matrix(), np.array([[0.001, 0.0, 0.0]]))
    for damping in (1.0, 0.75):
        previous, current = np.eye(4)[None], step.copy()
        for _ in range(200):
            previous, current = current, predict_constant_velocity(previous, current, damping)
        R = current[0, :3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
        np.testing.assert_array_equal(current[0, 3], [0.0, 0.0, 0.0, 1.0])


def test_damped_and_implausible_velocities(rng):
    start = random_rigid(rng, 4)
    axis_angle = np.array([[0.2, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.05], [1.5, 0.0, 0.0]])
    step = make_transform(Rotation.from_rotvec(axis_angle).as_matrix(),
                          np.array([[0.01, 0, 0], [0, 0.002, 0], [0, 0, 0.001], [0, 0, 0]]))
    current = start @ step
    np.testing.assert_allclose(predict_constant_velocity(start, current, damping=0.0), current, atol=1e-12)
    half = predict_constant_velocity(start, current, damping=0.5)
    moved = invert_transform(current) @ half
    np.testing.assert_allclose(Rotation.from_matrix(moved[:, :3, :3]).as_rotvec(), 0.5 * axis_angle,
                               atol=1e-12)
    np.testing.assert_allclose(moved[:, :3, 3], 0.5 * step[:, :3, 3], atol=1e-12)
    # a 86-degree step is a tracker's jump, not a velocity: hold that segment
    held = predict_constant_velocity(start, current, max_step_angle=np.radians(30.0))
    np.testing.assert_allclose(held[3], current[3])
    np.testing.assert_allclose(held[:3], (current @ step)[:3], atol=1e-12)
    held = predict_constant_velocity(start, current, max_step=0.005)
    np.testing.assert_allclose(held[0], current[0])
    np.testing.assert_allclose(held[1:], (current @ step)[1:], atol=1e-12)
    with pytest.raises(InvalidInputError):
        predict_constant_velocity(start, current[:3])
    with pytest.raises(InvalidInputError):
        predict_constant_velocity(start, current, damping=1.5)


def test_global_motion_moves_every_segment_rigidly(rng):
    poses = random_rigid(rng, N_SEGMENTS)
    motion = random_rigid(rng, 1)[0]
    moved = apply_global_motion(motion, poses)
    np.testing.assert_allclose(moved, motion @ poses)
    # relative poses between segments are kept
    np.testing.assert_allclose(invert_transform(moved[0]) @ moved[5], invert_transform(poses[0]) @ poses[5],
                               atol=1e-12)
    scaled = motion.copy()
    scaled[:3, :3] *= 1.1
    with pytest.raises(InvalidInputError, match="rigid"):
        apply_global_motion(scaled, poses)


def _endpoint_error(anatomy, s, poses, truth):
    """Mean distance (metres) of a segment's two endpoints from the truth's (thesis 4.4.1)."""
    length = anatomy.segment_lengths[s]
    ends = np.stack([poses[:, :3, 3], poses[:, :3, 3] + length * poses[:, :3, 1]])
    true_ends = np.stack([truth[:3, 3], truth[:3, 3] + length * truth[:3, 1]])
    return np.linalg.norm(ends - true_ends[:, None], axis=-1).mean(axis=0)


@pytest.mark.parametrize("side", ["right", "left"])
def test_hierarchy_refines_a_perturbed_hand(rng, side):
    # the tracker's level loop of thesis 4.3.4 with a stand-in likelihood
    # (Gaussian in the endpoint error, 5 mm) for every phalanx but the index
    # finger's first two (occluded: flat) and the palm (no observation model):
    # 10 levels of sample_around, compatibilities, BP and the 5 best samples
    # from a prediction off by up to 4 mm and 10 degrees per segment.
    # Averaged over 3 hands: single hands vary (the unobserved palm floats
    # by up to 7 mm with soft 5 mm constraints, dragging its neighbours).
    from core.handbp import belief_propagation, hand_log_compatibilities
    from core.handmodel import joint_limits_deg
    from core.kinematics import HandPose

    anatomy = default_anatomy(side)
    ranges = default_ranges(anatomy)
    hidden, occluded = [0, 4, 5], [4, 5]
    observed = np.setdiff1d(np.arange(N_SEGMENTS), hidden)
    limits = np.radians(joint_limits_deg(side))
    offset = SamplingRanges((0.004,) * 3, np.radians((10.0, 4.0, 3.0)))
    before, after = [], []
    for _ in range(3):
        angles = limits[..., 0] + (limits[..., 1] - limits[..., 0]) * rng.uniform(0.05, 0.95, (15, 3))
        palm = random_rigid(rng, 1, spread=0.2)[0]
        palm[2, 3] += 0.6
        truth = forward_kinematics(anatomy, HandPose(palm, angles))
        start = np.stack([sample_around(truth[s][None], offset, 1, rng, keep_centres=False)[0]
                          for s in range(N_SEGMENTS)])
        kernels = [start[s][None] for s in range(N_SEGMENTS)]
        for level in range(DEFAULT_LEVELS):
            scale = level_scale(level)
            samples = [sample_around(kernels[s], ranges[s].scaled(scale), 64, rng) for s in range(N_SEGMENTS)]
            errors = np.array([_endpoint_error(anatomy, s, samples[s], truth[s]) for s in range(N_SEGMENTS)])
            log_phi = -(errors / 0.005) ** 2
            log_phi[hidden] = 0.0
            belief = belief_propagation(log_phi, np.array(hand_log_compatibilities(anatomy, samples)))
            kernels = [best_samples(belief[s], samples[s]) for s in range(N_SEGMENTS)]
        after.append(errors[np.arange(N_SEGMENTS), np.argmax(belief, axis=1)])
        before.append([_endpoint_error(anatomy, s, start[s][None], truth[s])[0] for s in range(N_SEGMENTS)])
    before, after = np.array(before), np.array(after)
    # measured over 24 seeds: observed 0.6-1.4 mm, occluded 1.4-3.7 mm, 0.35-0.89 of the start
    assert after[:, observed].mean() < 0.002, after * 1e3
    assert after[:, occluded].mean() < 0.0045, after[:, occluded] * 1e3
    assert after[:, occluded].mean() < 0.95 * before[:, occluded].mean(), \
        (after[:, occluded] * 1e3, before[:, occluded] * 1e3)
