"""Anatomy fitting from one frame of keypoints (thesis 4.2.2)."""

import numpy as np
import pytest

from core.anatomy import HAMILTON_DUNSMUIR_RATIO, Anatomy, build_rest_keypoints, default_anatomy, rest_directions
from core.errors import InvalidInputError
from core.fitting import fit_anatomy
from core.handmodel import ATTACHMENT_KEYPOINTS, FINGER_SEGMENTS, FINGERS
from core.kinematics import pose_keypoints


def person(rng, side="right"):
    """A hand unlike the default: other palm, other finger lengths, H&D proportions kept."""
    base = default_anatomy(side, scale=rng.uniform(0.85, 1.15))
    palm = base.rest_keypoints[np.concatenate([[0], ATTACHMENT_KEYPOINTS])]
    palm = palm + rng.normal(scale=0.002, size=palm.shape) * [1, 1, 0.5]
    palm[0] = 0.0
    lengths = base.segment_lengths[FINGER_SEGMENTS] * rng.uniform(0.9, 1.1, size=(5, 1))
    lengths[0] *= rng.uniform(0.9, 1.1, size=3)  # the thumb is not rectified: any lengths
    anatomy = Anatomy(build_rest_keypoints(palm, lengths, rest_directions(side)), base.thickness, side)
    # re-express in its own palm frame (the perturbed MCPs moved the frame a little)
    fit = fit_anatomy(anatomy.rest_keypoints, side)
    return fit.anatomy


@pytest.mark.parametrize("side", ["right", "left"])
def test_keypoints_fitted_anatomy_keypoints_within_a_tenth_of_a_millimetre(rng, random_pose, side):
    for _ in range(5):
        anatomy = person(rng, side)
        pose = random_pose(rng, 8, side)
        for keypoints in pose_keypoints(anatomy, pose):
            fit = fit_anatomy(keypoints, side)
            assert fit.residual.max() < 1e-4
            refit = pose_keypoints(fit.anatomy, fit.pose)
            assert np.abs(refit - keypoints).max() < 1e-4
            np.testing.assert_allclose(fit.anatomy.segment_lengths, anatomy.segment_lengths, atol=1e-9)


def test_fitted_pose_has_no_twist_and_the_palm_is_exact(rng, random_pose):
    anatomy = default_anatomy()
    pose = random_pose(rng, 1, twist=False)
    fit = fit_anatomy(pose_keypoints(anatomy, pose)[0])
    assert np.all(fit.pose.angles[:, 2] == 0)
    np.testing.assert_allclose(fit.pose.palm, pose.palm[0], atol=1e-9)
    np.testing.assert_allclose(fit.pose.angles, pose.angles[0], atol=1e-7)


def test_measured_phalanges_are_rectified_to_hamilton_dunsmuir(rng):
    keypoints = default_anatomy().rest_keypoints.copy()
    # a careless click: index DIP 4 mm too far out, little PIP 3 mm short
    keypoints[7, 1] += 0.004
    keypoints[18, 1] -= 0.003
    fit = fit_anatomy(keypoints)
    lengths = fit.anatomy.segment_lengths[FINGER_SEGMENTS]
    for f, finger in enumerate(FINGERS[1:], start=1):
        assert lengths[f, 0] == pytest.approx(lengths[f, 1] + lengths[f, 2])
        assert lengths[f, 1] / lengths[f, 2] == pytest.approx(HAMILTON_DUNSMUIR_RATIO[finger])
    assert 1e-3 < fit.residual[7] < 4e-3  # the misplaced click moved toward the rule
    assert fit.residual[:5].max() < 1e-9  # the thumb and palm are kept as measured
    unrectified = fit_anatomy(keypoints, rectify=False)
    assert unrectified.residual.max() < 1e-9


def test_thickness_scales_with_hand_length():
    small = fit_anatomy(default_anatomy(preset="small").rest_keypoints).anatomy
    ratio = default_anatomy(preset="small").hand_length / default_anatomy().hand_length
    np.testing.assert_allclose(small.thickness, default_anatomy().thickness * ratio, rtol=1e-6)


@pytest.mark.parametrize("keypoints, message", [
    (np.zeros((20, 3)), r"shape \(20, 3\)"),
    (np.full((21, 3), np.nan), "non-finite"),
    (default_anatomy().rest_keypoints * 1000, "metres"),
    ([["a", "b", "c"]] * 21, "3 numbers"),
])
def test_bad_keypoints_are_refused_with_the_source_named(keypoints, message):
    with pytest.raises(InvalidInputError, match=message) as info:
        fit_anatomy(keypoints, source="init.json")
    assert "init.json" in str(info.value)
